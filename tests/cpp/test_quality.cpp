// Ground-truthed quality of the default scorer (issue #14): on a small simulated pair-mode
// set (map traversal + query traversal under other lighting, 640x480), the verified scorer
// must beat the paper's scorer and the flow-difference baseline on the same localization and
// the same points, by a margin. The same map serves the facade's region and query-size tests.
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/changedet.hpp"
#include "changedet/sim.hpp"
#include "facade_fixture.hpp"
#include "test_util.hpp"

using namespace changedet;

namespace {

struct PairSet {
  std::string dir, map;
};

const PairSet& pair_set() {
  static const PairSet p = [] {
    PairSet s;
    const std::string root = test::facade_shared_root();
    s.dir = root + "/pair640";
    s.map = root + "/pair640.map";
    test::FileLock lock(root + "/pair_lock");
    if (!std::filesystem::exists(s.dir + "/DONE")) {
      std::filesystem::remove_all(s.dir);
      sim::Options o;
      o.mode = sim::Mode::Pair;
      o.width = 640;
      o.height = 480;
      o.fx = o.fy = 795.0 * 640 / 1024;
      o.frames = 160;
      o.seed = 5;
      sim::simulate(o, s.dir);
      std::ofstream(s.dir + "/DONE") << "ok\n";
    }
    bool fresh = false;
    if (std::filesystem::exists(s.map)) {
      try {
        // A map of an older build (no calibration section) is made again.
        fresh = ChangeDetector::load(s.map).calibration() != nullptr;
      } catch (const std::exception&) {
      }
    }
    if (!fresh) {
      ChangeDetector det;
      det.build_map(*Sequence::Open(s.dir));
      det.save(s.map);
    }
    return s;
  }();
  return p;
}

}  // namespace

TEST_CASE("the verified scorer beats the paper's scorer and flow_difference on a simulated pair", "[quality][sim]") {
  const PairSet& p = pair_set();
  const ChangeDetector det = ChangeDetector::load(p.map);
  REQUIRE(det.background_model() == nullptr);  // a moving camera: no background model
  const eval::TaskSet tasks = eval::TaskSet::Read(p.dir + "/tasks.json");
  EvaluationOptions eo;
  eo.scorers = {"paper", "paper_noprior", "flow_difference", "random"};
  const EvaluationReport rep = evaluate_tasks(det, tasks, p.dir, eo);
  REQUIRE(rep.scorers.size() == 5);
  const ScorerRow& v = rep.scorers[0];
  REQUIRE(v.name == "verified");
  for (const ScorerRow& o : rep.scorers) {
    INFO(o.name << ": IAIR " << o.iair << " = " << o.iair / o.iair_ideal << " x ideal, AUC " << o.auc << ", AP30 "
                << o.regions30.ap << ", " << o.ms << " ms");
    CHECK(o.available);
    if (o.name == "verified") continue;
    // Feature AUC: a clear margin over every other scorer.
    CHECK(v.auc >= o.auc + 0.05);
    // Merged ranking and regions: better than each of them.
    CHECK(v.iair < o.iair);
    CHECK(v.regions30.ap > o.regions30.ap);
  }
  CHECK(v.auc > 0.85);
  CHECK(v.iair / v.iair_ideal < 2.5);
  // The map's own calibration on the other traversal. Its keyframes are scored against their
  // neighbours of the same traversal and light, so the registered images' evidence of a query
  // under other light (cast shadows in the map, none in the query) is heavier-tailed than the
  // map's null: the rates are optimistic, measured here 0.21 / 0.070 / 0.025 at alpha 0.1 /
  // 0.01 / 0.001 (docs/quality.md: 1.5-4x on the larger sets). Bounds at about 1.5x those, and
  // the boxes far more often alarmed than the static features.
  REQUIRE(det.calibration() != nullptr);
  REQUIRE(rep.calibration.size() == 3);
  const double most_static[3] = {0.3, 0.1, 0.04};
  for (std::size_t k = 0; k < rep.calibration.size(); ++k) {
    const CalibrationRow& c = rep.calibration[k];
    INFO("alpha " << c.alpha << ": static " << c.static_rate << ", boxes " << c.box_recall);
    CHECK(c.static_rate <= most_static[k]);
    CHECK(c.box_recall >= 3.5 * c.static_rate);
  }
  CHECK(rep.calibration[1].box_recall >= 0.2);
  const Json j = rep.to_json();
  for (const char* k : {"iair_ideal", "auc", "ap30", "ap50", "median_box_rank", "scorer", "scorers", "calibration"})
    REQUIRE(j.contains(k));
  for (const char* k : {"name", "iair", "median_box_rank", "auc", "ap30", "ap50", "ms"})
    REQUIRE(j.at("scorers").at(std::size_t{0}).contains(k));
}

