// The facade on a small simulated loop: build, save/load, localize, detect, add_frames,
// concurrent queries, and the evaluation driver against a random-likelihood baseline.
#include <algorithm>
#include <fstream>
#include <optional>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <random>
#include <set>
#include <thread>

#include <opencv2/imgcodecs.hpp>

#include "changedet/changedet.hpp"
#include "changedet/sim.hpp"
#include "facade_fixture.hpp"
#include "test_util.hpp"

using namespace changedet;

namespace {

// The shared small loop and its map (facade_fixture.hpp: made once under a file lock).
struct Dataset {
  std::string dir;
  int tasks = 0;
};

const Dataset& dataset() {
  static const Dataset d = [] {
    Dataset out;
    out.dir = test::facade_dataset();
    out.tasks = static_cast<int>(eval::TaskSet::Read(out.dir + "/tasks.json").tasks.size());
    return out;
  }();
  return d;
}

const std::string& shared_root() { return test::facade_shared_root(); }
ChangeDetectorOptions small_options() { return test::facade_small_options(); }
using test::FileLock;

}  // namespace

// The map of that dataset, built once (saved; later processes load it).
struct Built {
  ChangeDetector det;
  std::optional<MapBuildStats> stats;  ///< only in the process that built it
};

const Built& built() {
  static const Built b = [] {
    const Dataset& d = dataset();
    const std::string path = shared_root() + "/loop.map";
    FileLock lock(shared_root() + "/lock");
    if (std::filesystem::exists(path)) {
      try {
        return Built{ChangeDetector::load(path), std::nullopt};
      } catch (const std::exception&) {
        // A map from an older build: rebuild it.
      }
    }
    Built out{ChangeDetector(small_options()), std::nullopt};
    out.stats = out.det.build_map(*Sequence::Open(d.dir));
    out.det.save(path);
    return out;
  }();
  return b;
}

TEST_CASE("ChangeDetector builds a map from a simulated loop and finds the changes", "[facade][sim]") {
  const Dataset& d = dataset();
  const auto seq = Sequence::Open(d.dir);
  const ChangeDetector& det = built().det;
  INFO("frames " << det.size() << ", keyframes " << det.keyframes().size() << ", tasks " << d.tasks);
  REQUIRE(det.size() == seq->size());
  REQUIRE(det.keyframes().size() >= seq->size() / 10);
  REQUIRE(det.motion_prior() != nullptr);
  REQUIRE(det.motion_prior()->size() > 0);
  if (built().stats) {
    REQUIRE(built().stats->frames == seq->size());
    REQUIRE(built().stats->vocabulary_trained_on_map);
  }

  const eval::TaskSet tasks = eval::TaskSet::Read(d.dir + "/tasks.json");
  REQUIRE(tasks.tasks.size() >= 5);

  // The protocol against a baseline that would pass a broken scorer: the same features
  // with shuffled likelihoods.
  EvaluationOptions eo;
  eo.sweep_r = {1, 5};
  const EvaluationReport rep = evaluate_tasks(det, tasks, d.dir, eo);
  REQUIRE(rep.tasks == static_cast<int>(tasks.tasks.size()));
  REQUIRE(rep.boxes > 0);
  CHECK(rep.localization.top10 >= 0.8);
  std::vector<std::vector<eval::ScoredFeature>> shuffled;
  std::vector<std::vector<Box>> boxes;
  std::mt19937 rng(3);
  for (std::size_t t = 0; t < tasks.tasks.size(); ++t) {
    const cv::Mat img = cv::imread(d.dir + "/" + tasks.tasks[t].query);
    const auto q = det.extract_query(img);
    std::vector<eval::ScoredFeature> f;
    std::uniform_real_distribution<float> u(0, 1);
    for (const auto& k : q.keypoints) f.push_back({k.x, k.y, u(rng)});
    shuffled.push_back(f);
    boxes.push_back(tasks.tasks[t].changes);
    eval::clip_boxes(boxes.back(), img.cols, img.rows);
  }
  const double random_iair = eval::merged_rank_iair(shuffled, boxes).iair;
  INFO("IAIR " << rep.iair << " (without prior " << rep.iair_without_motion_prior << "), random " << random_iair
               << ", top10 " << rep.localization.top10);
  // The scorer itself ranks changes far above chance. The motion prior at SPEC.md's
  // Tm = 10 px judges nearly every match anomalous (docs/motion_prior.md), which costs
  // merged-rank IAIR; it must still beat chance.
  REQUIRE(rep.iair_without_motion_prior < 0.5 * random_iair);
  REQUIRE(rep.iair_paper < random_iair);
  // The default (verified) scorer is the report's own, with QUALITY.md's measures. This
  // 320x240, 5 Hz loop has ~70 features a query and few geometric inliers: the verified
  // scorer is not at its best here (test_quality.cpp measures it where it is meant to work),
  // but it ranks changes above chance.
  REQUIRE(rep.scorer == "verified");
  REQUIRE(rep.scorers.size() == 1);
  REQUIRE(rep.iair_ideal == Approx(eval::ideal_iair(rep.boxes)));
  REQUIRE(rep.auc > 0.6);
  REQUIRE(rep.median_box_rank > 0);
  REQUIRE(rep.iair_vs_r.size() == 2);
}

