// Five-point monocular visual odometry with degeneracy tests.
#include <algorithm>
#include <chrono>
#include <cmath>

#include <Eigen/SVD>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgcodecs.hpp>

#include "changedet/core/check.hpp"
#include "changedet/egomotion.hpp"
#include "egomotion_internal.hpp"

namespace changedet {

namespace {

constexpr const char* kStatusNames[] = {"ok",    "first_frame", "too_few_tracks",   "standstill",
                                        "pure_rotation", "blank", "estimation_failed"};

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  return *mid;
}

double angle_deg(const Eigen::Matrix3d& R) {
  const double c = std::clamp((R.trace() - 1.0) / 2.0, -1.0, 1.0);
  return std::acos(c) * 180.0 / M_PI;
}

// Least-squares rotation with cur ≈ R * prev (Kabsch) over the selected bearings.
Eigen::Matrix3d kabsch(const std::vector<Eigen::Vector3d>& a, const std::vector<Eigen::Vector3d>& b,
                       const std::vector<char>& use) {
  Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
  for (std::size_t i = 0; i < a.size(); ++i)
    if (use[i]) H += a[i] * b[i].transpose();
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d U = svd.matrixU(), V = svd.matrixV();
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  D(2, 2) = (V * U.transpose()).determinant() < 0 ? -1.0 : 1.0;
  return V * D * U.transpose();
}

struct RotationFit {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();  // cur = R * prev (camera 1 -> camera 2)
  double parallax = 0;                              // median residual flow, pixels
  int inliers = 0;
};

// Rotation-only model fitted robustly (trimmed re-fits): what is left of the flow after the
// best rotation is the parallax that makes the translation observable.
RotationFit fit_rotation(const std::vector<cv::Point2f>& p0, const std::vector<cv::Point2f>& p1,
                         const CameraIntrinsics& cam, double inlier_px) {
  const std::size_t n = p0.size();
  std::vector<Eigen::Vector3d> a(n), b(n);
  for (std::size_t i = 0; i < n; ++i) {
    a[i] = Eigen::Vector3d((p0[i].x - cam.cx) / cam.fx, (p0[i].y - cam.cy) / cam.fy, 1.0).normalized();
    b[i] = Eigen::Vector3d((p1[i].x - cam.cx) / cam.fx, (p1[i].y - cam.cy) / cam.fy, 1.0).normalized();
  }
  std::vector<char> use(n, 1);
  std::vector<double> res(n);
  RotationFit fit;
  for (int iter = 0; iter < 4; ++iter) {
    fit.R = kabsch(a, b, use);
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d q = fit.R * a[i];
      if (q.z() <= 1e-9) {
        res[i] = 1e9;
        continue;
      }
      const double u = cam.fx * q.x() / q.z() + cam.cx, v = cam.fy * q.y() / q.z() + cam.cy;
      res[i] = std::hypot(u - p1[i].x, v - p1[i].y);
    }
    const double cut = std::max(inlier_px, 2.5 * median(res));
    int kept = 0;
    for (std::size_t i = 0; i < n; ++i) kept += (use[i] = res[i] <= cut) ? 1 : 0;
    if (kept < 3) std::fill(use.begin(), use.end(), 1);
  }
  fit.parallax = median(res);
  fit.inliers = static_cast<int>(std::count_if(res.begin(), res.end(), [&](double r) { return r <= inlier_px; }));
  return fit;
}

bool finite_pose(const Eigen::Matrix3d& R, const Eigen::Vector3d& t) { return R.allFinite() && t.allFinite(); }

}  // namespace

std::string to_string(OdometryStatus s) {
  const int i = static_cast<int>(s);
  CHANGEDET_CHECK(i >= 0 && i < 7, "to_string: invalid OdometryStatus " << i);
  return kStatusNames[i];
}

OdometryStatus odometry_status_from_string(const std::string& s) {
  for (int i = 0; i < 7; ++i)
    if (s == kStatusNames[i]) return static_cast<OdometryStatus>(i);
  CHANGEDET_CHECK(false, "unknown odometry status '" << s << "'");
  return OdometryStatus::Ok;
}