TEST_CASE("detect returns change regions, and a query of another size gets results in its own pixels",
          "[facade][regions][sim]") {
  const PairSet& p = pair_set();
  const ChangeDetector det = ChangeDetector::load(p.map);
  const eval::TaskSet tasks = eval::TaskSet::Read(p.dir + "/tasks.json");
  const cv::Mat query = cv::imread(p.dir + "/" + tasks.tasks[2].query);
  const DetectionResult r = det.detect(query);
  REQUIRE(r.scorer == Scorer::Verified);
  REQUIRE(!r.regions.empty());
  for (std::size_t k = 0; k < r.regions.size(); ++k) {
    const auto& g = r.regions[k];
    REQUIRE(g.features == static_cast<int>(g.members.size()));
    REQUIRE((g.box.x0 >= 0 && g.box.x1 <= query.cols && g.box.y0 >= 0 && g.box.y1 <= query.rows && !g.box.empty()));
    if (k > 0) REQUIRE(g.score <= r.regions[k - 1].score);
    // A blob of image evidence may hold no scored point (more blobs than peak points, or a
    // peak clamped off it at the border): it scores weight x its peak evidence.
    if (g.members.empty()) {
      REQUIRE(g.features == 0);
      REQUIRE(g.score > 0);
      continue;
    }
    // Each region's best feature ranks first: it carries the region's score.
    float best = -1e30f;
    for (int i : g.members) best = std::max(best, r.features[i].likelihood);
    REQUIRE(best == Approx(g.score + ChangeDetector::kRegionPeakBonus));
    // Its false-alarm rate is its best member's, from the raw score (before the bonus).
    float fa = 1;
    for (int i : g.members) fa = std::min(fa, r.false_alarm[i]);
    REQUIRE(g.false_alarm == fa);
  }
  // One false-alarm rate per feature, lower for higher raw scores (away from the region peaks).
  REQUIRE(r.false_alarm.size() == r.features.size());
  for (float fa : r.false_alarm) REQUIRE((fa > 0 && fa <= 1));
  // Probe points: more points than the query's own features.
  REQUIRE(r.features.size() > det.extract_query(query).size());
  // The paper's scorer keeps SPEC.md's points and gets regions too.
  DetectOptions paper;
  paper.scorer = Scorer::Paper;
  const DetectionResult rp = det.detect(query, paper);
  REQUIRE(rp.features.size() == det.extract_query(query).size());

  // Twice the size (each pixel doubled): resized back internally to exactly the map's
  // image, so every result is the original's, doubled.
  cv::Mat big;
  cv::resize(query, big, cv::Size(), 2, 2, cv::INTER_NEAREST);
  const DetectionResult rb = det.detect(big);
  REQUIRE(rb.image_size == big.size());
  REQUIRE(rb.features.size() == r.features.size());
  for (std::size_t i = 0; i < r.features.size(); ++i) {
    REQUIRE(rb.features[i].x == Approx(2 * r.features[i].x));
    REQUIRE(rb.features[i].y == Approx(2 * r.features[i].y));
    REQUIRE(rb.features[i].scale == Approx(2 * r.features[i].scale));
    REQUIRE(rb.features[i].likelihood == Approx(r.features[i].likelihood));
  }
  REQUIRE(rb.regions.size() == r.regions.size());
  for (std::size_t k = 0; k < r.regions.size(); ++k) {
    REQUIRE(rb.regions[k].box.x0 == Approx(2 * r.regions[k].box.x0));
    REQUIRE(rb.regions[k].box.y1 == Approx(2 * r.regions[k].box.y1));
  }
  // Another aspect ratio is stretched to the map's (documented), and still scored.
  cv::Mat wide;
  cv::resize(query, wide, cv::Size(800, 450));
  const DetectionResult rw = det.detect(wide);
  for (const auto& f : rw.features) REQUIRE((f.x >= 0 && f.x < 800 && f.y >= 0 && f.y < 450));
}