TEST_CASE("evaluate_tasks sweeps B and the keyframe step on the same localization", "[facade][sim]") {
  const Dataset& d = dataset();
  const ChangeDetector& det = built().det;
  const eval::TaskSet tasks = eval::TaskSet::Read(d.dir + "/tasks.json");
  const int map_bits = det.options().bits;
  const int map_step = det.options().egomotion.keyframe_step;
  REQUIRE(map_bits == 128);
  // The map's keyframes are every map_step-th frame, so the sweep's step = map_step must
  // reproduce the main result.
  std::vector<int> every;
  for (int f = 0; f < static_cast<int>(det.size()); f += map_step) every.push_back(f);
  REQUIRE(det.keyframes() == every);

  EvaluationOptions eo;
  eo.max_tasks = 12;
  eo.sweep_bits = {16, map_bits, 256};
  eo.sweep_keyframe_step = {1, map_step, 3 * map_step};
  std::vector<std::string> stages;
  const EvaluationReport rep =
      evaluate_tasks(det, tasks, d.dir, eo, [&](const std::string& s, std::size_t, std::size_t) {
        if (stages.empty() || stages.back() != s) stages.push_back(s);
      });
  REQUIRE(rep.tasks == 12);
  REQUIRE(rep.boxes > 0);
  REQUIRE(rep.iair_vs_bits.size() == 3);
  REQUIRE(rep.prior_effect_vs_keyframe_step.size() == 3);
  REQUIRE(std::find(stages.begin(), stages.end(), "sweep features") != stages.end());
  // Features of the references re-extracted from the images: at the map's own B they are
  // exactly the stored ones.
  const BitsSweepRow& b16 = rep.iair_vs_bits[0];
  const BitsSweepRow& b128 = rep.iair_vs_bits[1];
  const BitsSweepRow& b256 = rep.iair_vs_bits[2];
  INFO("IAIR " << rep.iair << " / " << rep.iair_without_motion_prior << "; B=16 " << b16.iair << " / "
               << b16.iair_without_motion_prior << ", B=128 " << b128.iair << ", B=256 " << b256.iair << " / "
               << b256.iair_without_motion_prior);
  REQUIRE(b128.bits == map_bits);
  REQUIRE(b128.iair == rep.iair_paper);  // the sweeps use the paper scorer
  REQUIRE(b128.iair_without_motion_prior == rep.iair_without_motion_prior);
  REQUIRE(b128.prior_effect.better == rep.prior_effect.better);
  REQUIRE(b128.prior_effect.worse == rep.prior_effect.worse);
  // Other code lengths change the Hamming distances, hence the ranking.
  REQUIRE(b16.iair_without_motion_prior != b128.iair_without_motion_prior);
  REQUIRE(b256.iair_without_motion_prior != b128.iair_without_motion_prior);
  REQUIRE(b16.iair != b128.iair);

  const KeyframeStepRow& s1 = rep.prior_effect_vs_keyframe_step[0];
  const KeyframeStepRow& s10 = rep.prior_effect_vs_keyframe_step[1];
  const KeyframeStepRow& s30 = rep.prior_effect_vs_keyframe_step[2];
  INFO("step 1: " << s1.iair << " / " << s1.iair_without_motion_prior << " better " << s1.prior_effect.better
                  << "; step 30: " << s30.iair << " / " << s30.iair_without_motion_prior);
  REQUIRE(s10.step == map_step);
  REQUIRE(s10.iair == rep.iair_paper);
  REQUIRE(s10.iair_without_motion_prior == rep.iair_without_motion_prior);
  REQUIRE(s10.prior_effect.better == rep.prior_effect.better);
  REQUIRE(s10.prior_effect.equal == rep.prior_effect.equal);
  double mean_refs = 0;
  for (const auto& t : rep.per_task) mean_refs += double(t.references.size()) / rep.per_task.size();
  REQUIRE(s10.references_per_task == Approx(mean_refs));
  // Denser keyframes keep more distinct references (step 1: the retrieved frames themselves).
  REQUIRE(s1.references_per_task >= s10.references_per_task);
  REQUIRE(s10.references_per_task >= s30.references_per_task);
  REQUIRE(s1.references_per_task == Approx(10.0));
  REQUIRE(s1.iair_without_motion_prior != s10.iair_without_motion_prior);
  // Extracted: every B-sweep reference, plus the step-1 and step-30 references that are not
  // keyframes of the map (step 30 uses only keyframes: 30 is a multiple of 10).
  std::set<int> refs_b;
  for (const auto& t : rep.per_task) refs_b.insert(t.references.begin(), t.references.end());
  REQUIRE(rep.sweep_frames_extracted > refs_b.size());
  REQUIRE(rep.sweep_ms > 0);

  const Json j = rep.to_json();
  REQUIRE(j.at("iair_vs_bits").size() == 3);
  REQUIRE(j.at("iair_vs_bits").at(std::size_t{1}).at("B").as_int() == map_bits);
  REQUIRE(j.at("iair_vs_bits").at(std::size_t{1}).at("iair").as_number() == rep.iair_paper);
  for (const char* k : {"step", "better_share", "better", "worse", "equal", "iair", "iair_without_motion_prior"})
    REQUIRE(j.at("prior_effect_vs_keyframe_step").at(std::size_t{0}).contains(k));

  SECTION("bad sweep values and a wrong image folder are refused") {
    EvaluationOptions bad;
    bad.max_tasks = 1;
    bad.sweep_bits = {8};
    REQUIRE_THROWS_WITH(evaluate_tasks(det, tasks, d.dir, bad), Catch::Contains("got 8"));
    bad.sweep_bits = {};
    bad.sweep_keyframe_step = {0};
    REQUIRE_THROWS_WITH(evaluate_tasks(det, tasks, d.dir, bad), Catch::Contains("got 0"));
    // The map's images must come from a sequence of the map's length.
    const std::string other = test::temp_dir("facade_sweep_images");
    std::filesystem::create_directories(other + "/images");
    for (int i = 0; i < 3; ++i)
      std::filesystem::copy_file(Sequence::Open(d.dir)->frame(i).image_path,
                                 other + "/images/" + std::to_string(100000 + i) + ".png",
                                 std::filesystem::copy_options::overwrite_existing);
    bad.sweep_keyframe_step = {1};
    bad.map_sequence = other;
    REQUIRE_THROWS_WITH(evaluate_tasks(det, tasks, d.dir, bad), Catch::Contains("3 frames"));
  }
}

