// Feature extraction, the keyframe store, the scorer and the overlay.
#include <filesystem>
#include <fstream>
#include <random>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/sbow.hpp"
#include "test_util.hpp"

using namespace changedet;
using namespace changedet::sbow;

namespace {

// Anomalous when the feature moved more than `limit` pixels horizontally.
class ShiftPrior : public MotionAnomalyTest {
 public:
  explicit ShiftPrior(float limit) : limit_(limit) {}
  bool is_anomalous(float xq, float, float xr, float, int) const override { return std::abs(xq - xr) > limit_; }

 private:
  float limit_;
};

ImageFeatures random_features(int n, int bits, int frame, std::uint64_t seed, int width = 640) {
  std::mt19937_64 rng(seed);
  ImageFeatures f;
  f.frame = frame;
  f.image_width = width;
  f.image_height = 480;
  f.codes = BinaryCodes(bits, n);
  for (int i = 0; i < n; ++i) {
    Keypoint k;
    k.x = static_cast<float>(rng() % width);
    k.y = static_cast<float>(rng() % 480);
    k.scale = 1.0f + static_cast<float>(rng() % 10);
    f.keypoints.push_back(k);
    // Few distinct codes so that ties and prior decisions matter.
    const std::uint64_t base = rng() % 4;
    for (int b = 0; b < bits; ++b) f.codes.set_bit(i, b, ((base * 2654435761u) >> (b % 32)) & 1 ? (rng() % 8 != 0) : (rng() % 8 == 0));
  }
  return f;
}

// L(f) by its definition, from the brute-force K-NN.
std::vector<double> reference_scores(const ImageFeatures& q, const std::vector<const ImageFeatures*>& refs,
                                     const MotionAnomalyTest* prior, const ScorerOptions& o) {
  BinaryCodes all(q.codes.bits(), 0);
  std::vector<std::pair<int, int>> owner;
  for (std::size_t r = 0; r < refs.size(); ++r) {
    all.append(refs[r]->codes);
    for (std::size_t i = 0; i < refs[r]->size(); ++i) owner.emplace_back(static_cast<int>(r), static_cast<int>(i));
  }
  const KnnResult knn = hamming_knn_brute_force(q.codes, all, o.k);
  std::vector<double> out;
  for (std::size_t i = 0; i < q.size(); ++i) {
    double best = 1e18;
    for (int j = 0; j < o.k; ++j) {
      const int idx = knn.index[i * o.k + j];
      if (idx < 0) continue;
      const auto [r, li] = owner[idx];
      bool m = false;
      if (prior && o.use_motion_prior && !(o.skip_prior_on_anomaly_keyframes && refs[r]->anomaly))
        m = prior->is_anomalous(q.keypoints[i].x, q.keypoints[i].y, refs[r]->keypoints[li].x,
                                refs[r]->keypoints[li].y, q.image_width);
      best = std::min(best, knn.distance[i * o.k + j] * (1.0 + m));
    }
    out.push_back(best);
  }
  return out;
}

}  // namespace