// ---- the online detector (issue #15) on the same pair ---------------------------------

TEST_CASE("the stream localizes a simulated query traversal and relocalizes after kidnaps", "[stream][sim]") {
  const PairSet& p = pair_set();
  const ChangeDetector det = ChangeDetector::load(p.map);
  StreamEvaluationOptions o;
  o.kidnap_trials = 6;
  o.kidnap_jump = 60;  // the traversal is 160 frames
  o.settle_frames = 5;
  o.max_recovery_frames = 20;
  const StreamLocalizationStats st = evaluate_stream_localization(det, p.dir, 0, o);
  INFO("stream top1 " << st.top1 << " single " << st.top1_single << ", median error " << st.median_error_m
                      << " m (single " << st.median_error_single_m << "), kidnaps " << st.relocalized_within << "/"
                      << st.kidnap_trials << ", worst " << st.worst_frames_to_relocalize << ", filter "
                      << st.ms_filter << " ms");
  REQUIRE(st.frames == 160);
  REQUIRE(st.localizable == 160);
  REQUIRE(st.top1 >= 0.99);
  REQUIRE(st.top1 >= st.top1_single);
  REQUIRE(st.median_error_m <= 0.6);
  REQUIRE(st.kidnap_trials == 6);
  REQUIRE(st.relocalized_within == 6);
  REQUIRE(st.lost <= 2);  // the first frame or two, before the belief has gathered
}

TEST_CASE("the stream with single-frame references equals detect frame by frame", "[stream][sim]") {
  const PairSet& p = pair_set();
  const ChangeDetector det = ChangeDetector::load(p.map);
  StreamOptions so;
  so.references = StreamReferences::SingleFrame;
  DetectionStream stream(det, so);
  const auto files = list_image_files(p.dir + "/query");
  REQUIRE(files.size() == 160);
  for (std::size_t i = 40; i < 46; ++i) {
    const cv::Mat img = read_image_file(files[i], cv::IMREAD_COLOR);
    const StreamFrame f = stream.push(img, static_cast<double>(i));
    const DetectionResult r = det.detect(img);
    INFO("frame " << i);
    REQUIRE(f.index == i - 40);
    REQUIRE(f.detection.references == r.references);
    REQUIRE(f.detection.features.size() == r.features.size());
    for (std::size_t k = 0; k < r.features.size(); ++k) REQUIRE(f.detection.features[k].likelihood == r.features[k].likelihood);
    REQUIRE(f.detection.regions.size() == r.regions.size());
    REQUIRE(!f.localization.empty());
    REQUIRE(f.observation.front().frame == r.localization.front().frame);
  }
  // The default (checked) references: the same as long as the posterior agrees with the frame.
  DetectionStream checked(det);
  for (std::size_t i = 40; i < 46; ++i) {
    const cv::Mat img = read_image_file(files[i], cv::IMREAD_COLOR);
    const StreamFrame f = checked.push(img, static_cast<double>(i));
    if (!f.references_from_posterior) REQUIRE(f.detection.references == det.detect(img).references);
    REQUIRE(!f.detection.regions.empty());
  }
}