TEST_CASE("ChangeDetector save and load, concurrency and bad queries", "[facade][sim]") {
  const Dataset& d = dataset();
  const ChangeDetector& det = built().det;
  const eval::TaskSet tasks = eval::TaskSet::Read(d.dir + "/tasks.json");
  SECTION("save and load give the same answers; corrupt maps are refused") {
    const std::string path = test::temp_dir("facade_saveload") + "/facade.map";
    det.save(path);
    const ChangeDetector loaded = ChangeDetector::load(path);
    REQUIRE(loaded.size() == det.size());
    REQUIRE(loaded.keyframes() == det.keyframes());
    REQUIRE((loaded.motion_prior() != nullptr) == (det.motion_prior() != nullptr));
    const cv::Mat img = cv::imread(d.dir + "/" + tasks.tasks[0].query);
    DetectOptions o;
    o.exclude_frame = tasks.tasks[0].query_frame;
    o.exclusion = tasks.exclusion;
    // Exact NBNN on both (the fast search's approximate word look-up is not part of what
    // is saved), then the same references scored by both.
    QueryOptions exact = det.options().localization;
    exact.exact = true;
    exact.exclude_frame = o.exclude_frame;
    exact.exclusion = o.exclusion;
    const auto la = det.localizer().localize(img, exact);
    const auto lb = loaded.localizer().localize(img, exact);
    REQUIRE(la.size() == lb.size());
    for (std::size_t i = 0; i < la.size(); ++i) {
      REQUIRE(la[i].frame == lb[i].frame);
      REQUIRE(la[i].distance == lb[i].distance);
    }
    const DetectionResult a = det.detect(img, o);
    const auto qa = det.extract_query(img);
    const auto sa = det.score_against(qa, a.references, true);
    const auto sb = loaded.score_against(loaded.extract_query(img), a.references, true);
    REQUIRE(sa.size() == sb.size());
    for (std::size_t i = 0; i < sa.size(); ++i) {
      REQUIRE(sa[i].likelihood == sb[i].likelihood);
      REQUIRE(sa[i].reference_frame == sb[i].reference_frame);
    }
    for (const int f : a.references) REQUIRE(std::abs(f - o.exclude_frame) > o.exclusion);
    REQUIRE(a.ms.count("localize"));
    REQUIRE_THROWS_AS(ChangeDetector::load(d.dir + "/tasks.json"), IoError);
  }

  SECTION("concurrent detect calls give exactly the serial results") {
    std::vector<cv::Mat> images;
    for (std::size_t t = 0; t < std::min<std::size_t>(4, tasks.tasks.size()); ++t)
      images.push_back(cv::imread(d.dir + "/" + tasks.tasks[t].query));
    std::vector<DetectionResult> serial;
    for (const auto& im : images) serial.push_back(det.detect(im));
    std::vector<std::vector<DetectionResult>> par(4, std::vector<DetectionResult>(images.size()));
    std::vector<std::thread> threads;
    for (int th = 0; th < 4; ++th)
      threads.emplace_back([&, th] {
        for (std::size_t i = 0; i < images.size(); ++i) par[th][i] = det.detect(images[(i + th) % images.size()]);
      });
    for (auto& t : threads) t.join();
    for (int th = 0; th < 4; ++th)
      for (std::size_t i = 0; i < images.size(); ++i) {
        const auto& s = serial[(i + th) % images.size()];
        const auto& p = par[th][i];
        REQUIRE(s.references == p.references);
        REQUIRE(s.features.size() == p.features.size());
        for (std::size_t k = 0; k < s.features.size(); ++k) REQUIRE(s.features[k].likelihood == p.features[k].likelihood);
      }
  }

  SECTION("bad queries raise clear errors") {
    REQUIRE_THROWS_WITH(det.detect(cv::Mat()), Catch::Contains("empty"));
    REQUIRE_THROWS_AS(det.detect(cv::Mat(10, 10, CV_32F, cv::Scalar(0))), std::invalid_argument);
    // A black frame has no features: an answer with none, not a crash.
    const DetectionResult r = det.detect(cv::Mat(240, 320, CV_8UC3, cv::Scalar::all(0)));
    REQUIRE(r.features.empty());
  }
}