TEST_CASE("score follows L = min over A(f) of d * (1 + M)", "[sbow]") {
  const ImageFeatures q = random_features(150, 64, -1, 1);
  ImageFeatures r0 = random_features(300, 64, 0, 2), r1 = random_features(300, 64, 10, 3),
                r2 = random_features(300, 64, 20, 4);
  r1.anomaly = true;
  const std::vector<const ImageFeatures*> refs = {&r0, &r1, &r2};
  const ShiftPrior prior(100);
  ScorerOptions o;
  for (bool use : {true, false})
    for (bool skip : {true, false}) {
      o.use_motion_prior = use;
      o.skip_prior_on_anomaly_keyframes = skip;
      ScoreStats st;
      const auto s = score(q, refs, &prior, o, &st);
      const auto want = reference_scores(q, refs, &prior, o);
      REQUIRE(s.size() == q.size());
      REQUIRE(st.query_features == 150);
      REQUIRE(st.reference_features == 900);
      for (std::size_t i = 0; i < s.size(); ++i) {
        INFO("feature " << i << " use " << use << " skip " << skip);
        REQUIRE(s[i].likelihood == Approx(want[i]));
        REQUIRE(s[i].x == q.keypoints[i].x);
        const ImageFeatures& ref = *refs[s[i].reference];
        REQUIRE(s[i].reference_frame == ref.frame);
        REQUIRE(s[i].hamming == hamming(q.codes, i, ref.codes, s[i].reference_feature));
        REQUIRE(s[i].likelihood == Approx(s[i].hamming * (s[i].anomalous_motion ? 2.0 : 1.0)));
        if (s[i].anomalous_motion) {
          REQUIRE(use);
          REQUIRE(!(skip && ref.anomaly));
        }
      }
      if (!use) REQUIRE(st.motion_tests == 0);
    }
  // No prior = the nearest neighbour's distance.
  const auto none = score(q, refs, nullptr);
  const auto want = reference_scores(q, refs, nullptr, ScorerOptions());
  for (std::size_t i = 0; i < none.size(); ++i) {
    REQUIRE(none[i].likelihood == Approx(want[i]));
    REQUIRE(!none[i].anomalous_motion);
  }
}

TEST_CASE("score: edge cases and bad input", "[sbow]") {
  const ImageFeatures q = random_features(20, 64, -1, 1);
  const auto s = score(q, {}, nullptr);
  REQUIRE(s.size() == 20);
  REQUIRE(s[0].likelihood == 128.0f);  // nothing explains it: 2 B
  REQUIRE(s[0].reference == -1);
  const ImageFeatures other = random_features(20, 128, 0, 2);
  REQUIRE_THROWS_WITH(score(q, {&other}, nullptr), Catch::Contains("128-bit"));
  REQUIRE_THROWS_WITH(score(q, {nullptr}, nullptr), Catch::Contains("null"));
  ScorerOptions o;
  o.k = 0;
  REQUIRE_THROWS_WITH(score(q, {&q}, nullptr, o), Catch::Contains("ScorerOptions.k"));
  ImageFeatures nowidth = q;
  nowidth.image_width = 0;
  const ShiftPrior prior(1);
  REQUIRE_THROWS_WITH(score(nowidth, {&q}, &prior), Catch::Contains("image_width"));
  ImageFeatures broken = q;
  broken.keypoints.pop_back();
  REQUIRE_THROWS_WITH(score(broken, {&q}, nullptr), Catch::Contains("codes"));
}