TEST_CASE("the stream refuses bad frames and keeps its state", "[stream][sim]") {
  const PairSet& p = pair_set();
  const ChangeDetector det = ChangeDetector::load(p.map);
  StreamOptions so;
  so.detect_changes = false;
  DetectionStream stream(det, so);
  const auto files = list_image_files(p.dir + "/query");
  for (std::size_t i = 0; i < 5; ++i) stream.push(read_image_file(files[i], cv::IMREAD_COLOR), 10.0 + i);
  const std::vector<double> belief = stream.filter().posterior();
  REQUIRE(stream.frames() == 5);
  const cv::Mat next = read_image_file(files[5], cv::IMREAD_COLOR);
  REQUIRE_THROWS_WITH(stream.push(next, 13.0), Catch::Contains("before the previous one"));
  REQUIRE_THROWS_WITH(stream.push(next, NAN), Catch::Contains("not finite"));
  REQUIRE_THROWS_WITH(stream.push(cv::Mat(), 15.0), Catch::Contains("empty"));
  cv::Mat half;
  cv::resize(next, half, cv::Size(320, 240));
  REQUIRE_THROWS_WITH(stream.push(half, 15.0), Catch::Contains("the stream's frames are 640x480"));
  REQUIRE_THROWS_AS(stream.push(cv::Mat(480, 640, CV_32F, cv::Scalar(0)), 15.0), std::invalid_argument);
  REQUIRE(stream.frames() == 5);
  REQUIRE(stream.filter().posterior() == belief);
  // The next good frame continues the stream; a reset starts a new one (any size).
  const StreamFrame f = stream.push(next, 15.0);
  REQUIRE(f.index == 5);
  REQUIRE(f.detection.features.empty());  // detect_changes off
  stream.reset();
  REQUIRE(stream.frames() == 0);
  REQUIRE(stream.push(half, 0.0).index == 0);  // frames of another size than the map's: scaled
  StreamOptions bad;
  bad.observation_top_k = 0;
  REQUIRE_THROWS_WITH(DetectionStream(det, bad), Catch::Contains("observation_top_k"));
  bad = {};
  bad.min_reference_weight = 0;
  REQUIRE_THROWS_WITH(DetectionStream(det, bad), Catch::Contains("min_reference_weight"));
  REQUIRE_THROWS_WITH(DetectionStream(ChangeDetector()), Catch::Contains("no map"));
  REQUIRE_THROWS_WITH(parse_stream_references("best"), Catch::Contains("checked, posterior, single"));
  REQUIRE(parse_stream_references("posterior") == StreamReferences::Posterior);
}

namespace {
// A changedet dataset from one sbi2015-mini sequence, as scripts/datasets/make_sbi2015.py makes
// it: the first half of the frames is the map (images/), the second half the queries, each a
// task whose boxes are the mask's components of value 255 with at least 16 pixels.
std::string sbi_dataset(const std::string& sequence, const std::string& out) {
  namespace fs = std::filesystem;
  std::vector<fs::path> inputs;
  for (const auto& e : fs::directory_iterator(sequence + "/input")) inputs.push_back(e.path());
  std::sort(inputs.begin(), inputs.end());
  fs::create_directories(out + "/images");
  fs::create_directories(out + "/query");
  const std::size_t half = inputs.size() / 2;
  eval::TaskSet tasks;
  tasks.exclusion = 0;
  for (std::size_t i = 0; i < inputs.size(); ++i) {
    if (i < half) {
      char name[32];
      std::snprintf(name, sizeof name, "%06zu.png", i);
      fs::copy_file(inputs[i], out + "/images/" + name);
      continue;
    }
    const std::string stem = inputs[i].stem().string();  // inNNNNNN
    fs::copy_file(inputs[i], out + "/query/" + stem + ".png");
    const cv::Mat mask = cv::imread(sequence + "/groundtruth/gt" + stem.substr(2) + ".png", cv::IMREAD_GRAYSCALE);
    REQUIRE(!mask.empty());
    cv::Mat labels, stats, centroids;
    const int n = cv::connectedComponentsWithStats(mask == 255, labels, stats, centroids, 8, CV_32S);
    eval::Task t;
    t.query = "query/" + stem + ".png";
    t.query_frame = static_cast<int>(half) - 1;
    for (int c = 1; c < n; ++c) {
      if (stats.at<int>(c, cv::CC_STAT_AREA) < 16) continue;
      const int x = stats.at<int>(c, cv::CC_STAT_LEFT), y = stats.at<int>(c, cv::CC_STAT_TOP);
      t.changes.emplace_back(x, y, x + stats.at<int>(c, cv::CC_STAT_WIDTH), y + stats.at<int>(c, cv::CC_STAT_HEIGHT));
    }
    tasks.tasks.push_back(std::move(t));
  }
  tasks.write(out + "/tasks.json");
  return out;
}
}  // namespace