TEST_CASE("ChangeDetector::add_frames extends a map without rebuilding it", "[facade][sim]") {
  const Dataset& d = dataset();
  const auto seq = Sequence::Open(d.dir);
  // A small base map (a third of the route, a tiny vocabulary) keeps this test cheap.
  const std::size_t half = seq->size() / 3;
  ChangeDetectorOptions o = small_options();
  o.bolcf.vocabulary.words = 512;
  o.motion_prior.rounds = 5;
  ChangeDetector det(o);
  // Build from the first half only, through a sub-sequence folder of symlinks.
  const std::string part = test::temp_dir("facade_half");
  std::filesystem::create_directories(part + "/images");
  for (std::size_t i = 0; i < half; ++i)
    std::filesystem::create_symlink(seq->frame(i).image_path,
                                    part + "/images/" + std::filesystem::path(seq->frame(i).image_path).filename().string());
  std::filesystem::copy_file(d.dir + "/calib.txt", part + "/calib.txt");
  det.build_map(*Sequence::Open(part));
  REQUIRE(det.size() == half);
  const auto kf_before = det.keyframes();
  const std::size_t added = 60;
  const MapBuildStats st = det.add_frames(*seq, half, added);
  REQUIRE(det.size() == half + added);
  REQUIRE(st.frames == added);
  REQUIRE(det.keyframes().size() > kf_before.size());
  REQUIRE(det.localizer().index().size() == half + added);
  REQUIRE(det.frames().back().image_path == seq->frame(half + added - 1).image_path);
  // The added frames are found again by localization.
  const auto top = det.localize(seq->load_image(half + added / 2), 3);
  REQUIRE(std::abs(top.front().frame - static_cast<int>(half + added / 2)) <= 3);
  const std::string path = part + "/extended.map";
  det.save(path);
  REQUIRE(ChangeDetector::load(path).size() == half + added);
  REQUIRE_THROWS_AS(ChangeDetector().add_frames(*seq), std::runtime_error);
}

