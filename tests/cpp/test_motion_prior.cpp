// Motion prior: options, feature collection, mutual-NN clustering, the vocabulary and its
// map-file section.
#include "test_util.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <random>

#include "changedet/core/map_file.hpp"
#include "changedet/motion_prior.hpp"

using namespace changedet;

namespace {

Track make_track(int start, std::vector<cv::Point2f> pts, std::int64_t id = 0) {
  Track t;
  t.id = id;
  t.start_frame = start;
  t.points = std::move(pts);
  return t;
}

// A straight track moving by (dx, dy) per frame.
Track linear_track(int start, int length, float x, float y, float dx, float dy, std::int64_t id = 0) {
  std::vector<cv::Point2f> pts;
  for (int k = 0; k < length; ++k) pts.emplace_back(x + dx * k, y + dy * k);
  return make_track(start, pts, id);
}

struct Mixture {
  std::vector<MotionFeature> features;
  std::vector<int> label;  // cluster index, -1 for an outlier
  std::vector<MotionFeature> centres;
};

// K Gaussian clusters (sigma px) and a share of isolated outliers, each at a random 4-D
// direction 8..16 px from a cluster centre: noise that sits next to the dense structure.
Mixture make_mixture(int m, int k, double sigma, double outlier_share, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> pos(100, 700);
  std::normal_distribution<float> g(0, 1);
  std::uniform_real_distribution<float> rad(8, 16);
  Mixture mix;
  for (int c = 0; c < k; ++c) mix.centres.emplace_back(pos(rng), pos(rng), pos(rng), pos(rng));
  const int outliers = static_cast<int>(m * outlier_share);
  for (int i = 0; i < m; ++i) {
    const int c = static_cast<int>(rng() % static_cast<unsigned>(k));
    const MotionFeature& z = mix.centres[static_cast<std::size_t>(c)];
    if (i < m - outliers) {
      const float s = static_cast<float>(sigma);
      mix.features.emplace_back(z.x0 + s * g(rng), z.y0 + s * g(rng), z.x1 + s * g(rng), z.y1 + s * g(rng));
      mix.label.push_back(c);
    } else {
      float d[4] = {g(rng), g(rng), g(rng), g(rng)};
      const float n = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + d[3] * d[3]);
      const float r = rad(rng) / n;
      mix.features.emplace_back(z.x0 + r * d[0], z.y0 + r * d[1], z.x1 + r * d[2], z.y1 + r * d[3]);
      mix.label.push_back(-1);
    }
  }
  return mix;
}

double median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

}  // namespace

TEST_CASE("options are checked and name the bad field", "[motion_prior]") {
  MotionPriorOptions o;
  REQUIRE_NOTHROW(o.check());
  CHECK(o.database_size == 10000);
  CHECK(o.rounds == 100);
  CHECK(o.words == 1000);
  CHECK(o.tm == 0.0);  // calibrated (docs/motion_prior.md); SPEC.md's 10 px is tm = 10
  CHECK(o.tm_false_alarm == 0.05);
  CHECK(o.all_offsets);
  CHECK(o.reference_width == 1024);
  CHECK(o.unit_offset == 10);
  auto bad = [](auto mutate, const char* field) {
    MotionPriorOptions b;
    mutate(b);
    CHECK_THROWS_WITH(b.check(), Catch::Contains(field));
    CHECK_THROWS_AS(MotionPriorLearner(b), std::invalid_argument);
  };
  bad([](MotionPriorOptions& b) { b.database_size = 1; }, "database_size");
  bad([](MotionPriorOptions& b) { b.rounds = 0; }, "rounds");
  bad([](MotionPriorOptions& b) { b.words = 0; }, "words");
  bad([](MotionPriorOptions& b) { b.tm = -1; }, "tm");
  bad([](MotionPriorOptions& b) { b.tm = std::nan(""); }, "tm");
  bad([](MotionPriorOptions& b) { b.tm = 2e307; }, "tm");   // threshold_px would overflow
  bad([](MotionPriorOptions& b) { b.tm = 1e-300; }, "tm");  // and underflow to 0
  bad([](MotionPriorOptions& b) { b.tm_false_alarm = 0; }, "tm_false_alarm");
  bad([](MotionPriorOptions& b) { b.tm_false_alarm = 1; }, "tm_false_alarm");
  bad([](MotionPriorOptions& b) { b.calibration_features = 0; }, "calibration_features");
  bad([](MotionPriorOptions& b) { b.reference_width = 0; }, "reference_width");
  bad([](MotionPriorOptions& b) { b.unit_offset = 0; }, "unit_offset");
  bad([](MotionPriorOptions& b) { b.unit_length = -2; }, "unit_length");
  bad([](MotionPriorOptions& b) { b.start_stride = 0; }, "start_stride");
  bad([](MotionPriorOptions& b) { b.threads = -1; }, "threads");
}