TEST_CASE("keyframe store: sections per keyframe, lazy loading, corruption", "[sbow]") {
  const RandomProjection proj(64, 5);
  std::vector<ImageFeatures> kfs = {random_features(50, 64, 0, 1), random_features(0, 64, 10, 2),
                                    random_features(70, 64, 20, 3)};
  kfs[1].codes = BinaryCodes(64, 0);
  kfs[2].anomaly = true;
  const std::string dir = test::temp_dir("sbow_store");
  const std::string path = dir + "/m.map";
  MapFileWriter w;
  save_keyframes(w, proj, kfs);
  REQUIRE(w.has_section("sbow.kf.20"));
  w.write(path);
  {
    MapFileReader r(path);
    KeyframeStore store(r);
    REQUIRE(store.entries().size() == 3);
    REQUIRE(store.entries()[2].anomaly);
    REQUIRE(store.entries()[2].features == 70);
    REQUIRE(store.projection().seed() == 5);
    REQUIRE(store.has(10));
    REQUIRE(!store.has(11));
    const ImageFeatures f = store.load(20);
    REQUIRE(f.anomaly);
    REQUIRE(f.size() == 70);
    REQUIRE(f.codes.data() == kfs[2].codes.data());
    REQUIRE(f.keypoints[3].x == kfs[2].keypoints[3].x);
    REQUIRE(f.image_width == 640);
    REQUIRE(store.load(10).size() == 0);
    REQUIRE_THROWS_WITH(store.load(11), Catch::Contains("not an SBoW keyframe"));
  }
  // Corrupt keyframe 0's section: loading 20 still works, loading 0 names the section.
  {
    MapFileReader r(path);
    const auto info = r.info("sbow.kf.0");
    std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(static_cast<std::streamoff>(info.offset + 20));
    const char x = 0x5a;
    f.write(&x, 1);
  }
  {
    MapFileReader r(path);
    KeyframeStore store(r);
    REQUIRE(store.load(20).size() == 70);
    REQUIRE_THROWS_WITH(store.load(0), Catch::Contains("sbow.kf.0"));
  }
  MapFileWriter w2;
  w2.add_section("other", {1, 2, 3});
  w2.write(dir + "/none.map");
  MapFileReader r2(dir + "/none.map");
  REQUIRE_THROWS_WITH(KeyframeStore(r2), Catch::Contains("sbow.projection"));
  std::vector<ImageFeatures> dup = {kfs[0], kfs[0]};
  REQUIRE_THROWS_WITH(save_keyframes(w2, proj, dup), Catch::Contains("twice"));
  REQUIRE_THROWS_WITH(save_keyframes(w2, RandomProjection(128), {kfs[0]}), Catch::Contains("64-bit"));
}

TEST_CASE("FeatureExtractor on KITTI: nearby frames explain a frame, a pasted object does not", "[sbow][data]") {
  const std::string dir = test::shared_data("kitti-vo-mini/KITTI_sequence_1");
  CHANGEDET_REQUIRE_DATA(dir);
  CHANGEDET_REQUIRE_DATA(test::opencv_data("graf1.png"));
  auto seq = Sequence::Open(dir);
  const cv::Mat ref_a = seq->load_image(10, 0), ref_b = seq->load_image(14, 0);
  cv::Mat query = seq->load_image(12, 0).clone();
  // A "new object": a graffiti patch pasted into the query.
  const cv::Mat graf = cv::imread(test::opencv_data("graf1.png"), cv::IMREAD_GRAYSCALE);
  const Box box(500, 120, 700, 300);
  graf(cv::Rect(300, 200, 200, 180)).copyTo(query(cv::Rect(500, 120, 200, 180)));
  const FeatureExtractor ex;
  const ImageFeatures fa = ex.extract(ref_a), fb = ex.extract(ref_b);
  cv::Mat sift;
  const ImageFeatures fq = ex.extract(query, &sift);
  REQUIRE(fq.size() > 200);
  REQUIRE(sift.rows == static_cast<int>(fq.size()));
  REQUIRE(fq.codes.bits() == 128);
  REQUIRE(fq.image_width == query.cols);
  const auto s = score(fq, {&fa, &fb}, nullptr);
  double in = 0, out = 0;
  int nin = 0, nout = 0;
  for (const auto& f : s) {
    if (box.contains(f.x, f.y)) {
      in += f.likelihood;
      ++nin;
    } else {
      out += f.likelihood;
      ++nout;
    }
  }
  REQUIRE(nin >= 10);
  INFO("mean L inside " << in / nin << " outside " << out / nout);
  REQUIRE(in / nin > 1.3 * (out / nout));
  // The best-ranked feature lies in the pasted box far more often than by area share.
  std::vector<float> ls;
  for (const auto& f : s) ls.push_back(f.likelihood);
  std::vector<std::size_t> order(s.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(), [&](auto a, auto b) { return ls[a] > ls[b]; });
  int top_in = 0;
  for (int t = 0; t < 20; ++t) top_in += box.contains(s[order[t]].x, s[order[t]].y);
  const double area_share = box.area() / (query.cols * query.rows);
  INFO("top-20 in box " << top_in << ", area share " << area_share);
  REQUIRE(top_in >= 20 * 3 * area_share);
}