TEST_CASE("a freshly built map and its saved copy give the same scores (keyframes kept as stored)", "[facade][sim]") {
  const Dataset& d = dataset();
  const auto seq = Sequence::Open(d.dir);
  const eval::TaskSet tasks = eval::TaskSet::Read(d.dir + "/tasks.json");
  // A small map (the first quarter of the route, a tiny vocabulary), exact NBNN (the fast
  // search's approximate word look-up is not what this test is about).
  ChangeDetectorOptions o = small_options();
  o.bolcf.vocabulary.words = 512;
  o.motion_prior.rounds = 5;
  o.localization.exact = true;
  const std::string part = test::temp_dir("facade_built_loaded");
  std::filesystem::create_directories(part + "/images");
  for (std::size_t i = 0; i < seq->size() / 4; ++i)
    std::filesystem::create_symlink(seq->frame(i).image_path,
                                    part + "/images/" + std::filesystem::path(seq->frame(i).image_path).filename().string());
  std::filesystem::copy_file(d.dir + "/calib.txt", part + "/calib.txt");
  ChangeDetector built_det(o);
  built_det.build_map(*Sequence::Open(part));
  REQUIRE(built_det.calibration() != nullptr);
  const std::string path = part + "/m.map";
  built_det.save(path);
  const ChangeDetector loaded = ChangeDetector::load(path, built_det.options());
  // Frames (no poses: the folder has no poses.txt) and odometry as built.
  REQUIRE(loaded.frames().size() == built_det.frames().size());
  for (std::size_t i = 0; i < loaded.frames().size(); ++i) {
    const MapFrame &a = built_det.frames()[i], &b = loaded.frames()[i];
    REQUIRE(b.index == a.index);
    REQUIRE(b.timestamp == a.timestamp);
    REQUIRE(b.image_path == a.image_path);
    REQUIRE(!a.pose);
    REQUIRE(!b.pose);
    REQUIRE(b.keyframe == a.keyframe);
    REQUIRE(b.anomaly == a.anomaly);
    REQUIRE(b.curvature_deg == a.curvature_deg);
    const OdometryFrame &oa = built_det.odometry()[i], &ob = loaded.odometry()[i];
    REQUIRE(ob.R == oa.R);
    REQUIRE(ob.t == oa.t);
    REQUIRE(ob.status == oa.status);
    REQUIRE((ob.keyframe == oa.keyframe && ob.anomaly == oa.anomaly && ob.parallax == oa.parallax));
  }
  // Every keyframe's features in memory are the stored ones, bit for bit.
  REQUIRE(loaded.keyframes() == built_det.keyframes());
  for (int k : built_det.keyframes()) {
    const sbow::ImageFeatures a = built_det.keyframe_features(k), b = loaded.keyframe_features(k);
    REQUIRE(a.size() == b.size());
    REQUIRE(a.codes.data() == b.codes.data());
    REQUIRE(std::memcmp(a.keypoints.data(), b.keypoints.data(), a.size() * sizeof(Keypoint)) == 0);
  }
  int compared = 0;
  for (std::size_t t = 0; t < tasks.tasks.size() && compared < 4; t += 3, ++compared) {
    const cv::Mat img = cv::imread(d.dir + "/" + tasks.tasks[t].query);
    const DetectionResult a = built_det.detect(img), b = loaded.detect(img);
    INFO("task " << t);
    REQUIRE(a.references == b.references);
    REQUIRE(!a.references.empty());
    REQUIRE(a.features.size() == b.features.size());
    for (std::size_t i = 0; i < a.features.size(); ++i) {
      REQUIRE(a.features[i].x == b.features[i].x);
      REQUIRE(a.features[i].likelihood == b.features[i].likelihood);
      REQUIRE(a.features[i].reference_frame == b.features[i].reference_frame);
    }
    REQUIRE(a.false_alarm == b.false_alarm);
    REQUIRE(a.regions.size() == b.regions.size());
    for (std::size_t i = 0; i < a.regions.size(); ++i) {
      REQUIRE(a.regions[i].score == b.regions[i].score);
      REQUIRE(a.regions[i].members == b.regions[i].members);
    }
  }
  REQUIRE(compared == 4);
}