TEST_CASE("motion feature basics", "[motion_prior]") {
  const MotionFeature a(1, 2, 3, 4), b(1, 2, 3, 6);
  CHECK(a.distance(b) == Approx(2.0));
  CHECK(a.reversed() == MotionFeature(3, 4, 1, 2));
  CHECK(a.finite());
  CHECK_FALSE(MotionFeature(1, std::numeric_limits<float>::infinity(), 0, 0).finite());
}

TEST_CASE("unit-length ego-motion: frame offset, or metric with poses", "[motion_prior]") {
  MotionPriorOptions o;
  o.unit_offset = 3;
  MotionPriorLearner learner(o);
  const auto e = learner.unit_end_frames(6);
  CHECK(e == std::vector<int>{3, 4, 5, -1, -1, -1});

  // Poses: 1 m per frame, except a standstill over frames 2..4. Metric unit 2 m.
  std::vector<Pose> poses;
  const double z[] = {0, 1, 2, 2, 2, 3, 4, 5};
  for (double v : z) poses.emplace_back(Eigen::Matrix3d::Identity(), Eigen::Vector3d(0, 0, v));
  o.unit_length = 2.0;
  MotionPriorLearner metric(o);
  const auto m = metric.unit_end_frames(8, poses);
  CHECK(m == std::vector<int>{2, 5, 6, 6, 6, 7, -1, -1});
  // Automatic unit: unit_offset (3) x the median step (1 m) = 3 m.
  o.unit_length = 0;
  MotionPriorLearner automatic(o);
  CHECK(automatic.unit_end_frames(8, poses) == std::vector<int>{5, 6, 7, 7, 7, -1, -1, -1});
  // Poses ignored when use_poses is off.
  o.use_poses = false;
  CHECK(MotionPriorLearner(o).unit_end_frames(8, poses) == std::vector<int>{3, 4, 5, 6, 7, -1, -1, -1});
  // Bad input.
  CHECK_THROWS_WITH(metric.unit_end_frames(9, poses), Catch::Contains("8 poses for 9 frames"));
  CHECK_THROWS_AS(metric.unit_end_frames(-1), std::invalid_argument);
  poses[3].t.x() = std::nan("");
  CHECK_THROWS_WITH(metric.unit_end_frames(8, poses), Catch::Contains("pose 3"));
}