OdometryFrame estimate_relative_motion(const std::vector<cv::Point2f>& prev, const std::vector<cv::Point2f>& cur,
                                       const CameraIntrinsics& camera, const EgoMotionOptions& opt) {
  camera.check();
  opt.check();
  CHANGEDET_CHECK(prev.size() == cur.size(), "estimate_relative_motion: " << prev.size() << " previous points but "
                                                                          << cur.size() << " current points");
  OdometryFrame f;
  f.tracks = static_cast<int>(prev.size());
  for (std::size_t i = 0; i < prev.size(); ++i)
    CHANGEDET_CHECK(std::isfinite(prev[i].x) && std::isfinite(prev[i].y) && std::isfinite(cur[i].x) &&
                        std::isfinite(cur[i].y),
                    "estimate_relative_motion: non-finite point at index " << i);
  if (f.tracks < opt.min_tracks) {
    f.status = OdometryStatus::TooFewTracks;
    return f;
  }

  const RotationFit rot = fit_rotation(prev, cur, camera, opt.ransac_threshold);
  f.parallax = rot.parallax;
  if (rot.parallax < opt.min_parallax) {
    // No translation can be observed: either nothing moved or the camera only turned.
    f.inliers = rot.inliers;
    if (angle_deg(rot.R) < opt.min_rotation_deg) {
      f.status = OdometryStatus::Standstill;
    } else {
      f.status = OdometryStatus::PureRotation;
      f.R = rot.R.transpose();
    }
    return f;
  }

  const cv::Mat K = (cv::Mat_<double>(3, 3) << camera.fx, 0, camera.cx, 0, camera.fy, camera.cy, 0, 0, 1);
  const int method = opt.ransac_method < 0 ? cv::USAC_ACCURATE : opt.ransac_method;
  cv::Mat E, mask, Rcv, tcv;
  int good = 0;
  try {
    E = cv::findEssentialMat(prev, cur, K, method, opt.ransac_confidence, opt.ransac_threshold, mask);
    if (E.rows >= 3 && E.cols == 3) {
      if (E.rows > 3) E = E.rowRange(0, 3).clone();
      good = cv::recoverPose(E, prev, cur, K, Rcv, tcv, mask);
    }
  } catch (const cv::Exception&) {
    good = 0;  // a degenerate sample set; reported as EstimationFailed below
  }
  Eigen::Matrix3d R12;
  Eigen::Vector3d t12;
  if (good > 0) {
    cv::cv2eigen(Rcv, R12);
    cv::cv2eigen(tcv, t12);
  }
  if (good < opt.min_inliers || !finite_pose(R12, t12) || t12.norm() < 1e-12) {
    f.status = OdometryStatus::EstimationFailed;
    f.inliers = good;
    f.R = rot.R.transpose();
    return f;
  }
  // recoverPose: X_cur = R12 X_prev + t12. KITTI relative motion maps cur to prev: [R12^T | -R12^T t12].
  f.status = OdometryStatus::Ok;
  f.inliers = good;
  f.R = R12.transpose();
  f.t = (-(R12.transpose() * t12)).normalized();
  return f;
}

VisualOdometry::VisualOdometry(const CameraIntrinsics& camera, const EgoMotionOptions& options)
    : camera_(camera), opt_(options), tracker_(options), keyframes_(options) {
  camera_.check();
  opt_.check();
}

void VisualOdometry::reset() {
  tracker_.reset();
  keyframes_.reset();
  frames_.clear();
  prev_blank_ = false;
}