TEST_CASE("map.frames: layout 2 (shared path prefixes, poses only when known), layout 1 still loads", "[facade][sim]") {
  const ChangeDetector& det = built().det;
  const std::string dir = test::temp_dir("facade_frames_layouts");
  det.save(dir + "/m.map");
  std::vector<std::pair<std::string, std::vector<std::uint8_t>>> sections;
  {
    const MapFileReader r(dir + "/m.map");
    for (const auto& s : r.sections()) sections.emplace_back(s.name, r.read(s.name));
  }
  const auto with_frames = [&](const std::string& name, const std::vector<std::uint8_t>& frames) {
    MapFileWriter w;
    for (const auto& [n, b] : sections) w.add_section(n, n == ChangeDetector::kFramesSection ? frames : b);
    const std::string p = dir + "/" + name + ".map";
    w.write(p);
    return p;
  };
  const auto same_frames = [&](const ChangeDetector& other) {
    REQUIRE(other.frames().size() == det.frames().size());
    for (std::size_t i = 0; i < det.frames().size(); ++i) {
      const MapFrame &a = det.frames()[i], &b = other.frames()[i];
      REQUIRE(b.index == a.index);
      REQUIRE(b.timestamp == a.timestamp);
      REQUIRE(b.image_path == a.image_path);
      REQUIRE(b.pose.has_value() == a.pose.has_value());
      if (a.pose) REQUIRE(b.pose->to_row_major() == a.pose->to_row_major());
      REQUIRE(b.keyframe == a.keyframe);
      REQUIRE(b.anomaly == a.anomaly);
      REQUIRE(b.curvature_deg == a.curvature_deg);
    }
  };
  std::vector<std::uint8_t> v2;
  for (const auto& [n, b] : sections)
    if (n == ChangeDetector::kFramesSection) v2 = b;
  REQUIRE(v2.size() >= 16);
  REQUIRE(v2[0] == 2);
  same_frames(ChangeDetector::load(dir + "/m.map"));
  // Layout 1, as builds before layout 2 wrote it.
  ByteWriter b1;
  b1.put_u64(det.frames().size());
  for (const auto& f : det.frames()) {
    b1.put_i32(f.index);
    b1.put_f64(f.timestamp);
    b1.put_string(f.image_path);
    b1.put_u8(f.pose ? 1 : 0);
    const auto a = f.pose ? f.pose->to_row_major() : std::array<double, 12>{};
    for (double v : a) b1.put_f64(v);
    b1.put_u8(static_cast<std::uint8_t>((f.keyframe ? 1 : 0) | (f.anomaly ? 2 : 0)));
    b1.put_f64(f.curvature_deg);
  }
  const std::vector<std::uint8_t> v1 = b1.take();
  INFO("layout 1: " << v1.size() << " bytes, layout 2: " << v2.size());
  REQUIRE(v2.size() + 20 * det.frames().size() < v1.size());  // the image paths share their folder
  same_frames(ChangeDetector::load(with_frames("v1", v1)));
  // Damaged layout 2: frame 0's flags byte, its shared prefix (no previous path), frame 1's
  // prefix longer than frame 0's path, a newer layout, a cut.
  const auto error_of = [&](const std::string& name, const std::function<void(std::vector<std::uint8_t>&)>& edit) {
    std::vector<std::uint8_t> b = v2;
    edit(b);
    try {
      ChangeDetector::load(with_frames(name, b));
    } catch (const IoError& e) {
      return std::string(e.what());
    }
    return std::string("(no error)");
  };
  const std::size_t frame0 = 16;  // u32 2, u32 0xFFFFFFFF, u64 frames
  CHECK_THAT(error_of("flags", [&](auto& b) { b[frame0 + 8] = 8; }), Catch::Contains("frame 0 has flags 8"));
  CHECK_THAT(error_of("shared0", [&](auto& b) { b[frame0 + 9] = 1; }),
             Catch::Contains("frame 0 shares 1 bytes of the previous image path (there is none)"));
  const std::size_t path0 = det.frames()[0].image_path.size();
  const std::size_t frame1 = frame0 + 8 + 1 + 2 + 4 + path0 + (det.frames()[0].pose ? 96 : 0) + 8;
  CHECK_THAT(error_of("shared1", [&](auto& b) { b[frame1 + 9] = 0xFF; b[frame1 + 10] = 0xFF; }),
             Catch::Contains("frame 1 shares 65535 bytes of the previous image path, which has " + std::to_string(path0)));
  CHECK_THAT(error_of("newer", [&](auto& b) { b[0] = 3; }),
             Catch::Contains("'map.frames': layout 3 (a newer changedet wrote it)"));
  CHECK_THAT(error_of("cut", [&](auto& b) { b.resize(b.size() - 3); }), Catch::Contains("map.frames"));
  CHECK_THAT(error_of("trailing", [&](auto& b) { b.push_back(0); }), Catch::Contains("unexpected trailing bytes"));
}