TEST_CASE("features from tracks: both directions, anomaly frames skipped, stats", "[motion_prior]") {
  MotionPriorOptions o;
  o.unit_offset = 2;
  o.all_offsets = false;  // SPEC.md: one unit-length piece per start frame
  MotionPriorLearner learner(o);
  std::vector<Track> tracks = {linear_track(0, 5, 10, 20, 1, 0, 1),   // frames 0..4: starts 0,1,2
                               linear_track(3, 2, 50, 50, 0, 1, 2),   // frames 3..4: too short
                               linear_track(4, 4, 100, 100, 2, 2, 3)};  // frames 4..7: starts 4,5
  std::vector<bool> anomaly(8, false);
  anomaly[5] = true;  // kills features spanning frame 5: start 4 ([4,6]) and 5 ([5,7])
  learner.add_tracks(tracks, anomaly, 1024);
  const auto& s = learner.stats();
  CHECK(s.tracks == 3);
  CHECK(s.features_seen == 10);  // 5 pieces x 2 directions
  CHECK(s.features_skipped_anomaly == 4);
  CHECK(s.features_stored == 6);
  const auto& f = learner.features();
  REQUIRE(f.size() == 6);
  CHECK(f[0] == MotionFeature(10, 20, 12, 20));
  CHECK(f[1] == MotionFeature(12, 20, 10, 20));
  CHECK(f[4] == MotionFeature(12, 20, 14, 20));

  // The filter can be switched off; one direction only.
  o.skip_anomaly = false;
  o.both_directions = false;
  MotionPriorLearner all(o);
  all.add_tracks(tracks, anomaly, 1024);
  CHECK(all.stats().features_stored == 5);
  CHECK(all.stats().features_skipped_anomaly == 0);

  // A second sequence of another width is rescaled to the first one's pixels.
  learner.add_tracks({linear_track(0, 3, 100, 50, 10, 0)}, {}, 512);
  CHECK(learner.features().back() == MotionFeature(240, 100, 200, 100));
  CHECK(learner.image_width() == 1024);

  // Bad input names the value.
  CHECK_THROWS_WITH(learner.add_tracks(tracks, std::vector<bool>(3), 1024), Catch::Contains("3 anomaly flags"));
  CHECK_THROWS_WITH(learner.add_tracks(tracks, anomaly, 0), Catch::Contains("image_width"));
  CHECK_THROWS_WITH(learner.add_tracks({linear_track(-2, 3, 0, 0, 1, 1)}, {}, 640), Catch::Contains("-2"));
  CHECK_THROWS_WITH(learner.add_tracks(tracks, anomaly, 1024, std::vector<Pose>(2)), Catch::Contains("2 poses"));
  std::vector<Track> nan_track = {linear_track(0, 3, 0, 0, 1, 1)};
  nan_track[0].points[2].x = std::nanf("");
  MotionPriorLearner other(o);
  other.add_tracks(nan_track, {}, 640);
  CHECK(other.stats().features_skipped_invalid == 1);  // one piece, one direction
  CHECK_THROWS_AS(other.learn(), std::runtime_error);  // nothing to cluster
  CHECK_THROWS_WITH(other.add_features({MotionFeature(0, 0, std::nanf(""), 0)}, 640), Catch::Contains("feature 0"));
}

TEST_CASE("all_offsets: every piece up to the unit, and up to the track's or sequence's end", "[motion_prior]") {
  MotionPriorOptions o;
  o.unit_offset = 2;
  o.both_directions = false;
  MotionPriorLearner learner(o);
  // Frames 0..4, unit 2: (0,1) (0,2) (1,2) (1,3) (2,3) (2,4), and from frame 3, whose unit
  // would end after the sequence, (3,4).
  const std::vector<Track> tracks = {linear_track(0, 5, 10, 20, 1, 0)};
  learner.add_tracks(tracks, std::vector<bool>(5, false), 1024);
  CHECK(learner.stats().features_stored == 7);
  CHECK(learner.features()[0] == MotionFeature(10, 20, 11, 20));
  CHECK(learner.features()[1] == MotionFeature(10, 20, 12, 20));
  CHECK(learner.features()[6] == MotionFeature(13, 20, 14, 20));
  // An anomaly frame removes the pieces that span it.
  std::vector<bool> anomaly(5, false);
  anomaly[3] = true;
  MotionPriorLearner flagged(o);
  flagged.add_tracks(tracks, anomaly, 1024);
  CHECK(flagged.stats().features_stored == 3);  // (0,1) (0,2) (1,2)
  CHECK(flagged.stats().features_skipped_anomaly == 4);
  // A track shorter than the unit still gives its pieces (SPEC.md mode gives none).
  MotionPriorLearner short_track(o);
  short_track.add_tracks({linear_track(3, 2, 0, 0, 1, 1)}, {}, 640);
  CHECK(short_track.stats().features_stored == 1);
}