TEST_CASE("render_overlay draws the heatmap and GT boxes, write_overlay_png writes a PNG", "[sbow]") {
  cv::Mat img(120, 160, CV_8UC3, cv::Scalar(100, 100, 100));
  std::vector<FeatureScore> s(2);
  s[0].x = 40;
  s[0].y = 40;
  s[0].scale = 3;
  s[0].likelihood = 50;
  s[1].x = 120;
  s[1].y = 80;
  s[1].scale = 3;
  s[1].likelihood = 1;
  const std::vector<Box> boxes = {Box(100, 60, 150, 110)};
  const cv::Mat o = render_overlay(img, s, boxes);
  REQUIRE(o.size() == img.size());
  REQUIRE(o.type() == CV_8UC3);
  // Hot (red) at the high-L feature, cool (blue) at the low one; white box edge.
  const cv::Vec3b hot = o.at<cv::Vec3b>(40, 40), cool = o.at<cv::Vec3b>(80, 120);
  REQUIRE(hot[2] > hot[0]);
  REQUIRE(cool[0] > cool[2]);
  REQUIRE(o.at<cv::Vec3b>(60, 125) == cv::Vec3b(255, 255, 255));
  const std::string dir = test::temp_dir("sbow_overlay");
  write_overlay_png(dir + "/o.png", img, s, boxes);
  const cv::Mat back = cv::imread(dir + "/o.png");
  REQUIRE(back.size() == img.size());
  REQUIRE(cv::norm(back, o, cv::NORM_INF) == 0);
  REQUIRE_THROWS_AS(render_overlay(cv::Mat(), s), std::invalid_argument);
  OverlayOptions bad;
  bad.alpha = 2;
  REQUIRE_THROWS_WITH(render_overlay(img, s, {}, bad), Catch::Contains("alpha"));
  REQUIRE_THROWS_AS(write_overlay_png(dir + "/no/such/dir/o.png", img, s), IoError);
}

TEST_CASE("keyframe store refuses keypoints far outside their image", "[sbow][fuzz]") {
  // fuzz_map_load (CI): a stored keypoint at x = 3.4e26 loaded (it is finite) and reached
  // the scorers' grid arithmetic. An extractor's keypoints lie in its image.
  const RandomProjection proj(64, 5);
  const std::string dir = test::temp_dir("sbow_store_far");
  for (const auto& [x, y, scale, label] :
       {std::tuple<float, float, float, const char*>{3.40709e26f, 10.f, 2.f, "x = 3.4e26"},
        {10.f, -1000.f, 2.f, "y = -1000 in a 480-row image"},
        {10.f, 10.f, 1e7f, "scale 1e7"}}) {
    INFO(label);
    std::vector<ImageFeatures> kfs = {random_features(20, 64, 0, 1)};
    kfs[0].keypoints[7].x = x, kfs[0].keypoints[7].y = y, kfs[0].keypoints[7].scale = scale;
    MapFileWriter w;
    save_keyframes(w, proj, kfs);
    const std::string path = dir + "/far.map";
    w.write(path);
    MapFileReader r(path);
    KeyframeStore store(r);
    REQUIRE_THROWS_WITH(store.load(0), Catch::Contains("outside its 640x480 image"));
  }
  std::vector<ImageFeatures> edge = {random_features(20, 64, 0, 1)};
  edge[0].keypoints[0].x = 639.9f, edge[0].keypoints[1].y = 0.f;
  MapFileWriter w;
  save_keyframes(w, proj, edge);
  w.write(dir + "/edge.map");
  MapFileReader r(dir + "/edge.map");
  REQUIRE(KeyframeStore(r).load(0).size() == 20);
}