TEST_CASE("read_options_file takes SPEC names and refuses typos", "[facade]") {
  const std::string dir = test::temp_dir("facade_options");
  {
    cv::FileStorage fs(dir + "/o.yaml", cv::FileStorage::WRITE);
    fs << "R" << 5 << "B" << 64 << "Tm" << 12.5 << "motion_prior" << 0 << "keyframe_mode" << "track_survival";
  }
  const ChangeDetectorOptions o = read_options_file(dir + "/o.yaml");
  REQUIRE(o.localization.top_r == 5);
  REQUIRE(o.bits == 64);
  REQUIRE(o.motion_prior.tm == 12.5);
  REQUIRE_FALSE(o.learn_motion_prior);
  REQUIRE(o.egomotion.keyframe_mode == KeyframeMode::TrackSurvival);
  REQUIRE(o.to_json().at("B").as_int() == 64);
  {
    cv::FileStorage fs(dir + "/bad.yaml", cv::FileStorage::WRITE);
    fs << "Rr" << 5;
  }
  REQUIRE_THROWS_WITH(read_options_file(dir + "/bad.yaml"), Catch::Contains("Rr"));
  {
    cv::FileStorage fs(dir + "/bad2.yaml", cv::FileStorage::WRITE);
    fs << "B" << 7;
  }
  REQUIRE_THROWS_WITH(read_options_file(dir + "/bad2.yaml"), Catch::Contains("bits"));
  REQUIRE_THROWS_AS(read_options_file(dir + "/missing.yaml"), IoError);
  ChangeDetectorOptions s;
  set_option(s, "K", "7");
  set_option(s, "keyframe_mode", "every_n");
  REQUIRE(s.scorer.k == 7);
  set_option(s, "registered_flow", "fast");
  REQUIRE(s.registered.flow == "fast");
  set_option(s, "registered_peak_extent_threshold", "2.5");
  REQUIRE(s.registered.peak_extent_threshold == 2.5f);
  set_option(s, "knn_words", "64");
  set_option(s, "tree_checks", "256");
  set_option(s, "max_rerank", "40");
  REQUIRE((s.localization.knn_words == 64 && s.localization.tree_checks == 256 && s.localization.max_rerank == 40));
  set_option(s, "registered_flow", "slow");
  REQUIRE_THROWS_WITH(s.check(), Catch::Contains("ultrafast, fast or medium"));
  set_option(s, "registered_flow", "medium");
  REQUIRE_THROWS_WITH(set_option(s, "K", "7.5"), Catch::Contains("integer"));
  REQUIRE_THROWS_WITH(set_option(s, "motion_prior", "2"), Catch::Contains("0 or 1"));
  REQUIRE_THROWS_WITH(set_option(s, "nope", "1"), Catch::Contains("nope"));
}

TEST_CASE("nearest_keyframe and nearest_keyframes: nearest by view index, the earlier on a tie", "[facade]") {
  const std::vector<int> kf = {0, 10, 20};
  REQUIRE(ChangeDetector::nearest_keyframe(-3, kf) == 0);
  REQUIRE(ChangeDetector::nearest_keyframe(4, kf) == 0);
  REQUIRE(ChangeDetector::nearest_keyframe(5, kf) == 0);  // tie: the earlier
  REQUIRE(ChangeDetector::nearest_keyframe(6, kf) == 10);
  REQUIRE(ChangeDetector::nearest_keyframe(20, kf) == 20);
  REQUIRE(ChangeDetector::nearest_keyframe(99, kf) == 20);
  REQUIRE(ChangeDetector::nearest_keyframes({{6, 0}, {14, 0}, {4, 0}, {26, 0}}, kf) == std::vector<int>{10, 0, 20});
  REQUIRE(ChangeDetector::nearest_keyframes({{6, 0}}, {}).empty());
}

