// Real-data acceptance of the ego-motion component on KITTI odometry (mini extract).
#include <algorithm>
#include <cmath>
#include <iostream>

#include "changedet/core.hpp"
#include "changedet/egomotion.hpp"
#include "test_util.hpp"

using namespace changedet;

namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}

double rot_angle_deg(const Eigen::Matrix3d& R) {
  return std::acos(std::clamp((R.trace() - 1.0) / 2.0, -1.0, 1.0)) * 180.0 / M_PI;
}

struct Errors {
  double rot_med = 0, trans_med = 0;
  int ok = 0;
};

Errors errors_vs_gt(const std::vector<OdometryFrame>& frames, const std::vector<Pose>& gt) {
  const auto rel = relative_motions(gt);
  std::vector<double> er, et;
  Errors e;
  for (std::size_t i = 1; i < frames.size(); ++i) {
    if (frames[i].status != OdometryStatus::Ok) continue;
    ++e.ok;
    er.push_back(rot_angle_deg(frames[i].R.transpose() * rel[i].R));
    const double c = frames[i].t.normalized().dot(rel[i].t.normalized());
    et.push_back(std::acos(std::clamp(c, -1.0, 1.0)) * 180.0 / M_PI);
  }
  e.rot_med = median(er);
  e.trans_med = median(et);
  return e;
}

struct Run {
  std::vector<OdometryFrame> frames;
  std::vector<Pose> gt;
  Errors err;
  AnomalyEgoMotionResult gt_flags;
};

Run run_sequence(const std::string& dir) {
  auto seq = Sequence::Open(dir);
  VisualOdometry vo(*seq->intrinsics());
  Run r;
  r.frames = vo.run(*seq);
  for (std::size_t i = 0; i < seq->size(); ++i) r.gt.push_back(*seq->frame(i).pose);
  r.err = errors_vs_gt(r.frames, r.gt);
  r.gt_flags = AnomalyEgoMotionFilter().evaluate(r.gt);
  return r;
}

int flagged(const std::vector<OdometryFrame>& f) {
  return static_cast<int>(std::count_if(f.begin(), f.end(), [](const OdometryFrame& x) { return x.anomaly; }));
}

}  // namespace

TEST_CASE("KITTI sequence 1: rotation and translation-direction errors, few anomaly flags", "[egomotion][kitti]") {
  const std::string dir = test::shared_data("kitti-vo-mini/KITTI_sequence_1");
  CHANGEDET_REQUIRE_DATA(dir);
  const Run r = run_sequence(dir);
  REQUIRE(r.frames.size() == 51);
  INFO("median rot err " << r.err.rot_med << " deg, median t-dir err " << r.err.trans_med << " deg, ok frames "
                         << r.err.ok << ", flagged " << flagged(r.frames));
  std::cout << "KITTI_sequence_1: median rot err " << r.err.rot_med << " deg, t-dir " << r.err.trans_med
            << " deg, ok " << r.err.ok << "/50, flagged " << flagged(r.frames) << "/51 (GT flagged "
            << r.gt_flags.flagged() << ")\n";
  CHECK(r.err.ok >= 45);
  CHECK(r.err.rot_med <= 0.15);
  CHECK(r.err.trans_med <= 3.0);
  CHECK(flagged(r.frames) <= 0.05 * 51);
  for (const auto& f : r.frames) CHECK((f.R.allFinite() && f.t.allFinite()));
}

TEST_CASE("KITTI sequence 2: errors and the ~98 degree turn flagged as anomaly ego-motion", "[egomotion][kitti]") {
  const std::string dir = test::shared_data("kitti-vo-mini/KITTI_sequence_2");
  CHANGEDET_REQUIRE_DATA(dir);
  const Run r = run_sequence(dir);
  REQUIRE(r.frames.size() == 51);
  std::cout << "KITTI_sequence_2: median rot err " << r.err.rot_med << " deg, t-dir " << r.err.trans_med
            << " deg, ok " << r.err.ok << "/50, flagged " << flagged(r.frames) << "/51 (GT flagged "
            << r.gt_flags.flagged() << ")\n";
  CHECK(r.err.ok >= 45);
  CHECK(r.err.rot_med <= 0.15);
  CHECK(r.err.trans_med <= 3.0);
  // The turn: GT heading change over the sequence and flags where GT curvature is high.
  const double total_turn = rot_angle_deg(r.gt.front().R.transpose() * r.gt.back().R);
  CHECK(total_turn > 80);
  int gt_turn = 0, hit = 0;
  for (std::size_t i = 0; i < r.frames.size(); ++i) {
    if (r.gt_flags.curvature_deg[i] > 10.0) {
      ++gt_turn;
      hit += r.frames[i].anomaly ? 1 : 0;
    }
  }
  REQUIRE(gt_turn > 0);
  CHECK(hit >= 0.9 * gt_turn);
  CHECK(flagged(r.frames) >= 10);
  // The VO curvature follows the GT curvature.
  double worst = 0;
  for (std::size_t i = 0; i < r.frames.size(); ++i)
    worst = std::max(worst, std::abs(r.frames[i].curvature_deg - r.gt_flags.curvature_deg[i]));
  CHECK(worst < 5.0);
}