TEST_CASE("reservoir cap keeps a uniform sample of the features", "[motion_prior]") {
  MotionPriorOptions o;
  o.max_features = 1000;
  MotionPriorLearner learner(o);
  std::vector<MotionFeature> f;
  for (int i = 0; i < 10000; ++i) f.emplace_back(static_cast<float>(i), 0, 0, 0);
  learner.add_features(f, 1024);
  REQUIRE(learner.features().size() == 1000);
  CHECK(learner.stats().features_seen == 10000);
  double mean = 0;
  for (const auto& x : learner.features()) mean += x.x0;
  mean /= 1000;
  CHECK(mean == Approx(5000).margin(300));  // uniform over 0..9999 (sd of the mean ~ 91)
}

TEST_CASE("clustering recovers dense clusters and rejects outliers next to them", "[motion_prior]") {
  // 20,000 features: 10 Gaussian clusters (sigma 2 px) and 5 % isolated outliers 8..16 px
  // from a cluster centre. Random selection of 1,000 would hold ~50 outliers (sd 7) and
  // words as spread as the clusters.
  const Mixture mix = make_mixture(20000, 10, 2.0, 0.05, 7);
  MotionPriorOptions o;
  o.rounds = 40;
  MotionPriorStats stats;
  std::vector<int> passes;
  const auto words = cluster_motion_features(mix.features, o, &stats, &passes);
  REQUIRE(words.size() == 1000);
  CHECK(stats.database_size == 10000);
  CHECK(stats.rounds == 40);
  CHECK(stats.words == 1000);
  std::size_t hist_total = 0;
  for (auto h : stats.pass_histogram) hist_total += h;
  CHECK(hist_total == mix.features.size());
  CHECK(stats.pass_histogram.size() == 41);
  CHECK(stats.mutual_share > 0.3);
  CHECK(stats.mutual_share < 0.8);
  // Most passes first.
  for (std::size_t i = 1; i < words.size(); ++i) REQUIRE(passes[words[i - 1]] >= passes[words[i]]);
  CHECK(stats.min_word_passes == passes[words.back()]);

  int outliers = 0;
  std::vector<int> per_cluster(10, 0);
  std::vector<double> r_words, r_all;
  for (std::size_t i = 0; i < mix.features.size(); ++i)
    if (mix.label[i] >= 0) r_all.push_back(mix.features[i].distance(mix.centres[static_cast<std::size_t>(mix.label[i])]));
  for (std::size_t w : words) {
    if (mix.label[w] < 0) {
      ++outliers;
      continue;
    }
    per_cluster[static_cast<std::size_t>(mix.label[w])]++;
    r_words.push_back(mix.features[w].distance(mix.centres[static_cast<std::size_t>(mix.label[w])]));
  }
  INFO("outlier words " << outliers << ", median radius words " << median(r_words) << " vs all " << median(r_all));
  CHECK(outliers <= 25);  // random: ~50
  for (int c : per_cluster) CHECK(c >= 50);
  CHECK(median(r_words) < 0.95 * median(r_all));  // words sit in the cluster cores

  // Deterministic for a seed; another seed gives another draw.
  CHECK(cluster_motion_features(mix.features, o) == words);
  o.threads = 1;
  CHECK(cluster_motion_features(mix.features, o) == words);
  o.seed = 99;
  CHECK(cluster_motion_features(mix.features, o) != words);
}