TEST_CASE("concurrent_stages: the same map and the same detections as one stage after another", "[facade][sim]") {
  const Dataset& d = dataset();
  const auto seq = Sequence::Open(d.dir);
  ChangeDetectorOptions one_by_one = small_options();
  one_by_one.concurrent_stages = false;
  ChangeDetectorOptions concurrent = small_options();
  concurrent.concurrent_stages = true;
  const std::string dir = test::temp_dir("facade_concurrent_stages");
  const auto file_bytes = [](const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
  };

  SECTION("build_map writes the same file, and its progress reports come in the same order") {
    std::vector<std::string> stages_a, stages_b;
    const auto recorder = [](std::vector<std::string>& stages) {
      return [&stages](const std::string& stage, std::size_t, std::size_t) {
        if (stages.empty() || stages.back() != stage) stages.push_back(stage);
      };
    };
    ChangeDetector a(one_by_one), b(concurrent);
    a.build_map(*seq, recorder(stages_a));
    b.build_map(*seq, recorder(stages_b));
    a.save(dir + "/a.map");
    b.save(dir + "/b.map");
    REQUIRE(stages_a == stages_b);
    REQUIRE(file_bytes(dir + "/a.map") == file_bytes(dir + "/b.map"));
  }

  SECTION("detect gives the same localization, scores and regions") {
    ChangeDetector det = ChangeDetector::load(test::facade_map_path());
    const eval::TaskSet tasks = eval::TaskSet::Read(d.dir + "/tasks.json");
    for (std::size_t t = 0; t < std::min<std::size_t>(3, tasks.tasks.size()); ++t) {
      const cv::Mat img = cv::imread(d.dir + "/" + tasks.tasks[t].query);
      det.mutable_options().concurrent_stages = false;
      const DetectionResult a = det.detect(img);
      det.mutable_options().concurrent_stages = true;
      const DetectionResult b = det.detect(img);
      REQUIRE(a.references == b.references);
      REQUIRE(a.localization.size() == b.localization.size());
      for (std::size_t i = 0; i < a.localization.size(); ++i) REQUIRE(a.localization[i].distance == b.localization[i].distance);
      REQUIRE(a.features.size() == b.features.size());
      for (std::size_t i = 0; i < a.features.size(); ++i) REQUIRE(a.features[i].likelihood == b.features[i].likelihood);
      REQUIRE(a.regions.size() == b.regions.size());
      for (std::size_t i = 0; i < a.regions.size(); ++i) {
        const Box &ra = a.regions[i].box, &rb = b.regions[i].box;
        REQUIRE((ra.x0 == rb.x0 && ra.y0 == rb.y0 && ra.x1 == rb.x1 && ra.y1 == rb.y1));
        REQUIRE(a.regions[i].score == b.regions[i].score);
      }
      // The concurrent path registers the references beside the extraction: the same evidence.
      REQUIRE(b.ms.count("register") == 1);
      REQUIRE(a.ms.count("register") == 0);
      // (Whether it also prepares the verified scorer's geometry and probes before the evidence
      // depends on how far the other thread got; the results are the same either way.)
      const double prepare_ms = b.ms.count("prepare") ? b.ms.at("prepare") : 0.0;
      REQUIRE(a.registration_residual >= 0);
      REQUIRE(a.registration_residual == b.registration_residual);
      REQUIRE(a.registered_references == b.registered_references);
      REQUIRE(b.ms.at("total") <=
              b.ms.at("localize") + b.ms.at("register") + b.ms.at("extract") + prepare_ms + b.ms.at("score") +
                  1e-6);
    }
  }

  SECTION("a callback that throws in the BoLCF stage stops the build with its exception and leaves no map") {
    ChangeDetector det(concurrent);
    const auto cancel = [](const std::string& stage, std::size_t done, std::size_t) {
      if (stage == "localization index" && done == 5) throw std::runtime_error("cancelled at frame 5");
    };
    REQUIRE_THROWS_WITH(det.build_map(*seq, cancel), "cancelled at frame 5");
    REQUIRE_FALSE(det.has_map());
    const auto cancel_odometry = [](const std::string& stage, std::size_t done, std::size_t) {
      if (stage == "odometry" && done == 5) throw std::runtime_error("cancelled odometry");
    };
    REQUIRE_THROWS_WITH(det.build_map(*seq, cancel_odometry), "cancelled odometry");
    REQUIRE_FALSE(det.has_map());
  }
}
