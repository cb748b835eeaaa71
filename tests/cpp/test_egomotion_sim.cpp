// The ego-motion component on simulator frames (ground-truthed poses): errors and the
// anomaly ego-motion flags against the curvature of the GT path, through a corner.
#include <algorithm>
#include <cmath>
#include <iostream>

#include <opencv2/imgproc.hpp>

#include "changedet/egomotion.hpp"
#include "changedet/sim.hpp"
#include "test_util.hpp"

using namespace changedet;

namespace {
double rot_angle_deg(const Eigen::Matrix3d& R) {
  return std::acos(std::clamp((R.trace() - 1.0) / 2.0, -1.0, 1.0)) * 180.0 / M_PI;
}
double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}
}  // namespace

TEST_CASE("simulated corner: VO errors and anomaly flags against GT curvature", "[egomotion][sim]") {
  sim::Options so;
  so.frames = 1600;
  so.width = 512;
  so.height = 384;
  so.fx = so.fy = 795.0 * 512 / 1024;
  so.seed = 1;
  so.moving_cars = 0;  // a static world: the test is about ego-motion, not moving objects
  so.pedestrians = 0;
  const sim::Simulator simulator(so);
  std::vector<Pose> all;
  for (int f = 0; f < so.frames; ++f) all.push_back(simulator.pose(0, f));
  const auto gt_all = AnomalyEgoMotionFilter().evaluate(all);
  // A window of 70 frames from 20 frames before the first corner.
  const auto first = std::find(gt_all.anomaly.begin(), gt_all.anomaly.end(), true);
  REQUIRE(first != gt_all.anomaly.end());
  const int start = std::max(0, static_cast<int>(first - gt_all.anomaly.begin()) - 20);
  const int n = std::min(70, so.frames - start);

  VisualOdometry vo(simulator.intrinsics());
  std::vector<Pose> gt;
  for (int i = 0; i < n; ++i) {
    const auto r = simulator.render(0, start + i);
    vo.process(r.image);
    gt.push_back(r.pose);
  }
  std::vector<OdometryFrame> frames = vo.frames();
  const auto rel = relative_motions(gt);
  std::vector<double> er, et;
  for (int i = 1; i < n; ++i) {
    if (!frames[i].valid()) continue;
    er.push_back(rot_angle_deg(frames[i].R.transpose() * rel[i].R));
    et.push_back(std::acos(std::clamp(frames[i].t.dot(rel[i].t.normalized()), -1.0, 1.0)) * 180 / M_PI);
  }
  AnomalyEgoMotionFilter filter;
  filter.apply(frames);
  const auto gtf = filter.evaluate(gt);
  int tp = 0, fp = 0, fn = 0;
  for (int i = 0; i < n; ++i) {
    tp += frames[i].anomaly && gtf.anomaly[i];
    fp += frames[i].anomaly && !gtf.anomaly[i];
    fn += !frames[i].anomaly && gtf.anomaly[i];
  }
  const double precision = tp + fp ? double(tp) / (tp + fp) : 1.0, recall = tp + fn ? double(tp) / (tp + fn) : 1.0;
  std::cout << "sim corner (frames " << start << ".." << start + n - 1 << ", 512x384): ok " << er.size() << "/"
            << n - 1 << ", median rot err " << median(er) << " deg, t-dir " << median(et) << " deg, flags GT "
            << gtf.flagged() << " VO " << (tp + fp) << ", precision " << precision << ", recall " << recall << "\n";
  CHECK(er.size() >= 0.9 * (n - 1));
  CHECK(median(er) <= 0.15);
  CHECK(median(et) <= 3.0);
  CHECK(gtf.flagged() >= 10);
  CHECK(gtf.flagged() <= n - 10);
  CHECK(precision >= 0.9);
  CHECK(recall >= 0.9);
}