TEST_CASE("kd-tree and brute-force 1-NN agree", "[motion_prior]") {
  const Mixture mix = make_mixture(3000, 5, 3.0, 0.3, 3);
  MotionPriorOptions o;
  o.database_size = 1000;
  o.rounds = 10;
  o.words = 100;
  std::vector<int> pk, pb;
  const auto wk = cluster_motion_features(mix.features, o, nullptr, &pk);
  o.search = MotionSearch::kBruteForce;
  const auto wb = cluster_motion_features(mix.features, o, nullptr, &pb);
  CHECK(pk == pb);
  CHECK(wk == wb);
}

TEST_CASE("fewer features than N: all of them, one round, fewer words", "[motion_prior]") {
  const Mixture mix = make_mixture(2000, 4, 2.0, 0.0, 11);
  MotionPriorOptions o;  // N = 10,000, words = 1,000
  MotionPriorStats stats;
  std::vector<int> passes;
  const auto words = cluster_motion_features(mix.features, o, &stats, &passes);
  CHECK(stats.database_size == 2000);
  CHECK(stats.rounds == 1);
  CHECK(words.size() == 200);  // ceil(1000 * 2000 / 10000)
  for (int p : passes) CHECK((p == 0 || p == 100));
  CHECK(stats.pass_histogram[100] + stats.pass_histogram[0] == 2000);
  for (std::size_t w : words) CHECK(passes[w] == 100);

  // Only features that passed become words: two far-apart points both pass, a third
  // point whose neighbour prefers another one never does.
  const std::vector<MotionFeature> three = {{0, 0, 0, 0}, {1, 0, 0, 0}, {3, 0, 0, 0}};
  o.words = 10000;
  const auto w3 = cluster_motion_features(three, o, &stats, &passes);
  CHECK(w3.size() == 2);
  CHECK(passes == std::vector<int>{100, 100, 0});
  CHECK_THROWS_WITH(cluster_motion_features({MotionFeature()}, o), Catch::Contains("at least 2"));
  CHECK_THROWS_WITH(cluster_motion_features({MotionFeature(), MotionFeature(0, std::nanf(""), 0, 0)}, o),
                    Catch::Contains("feature 1"));
}

TEST_CASE("vocabulary: nearest distance, Tm scaled with the width, anomaly test", "[motion_prior]") {
  const MotionVocabulary v({{100, 100, 110, 100}, {500, 300, 480, 320}}, 1024, 10.0);
  CHECK(v.size() == 2);
  CHECK(v.threshold_px(1024) == Approx(10.0));
  CHECK(v.threshold_px(512) == Approx(5.0));
  int w = -2;
  CHECK(v.nearest_distance({100, 100, 110, 103}, 1024, &w) == Approx(3.0));
  CHECK(w == 0);
  CHECK(v.nearest_distance({500, 300, 480, 330}, 1024, &w) == Approx(10.0));
  CHECK(w == 1);
  CHECK_FALSE(v.is_anomalous(100, 100, 110, 109, 1024));
  CHECK(v.is_anomalous(100, 100, 110, 111, 1024));
  // The same motion in a half-width image: coordinates and distance halve.
  CHECK(v.nearest_distance({50, 50, 55, 51.5f}, 512) == Approx(1.5));
  CHECK_FALSE(v.is_anomalous(50, 50, 55, 54, 512));
  CHECK(v.is_anomalous(50, 50, 55, 56, 512));
  // Through the core interface the scorer sees.
  const MotionAnomalyTest& test = v;
  CHECK(test.is_anomalous(0, 0, 0, 0, 1024));
  const auto d = v.nearest_distances({{100, 100, 110, 103}, {0, 0, 0, 0}}, 1024);
  REQUIRE(d.size() == 2);
  CHECK(d[0] == Approx(3.0));
  CHECK(d[1] == Approx(MotionFeature(0, 0, 0, 0).distance({100, 100, 110, 100})));
  // Empty vocabulary: everything is anomalous.
  const MotionVocabulary empty;
  CHECK(std::isinf(empty.nearest_distance({1, 2, 3, 4}, 1024)));
  CHECK(empty.is_anomalous(1, 2, 3, 4, 1024));
  // Bad input.
  CHECK_THROWS_WITH(v.nearest_distance({1, 2, 3, 4}, 0), Catch::Contains("image_width"));
  CHECK_THROWS_WITH(v.is_anomalous(std::nanf(""), 2, 3, 4, 1024), Catch::Contains("not finite"));
  CHECK_THROWS_WITH(MotionVocabulary({{1, 2, 3, std::nanf("")}}, 1024), Catch::Contains("word 0"));
  CHECK_THROWS_WITH(MotionVocabulary({}, 0), Catch::Contains("image_width"));
  CHECK_THROWS_WITH(MotionVocabulary({}, 640, 0.0), Catch::Contains("tm"));
}