OdometryFrame VisualOdometry::process(const cv::Mat& image) {
  const auto t0 = std::chrono::steady_clock::now();
  const TrackerFrameStats st = tracker_.process(image);
  const int index = static_cast<int>(frames_.size());
  OdometryFrame f;
  if (index == 0) {
    f.status = st.blank ? OdometryStatus::Blank : OdometryStatus::FirstFrame;
  } else if (st.blank || prev_blank_) {
    f.status = OdometryStatus::Blank;
  } else {
    std::vector<cv::Point2f> p0, p1;
    for (std::size_t k : tracker_.active()) {
      const Track& t = tracker_.tracks()[k];
      if (t.start_frame <= index - 1 && t.end_frame() == index) {
        p0.push_back(t.points[t.points.size() - 2]);
        p1.push_back(t.points.back());
      }
    }
    f = estimate_relative_motion(p0, p1, camera_, opt_);
  }
  prev_blank_ = st.blank;
  f.index = index;
  if (!finite_pose(f.R, f.t)) {  // defensive: never hand out a NaN pose
    f.R.setIdentity();
    f.t.setZero();
    f.status = OdometryStatus::EstimationFailed;
  }
  std::vector<std::int64_t> established;
  for (std::size_t k : tracker_.active()) {
    const Track& t = tracker_.tracks()[k];
    if (t.length() >= opt_.keyframe_min_track_age) established.push_back(t.id);
  }
  f.keyframe = keyframes_.add_frame(index, established, f.R);
  f.ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  frames_.push_back(f);
  return f;
}

std::vector<OdometryFrame> VisualOdometry::run(const Sequence& seq, std::size_t first, std::size_t count,
                                               const std::function<void(std::size_t, std::size_t)>& progress) {
  CHANGEDET_CHECK(first < seq.size() || (seq.empty() && first == 0),
                  "VisualOdometry::run: first frame " << first << " beyond the " << seq.size() << " frames of "
                                                      << seq.path());
  const std::size_t n = count == 0 ? seq.size() - first : std::min(count, seq.size() - first);
  reset();
  for (std::size_t i = 0; i < n; ++i) {
    process(seq.load_image(first + i, cv::IMREAD_GRAYSCALE));
    if (progress) progress(i + 1, n);
  }

  bool all_poses = n > 0;
  for (std::size_t i = 0; i < n; ++i) all_poses = all_poses && seq.frame(first + i).pose.has_value();
  if (opt_.metric_from_poses && all_poses) {
    std::vector<Pose> poses;
    for (std::size_t i = 0; i < n; ++i) poses.push_back(*seq.frame(first + i).pose);
    apply_scale(frames_, step_lengths(poses));
  } else if (opt_.speed > 0) {
    std::vector<double> steps(n, 0.0);
    for (std::size_t i = 1; i < n; ++i) {
      const double dt = seq.frame(first + i).timestamp - seq.frame(first + i - 1).timestamp;
      steps[i] = opt_.speed * (dt > 0 && std::isfinite(dt) ? dt : 1.0);
    }
    apply_scale(frames_, steps);
  }
  AnomalyEgoMotionFilter(opt_).apply(frames_);
  return frames_;
}

std::vector<Pose> chain_poses(const std::vector<OdometryFrame>& frames, const Pose& origin) {
  std::vector<Pose> out;
  out.reserve(frames.size());
  Pose p = origin;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    if (i > 0) p = p * frames[i].relative();
    out.push_back(p);
  }
  return out;
}

std::vector<Pose> relative_motions(const std::vector<Pose>& poses) {
  std::vector<Pose> out;
  out.reserve(poses.size());
  for (std::size_t i = 0; i < poses.size(); ++i) out.push_back(i == 0 ? Pose() : poses[i - 1].inverse() * poses[i]);
  return out;
}

std::vector<double> step_lengths(const std::vector<Pose>& poses) {
  std::vector<double> out(poses.size(), 0.0);
  for (std::size_t i = 1; i < poses.size(); ++i) out[i] = (poses[i].t - poses[i - 1].t).norm();
  return out;
}

void apply_scale(std::vector<OdometryFrame>& frames, const std::vector<double>& steps) {
  CHANGEDET_CHECK(steps.size() == frames.size(),
                  "apply_scale: " << steps.size() << " step lengths for " << frames.size() << " frames");
  for (std::size_t i = 0; i < frames.size(); ++i) {
    CHANGEDET_CHECK(std::isfinite(steps[i]) && steps[i] >= 0,
                    "apply_scale: step length " << steps[i] << " at frame " << i);
    const double n = frames[i].t.norm();
    if (n > 0) frames[i].t *= steps[i] / n;
  }
}

}  // namespace changedet