TEST_CASE("a static camera's map keeps its background; the default scorer beats the image baselines on real video",
          "[quality][static]") {
  const std::string sequence = test::shared_data("sbi2015-mini/HighwayII");
  CHANGEDET_REQUIRE_DATA(sequence);
  const std::string dir = sbi_dataset(sequence, test::temp_dir("quality_sbi_highway2"));
  ChangeDetectorOptions o;
  o.egomotion.keyframe_step = 1;  // 25 map frames: every one is a reference
  ChangeDetector built(o);
  const MapBuildStats st = built.build_map(*Sequence::Open(dir));
  REQUIRE(st.background_model);
  REQUIRE(built.background_model() != nullptr);
  REQUIRE(built.background_model()->image_size() == cv::Size(320, 240));
  built.save(dir + "/map.map");
  const ChangeDetector det = ChangeDetector::load(dir + "/map.map");
  REQUIRE(det.background_model() != nullptr);
  REQUIRE(cv::norm(det.background_model()->median(), built.background_model()->median(), cv::NORM_INF) == 0);

  const eval::TaskSet tasks = eval::TaskSet::Read(dir + "/tasks.json");
  EvaluationOptions eo;
  eo.scorers = {"paper", "paper_noprior", "flow_difference", "median_background"};
  const EvaluationReport rep = evaluate_tasks(det, tasks, dir, eo);
  REQUIRE(rep.scorers.size() == 5);
  const ScorerRow& v = rep.scorers[0];
  REQUIRE(v.name == "verified");
  for (const ScorerRow& other : rep.scorers) {
    INFO(other.name << ": IAIR " << other.iair << " = " << other.iair / other.iair_ideal << " x ideal, AUC " << other.auc
                    << ", AP30 " << other.regions30.ap);
    REQUIRE(other.available);
    if (other.name == "verified") continue;
    // Measured 1.05x ideal against 1.57-2.0x, region AP30 0.79 against <= 0.16 (docs/quality.md).
    CHECK(v.iair < other.iair);
    CHECK((v.iair / v.iair_ideal - 1) <= 0.5 * (other.iair / other.iair_ideal - 1));
    CHECK(v.regions30.ap >= other.regions30.ap + 0.3);
  }
  CHECK(v.regions30.ap >= 0.6);
  CHECK(v.auc >= 0.9);

  // detect: the regions are the background's blobs, in the query's own pixels.
  const cv::Mat query = cv::imread(dir + "/" + tasks.tasks[5].query);
  const DetectionResult r = det.detect(query);
  REQUIRE(!r.regions.empty());
  int hits = 0;
  for (std::size_t k = 0; k < std::min<std::size_t>(3, r.regions.size()); ++k) {
    REQUIRE(r.regions[k].features >= 1);
    double best = 0;
    for (const Box& b : tasks.tasks[5].changes) best = std::max(best, b.iou(r.regions[k].box));
    hits += best >= 0.3;
  }
  CHECK(hits >= 2);
  // Turned off at query time, the scorer is the verified scorer alone (no blob points).
  ChangeDetectorOptions off = det.options();
  off.background.enabled = false;
  const ChangeDetector plain = ChangeDetector::load(dir + "/map.map", off);
  REQUIRE(plain.detect(query).features.size() < r.features.size());
}