TEST_CASE("vocabulary agrees with brute-force nearest distances", "[motion_prior]") {
  const Mixture mix = make_mixture(1500, 6, 20.0, 0.2, 5);
  const MotionVocabulary v(mix.features, 1024);
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(0, 800);
  for (int q = 0; q < 300; ++q) {
    const MotionFeature f(u(rng), u(rng), u(rng), u(rng));
    double best = 1e30;
    for (const auto& w : mix.features) best = std::min(best, f.distance(w));
    REQUIRE(v.nearest_distance(f, 1024) == Approx(best).epsilon(1e-5));
  }
}

namespace {
// A forward-moving camera: point (x, y) at depth z in frame 0 seen in frame f.
cv::Point2f forward_flow(float x, float y, float z, int f) {
  const float zz = z - 0.5f * static_cast<float>(f);
  return {160 + (x - 160) * z / zz, 120 + (y - 120) * z / zz};
}
}  // namespace

TEST_CASE("calibrated Tm: held-out static motions set it, fresh ones are rarely anomalous", "[motion_prior]") {
  std::vector<Track> tracks;
  std::mt19937 rng(2);
  std::uniform_real_distribution<float> ux(0, 320), uy(0, 240), uz(20, 40);
  for (int i = 0; i < 3000; ++i) {
    const float x = ux(rng), y = uy(rng), z = uz(rng);
    std::vector<cv::Point2f> pts;
    for (int f = 0; f < 15; ++f) pts.push_back(forward_flow(x, y, z, f));
    tracks.push_back(make_track(static_cast<int>(i % 20), pts, i));
  }
  MotionPriorOptions o;  // defaults: calibrated Tm at 5 % false alarms, pieces up to 10 frames
  o.rounds = 20;
  MotionPriorLearner learner(o);
  learner.add_tracks(tracks, std::vector<bool>(40, false), 320);
  const std::vector<MotionFeature> collected = learner.features();
  const MotionVocabulary v = learner.learn();
  const MotionPriorStats& st = learner.stats();
  REQUIRE(st.tm_calibrated);
  // learn holds features out in place and puts them back: the same features in the same
  // order, so a second learn gives the same words.
  REQUIRE(learner.features().size() == collected.size());
  bool same = true;
  for (std::size_t i = 0; i < collected.size(); ++i)
    same = same && learner.features()[i].x0 == collected[i].x0 && learner.features()[i].y0 == collected[i].y0 &&
           learner.features()[i].x1 == collected[i].x1 && learner.features()[i].y1 == collected[i].y1;
  CHECK(same);
  const MotionVocabulary v2 = learner.learn();
  REQUIRE(v2.words().size() == v.words().size());
  CHECK(v2.tm() == v.tm());
  CHECK(v2.words().front().x0 == v.words().front().x0);
  CHECK(v2.words().back().y1 == v.words().back().y1);
  CHECK(st.calibration_features == 20000);
  CHECK(st.tm == v.tm());
  CHECK(st.calibration_q50 <= st.calibration_q90);
  CHECK(st.calibration_q90 <= st.tm);
  CHECK(st.tm == st.calibration_q95);  // tm_false_alarm = 0.05
  CHECK(st.tm <= st.calibration_q99);
  // The held-out motions are not words.
  CHECK(learner.features().size() == st.features_stored);

  // Fresh static motions at any offset up to the unit, and motions across the flow.
  const MotionVocabulary spec(v.words(), 320, 10.0);  // SPEC.md's Tm on the same words
  int fresh = 0, fresh_anomalous = 0, fresh_spec = 0, across_anomalous = 0;
  std::uniform_int_distribution<int> uoff(1, 10);
  for (int i = 0; i < 2000; ++i) {
    const float x = ux(rng), y = uy(rng), z = uz(rng);
    const int d = uoff(rng);
    const cv::Point2f a = forward_flow(x, y, z, 0), b = forward_flow(x, y, z, d);
    const MotionFeature s(a.x, a.y, b.x, b.y);
    const MotionFeature m(a.x, a.y, ux(rng), uy(rng));  // to anywhere: a wrong match, a moving thing
    ++fresh;
    fresh_anomalous += v.is_anomalous(s, 320);
    fresh_spec += spec.is_anomalous(s, 320);
    across_anomalous += v.is_anomalous(m, 320);
  }
  const double rate = static_cast<double>(fresh_anomalous) / fresh;
  INFO("Tm " << v.tm() << " (at 1024 px): fresh static anomalous " << 100 * rate << " %, at SPEC.md's Tm 10: "
             << 100.0 * fresh_spec / fresh << " %; to random points " << 100.0 * across_anomalous / fresh << " %");
  CHECK(rate > 0.01);
  CHECK(rate < 0.10);  // the 5 % target, with room for sampling noise
  CHECK(fresh_spec > 3 * fresh_anomalous);
  CHECK(across_anomalous > 0.6 * fresh);

  // Deterministic for a seed.
  MotionPriorLearner again(o);
  again.add_tracks(tracks, std::vector<bool>(40, false), 320);
  CHECK(again.learn().tm() == v.tm());

  // A set threshold is kept as it is; with too few features to hold any out, Tm falls back to 10.
  o.tm = 7;
  MotionPriorLearner fixed(o);
  fixed.add_tracks(tracks, std::vector<bool>(40, false), 320);
  CHECK(fixed.learn().tm() == 7);
  CHECK_FALSE(fixed.stats().tm_calibrated);
  MotionPriorOptions few;
  MotionPriorLearner tiny(few);
  tiny.add_tracks({linear_track(0, 4, 10, 10, 1, 0)}, {}, 320);
  REQUIRE(tiny.features().size() < 50);
  CHECK(tiny.learn().tm() == 10);
  CHECK_FALSE(tiny.stats().tm_calibrated);
}

