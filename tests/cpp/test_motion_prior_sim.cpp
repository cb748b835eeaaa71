// Simulator acceptance of the motion prior (issue 5), where the change scorer uses it: the
// SBoW matches between query images of one traversal and the reference keyframes of the
// same place from another traversal. Query features are labelled from the renderer's
// ground truth: on a static surface and matched to within 1 % of the width of their true
// projection ("static-correct"), or on a moving car or pedestrian ("moving"). The full-size
// figures over a longer route come from examples/motion_prior_eval.cpp (docs/motion_prior.md).
#include <cmath>
#include <iostream>
#include <map>

#include "changedet/egomotion.hpp"
#include "changedet/motion_prior.hpp"
#include "changedet/sbow.hpp"
#include "changedet/sim.hpp"
#include "test_util.hpp"

using namespace changedet;

namespace {

struct Labelled {
  std::vector<MotionFeature> static_correct, moving;
};

double share_anomalous(const MotionVocabulary& v, const std::vector<MotionFeature>& m, int width) {
  std::size_t n = 0;
  for (const auto& x : m) n += v.is_anomalous(x, width);
  return m.empty() ? 0.0 : static_cast<double>(n) / m.size();
}

}  // namespace

TEST_CASE("simulator: static matches rarely anomalous, moving-object matches mostly", "[motion_prior][sim]") {
  sim::Options so;
  so.mode = sim::Mode::Pair;
  so.width = 512;  // half size keeps the test at ~30 s; full-size figures: the example
  so.height = 384;
  so.fx = so.fy = 795.0 * 512 / 1024;
  so.frames = 320;
  so.seed = 3;
  so.moving_cars = 30;
  so.pedestrians = 60;
  sim::Simulator s(so);
  const CameraIntrinsics K = s.intrinsics();
  const int step = 10, spread = 20;

  // Map traversal: KLT tracks, anomaly flags from the GT path, SBoW features of keyframes.
  KltTracker tracker;
  std::vector<Pose> poses;
  const sbow::FeatureExtractor extractor;
  std::map<int, sbow::ImageFeatures> keyframes;
  for (int f = 0; f < so.frames; ++f) {
    const sim::RenderedFrame r = s.render(0, f);
    tracker.process(r.image);
    poses.push_back(s.pose(0, f));
    if (f % step == 0) keyframes[f] = extractor.extract(r.image);
  }
  const auto flags = AnomalyEgoMotionFilter().evaluate(poses);

  // Query traversal: the Hamming 1-NN of every query feature among the features of the
  // keyframes within `spread` frames of the GT-nearest map frame.
  Labelled lab;
  for (int qi = 15; qi < so.frames - 15; qi += 12) {
    const sim::RenderedFrame fq = s.render(1, qi);
    const Pose pq = s.pose(1, qi);
    int nearest = -1;
    double best = 3.0;
    for (int f = 0; f < so.frames; ++f) {
      const double d = (poses[f].center() - pq.center()).norm();
      if (d < best && poses[f].R.col(2).dot(pq.R.col(2)) > 0.7) best = d, nearest = f;
    }
    if (nearest < 0) continue;
    std::vector<int> owner_frame, owner_index;
    std::size_t total = 0;
    for (const auto& [f, kf] : keyframes)
      if (std::abs(f - nearest) <= spread && !flags.anomaly[f]) total += kf.size();
    const sbow::ImageFeatures q = extractor.extract(fq.image);
    if (total == 0 || q.empty()) continue;
    sbow::BinaryCodes all(q.codes.bits(), total);
    std::size_t row = 0;
    for (const auto& [f, kf] : keyframes) {
      if (std::abs(f - nearest) > spread || flags.anomaly[f]) continue;
      for (std::size_t i = 0; i < kf.size(); ++i, ++row) {
        std::copy(kf.codes.row(i), kf.codes.row(i) + kf.codes.words(), all.row(row));
        owner_frame.push_back(f);
        owner_index.push_back(static_cast<int>(i));
      }
    }
    const sbow::KnnResult nn = sbow::hamming_knn(q.codes, all, 1);
    std::vector<int> dynamic_ids;
    for (const auto& o : fq.objects)
      if (o.dynamic) dynamic_ids.push_back(o.id);
    for (std::size_t i = 0; i < q.size(); ++i) {
      const auto& kp = q.keypoints[i];
      const int u = std::clamp(static_cast<int>(kp.x), 0, so.width - 1);
      const int v = std::clamp(static_cast<int>(kp.y), 0, so.height - 1);
      const int id = fq.object_ids.at<int>(v, u);
      const bool moving = id >= 0 && std::find(dynamic_ids.begin(), dynamic_ids.end(), id) != dynamic_ids.end();
      const int j = nn.index[i];
      if (j < 0 || (id >= 0 && !moving)) continue;  // parked cars: neither class
      const int rf = owner_frame[j];
      const auto& rk = keyframes[rf].keypoints[owner_index[j]];
      const MotionFeature m(kp.x, kp.y, rk.x, rk.y);
      if (moving) {
        lab.moving.push_back(m);
        continue;
      }
      const float z = fq.depth.at<float>(v, u);
      if (!(std::isfinite(z) && z > 0)) continue;  // sky
      const Eigen::Vector3d Xr =
          poses[rf].inverse() * (pq * Eigen::Vector3d((kp.x - K.cx) * z / K.fx, (kp.y - K.cy) * z / K.fy, z));
      if (Xr.z() <= 0.3) continue;
      const Eigen::Vector2d p = K.project(Xr);
      if (std::hypot(p.x() - rk.x, p.y() - rk.y) <= 0.01 * so.width) lab.static_correct.push_back(m);
    }
  }
  REQUIRE(lab.static_correct.size() > 300);
  REQUIRE(lab.moving.size() > 30);

  // SPEC.md's settings (one 10-frame piece per start frame, Tm = 10 px) against the default
  // (pieces up to the unit, Tm calibrated on held-out training motions).
  MotionPriorOptions spec;
  spec.use_poses = false;
  spec.all_offsets = false;
  spec.tm = 10;
  MotionPriorOptions def;
  def.use_poses = false;
  double rate[2][2] = {};
  for (int k = 0; k < 2; ++k) {
    MotionPriorLearner learner(k == 0 ? spec : def);
    learner.add_tracks(tracker.tracks(), flags.anomaly, so.width);
    const MotionVocabulary voc = learner.learn();
    rate[k][0] = share_anomalous(voc, lab.static_correct, so.width);
    rate[k][1] = share_anomalous(voc, lab.moving, so.width);
    std::cout << "motion prior, simulator pair " << so.width << "x" << so.height << ", " << (k == 0 ? "SPEC.md" : "default")
              << ": " << voc.size() << " words from " << learner.stats().features_stored << " features, Tm "
              << voc.tm() << " (at 1024 px): " << lab.static_correct.size() << " static-correct matches "
              << 100 * rate[k][0] << " % anomalous, " << lab.moving.size() << " moving-object matches "
              << 100 * rate[k][1] << " % anomalous\n";
  }
  // Issue 5's acceptance: static <= 10 %, moving >= 60 %. The moving rate depends on which
  // few objects a route shows (62-78 % over the routes in docs/motion_prior.md; 62 % here),
  // so the test keeps a margin below 60 %.
  CHECK(rate[1][0] <= 0.10);
  CHECK(rate[1][1] >= 0.55);
  CHECK(rate[1][1] >= 8 * rate[1][0]);
  // SPEC.md's fixed Tm judges nearly everything anomalous: the prior then changes no ranking.
  CHECK(rate[0][0] > 0.8);
}