TEST_CASE("ScoreCalibration: quantiles of static scores give false-alarm rates", "[sbow][calibration]") {
  std::vector<float> scores;
  for (int k = 0; k < 10000; ++k) scores.push_back(static_cast<float>((k * 7919) % 10000) / 100.0f);  // 0 .. 99.99
  const sbow::ScoreCalibration c = sbow::ScoreCalibration::FromScores(scores);
  REQUIRE(c.samples() == 10000);
  REQUIRE(c.false_alarm(-5) == 1.0f);
  REQUIRE(c.false_alarm(50) == Approx(0.5).margin(0.002));
  REQUIRE(c.false_alarm(99) == Approx(0.01).margin(0.001));
  REQUIRE(c.false_alarm(99.9f) == Approx(0.001).margin(0.0003));
  REQUIRE(c.false_alarm(1000) == Approx(0.5 / 10000));
  REQUIRE(c.false_alarm(std::nanf("")) == 1.0f);
  float last = 1.0f;
  for (float s = -1; s < 101; s += 0.37f) {
    const float fa = c.false_alarm(s);
    REQUIRE(fa <= last);
    REQUIRE(fa > 0);
    last = fa;
  }
  // The tail's quantiles need 5 scores above them: 200 scores keep percentiles only.
  const auto small = sbow::ScoreCalibration::FromScores(std::vector<float>(scores.begin(), scores.begin() + 200));
  for (const auto& q : small.quantiles()) REQUIRE((q.first <= 0.99f || q.first == Approx(1 - 0.5 / 200)));
  const auto b = c.bytes();
  const auto back = sbow::ScoreCalibration::Read(b.data(), b.size(), "t");
  REQUIRE(back.samples() == c.samples());
  REQUIRE(back.quantiles() == c.quantiles());
  REQUIRE(back.false_alarm(97.5f) == c.false_alarm(97.5f));
  for (std::size_t cut : {std::size_t(0), std::size_t(5), b.size() - 3})
    REQUIRE_THROWS_AS(sbow::ScoreCalibration::Read(b.data(), cut, "t"), IoError);
  // Layout 2: u32 layout, u32 scorer revision, u64 samples, u64 count, then the quantiles.
  REQUIRE(back.scorer_revision() == 1);
  const auto revised = sbow::ScoreCalibration::FromScores(scores, 2);
  const auto rb = revised.bytes();
  REQUIRE(sbow::ScoreCalibration::Read(rb.data(), rb.size(), "t").scorer_revision() == 2);
  // A layout 1 calibration (no revision field) still reads, as revision 1.
  std::vector<std::uint8_t> v1(rb.begin(), rb.begin() + 4);
  v1[0] = 1;
  v1.insert(v1.end(), rb.begin() + 8, rb.end());
  const auto old = sbow::ScoreCalibration::Read(v1.data(), v1.size(), "t");
  REQUIRE(old.scorer_revision() == 1);
  REQUIRE(old.quantiles() == revised.quantiles());
  auto future = rb;
  future[0] = 3;
  REQUIRE_THROWS_WITH(sbow::ScoreCalibration::Read(future.data(), future.size(), "m.map"), Catch::Contains("newer"));
  auto swapped = b;  // two quantiles' scores exchanged: not increasing
  std::swap_ranges(swapped.begin() + 24 + 4, swapped.begin() + 24 + 8, swapped.begin() + 24 + 8 + 4);
  REQUIRE_THROWS_WITH(sbow::ScoreCalibration::Read(swapped.data(), swapped.size(), "m.map"), Catch::Contains("increasing"));
  REQUIRE_THROWS_WITH(sbow::ScoreCalibration::FromScores(std::vector<float>(99, 1.0f)), Catch::Contains("at least 100"));
  std::vector<float> bad(200, 1.0f);
  bad[3] = std::nanf("");
  REQUIRE_THROWS_WITH(sbow::ScoreCalibration::FromScores(bad), Catch::Contains("not finite"));
}