TEST_CASE("learner end to end, map-file round trip, corrupt sections raise IoError", "[motion_prior]") {
  // Tracks of a forward-moving camera: points flow away from the image centre.
  std::vector<Track> tracks;
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> ux(0, 320), uy(0, 240), uz(20, 40);
  for (int i = 0; i < 2000; ++i) {
    const float x = ux(rng), y = uy(rng), z = uz(rng);
    std::vector<cv::Point2f> pts;
    for (int f = 0; f < 15; ++f) {
      const float zz = z - 0.5f * f;
      pts.emplace_back(160 + (x - 160) * z / zz, 120 + (y - 120) * z / zz);
    }
    tracks.push_back(make_track(static_cast<int>(i % 20), pts, i));
  }
  MotionPriorOptions o;
  o.rounds = 20;
  o.tm = 10;               // SPEC.md's fixed threshold and single unit-length pieces
  o.all_offsets = false;
  MotionPriorLearner learner(o);
  learner.add_tracks(tracks, std::vector<bool>(40, false), 320);
  const MotionVocabulary v = learner.learn();
  CHECK(learner.stats().features_stored == 2000 * 5 * 2);
  CHECK(v.size() == 1000);
  CHECK(v.image_width() == 320);
  CHECK(v.threshold_px(320) == Approx(3.125));
  CHECK(learner.stats().cluster_ms > 0);
  // Static points' 10-frame motions lie closer to the words than motions across the flow.
  // (1,000 words cannot cover a whole image's static flow within the default Tm: the
  // default vocabulary flags most motions here; a looser Tm separates the two kinds.)
  std::vector<double> d_static, d_moving;
  int static_anomalous = 0, moving_anomalous = 0;
  const MotionVocabulary loose(v.words(), 320, 15.0 * 1024 / 320);
  for (int i = 0; i < 300; ++i) {
    const float x = ux(rng), y = uy(rng), z = uz(rng), zz = z - 5.0f;
    const MotionFeature s(x, y, 160 + (x - 160) * z / zz, 120 + (y - 120) * z / zz);
    const float dx = x - 160, dy = y - 120, n = std::max(1.0f, std::hypot(dx, dy));
    const MotionFeature m(x, y, x - 15 * dy / n, y + 15 * dx / n);  // 15 px across the radial flow
    d_static.push_back(v.nearest_distance(s, 320));
    d_moving.push_back(v.nearest_distance(m, 320));
    static_anomalous += loose.is_anomalous(s, 320);
    moving_anomalous += loose.is_anomalous(m, 320);
  }
  INFO("median distance static " << median(d_static) << " moving " << median(d_moving) << "; anomalous at Tm 15 px: static "
                                 << static_anomalous << "/300, moving " << moving_anomalous << "/300");
  CHECK(median(d_static) < 0.7 * median(d_moving));
  CHECK(static_anomalous < 120);
  CHECK(moving_anomalous > 200);

  const std::string dir = test::temp_dir("motion_prior_roundtrip");
  const std::string path = dir + "/m.map";
  MapFileWriter w;
  v.save(w);
  w.write(path);
  MapFileReader r(path);
  const MotionVocabulary back = MotionVocabulary::load(r);
  CHECK(back.words() == v.words());
  CHECK(back.image_width() == 320);
  CHECK(back.tm() == v.tm());
  CHECK(back.reference_width() == 1024);

  // Missing section.
  MapFileWriter w2;
  w2.add_section("other", {1, 2, 3});
  w2.write(dir + "/none.map");
  MapFileReader r2(dir + "/none.map");
  CHECK_THROWS_AS(MotionVocabulary::load(r2), IoError);
  CHECK_THROWS_WITH(MotionVocabulary::load(r2), Catch::Contains("motion_prior.vocabulary"));
  // Truncated, bad magic, trailing bytes, a count beyond the bytes, a NaN word.
  auto bytes = v.to_bytes();
  auto bad = [&](std::vector<std::uint8_t> b, const char* what) {
    CHECK_THROWS_AS(MotionVocabulary::from_bytes(b.data(), b.size(), "ctx"), IoError);
    CHECK_THROWS_WITH(MotionVocabulary::from_bytes(b.data(), b.size(), "ctx"), Catch::Contains(what));
  };
  bad(std::vector<std::uint8_t>(bytes.begin(), bytes.begin() + 40), "ctx");
  auto b1 = bytes;
  b1[0] ^= 0xFF;
  bad(b1, "magic");
  auto b2 = bytes;
  b2.push_back(0);
  bad(b2, "trailing");
  auto b3 = bytes;
  b3[24 + 7] = 0x7F;  // the word count's top byte
  bad(b3, "count");
  auto b4 = bytes;
  const float nan = std::nanf("");
  std::memcpy(&b4[32 + 16 * 5], &nan, 4);
  bad(b4, "word 5");
  auto b5 = bytes;
  b5[8] = 0;
  b5[9] = 0;
  b5[10] = 0;
  b5[11] = 0x80;  // negative width
  bad(b5, "width");
  // Corruption inside a map file is caught by the section CRC, also as IoError.
  {
    std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(48 + 40);
    f.put('\x55');
  }
  MapFileReader r3(path);
  CHECK_THROWS_AS(MotionVocabulary::load(r3), IoError);
}
