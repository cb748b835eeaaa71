#include "changedet/core/types.hpp"

#include <algorithm>
#include <cmath>

#include "changedet/core/check.hpp"
#include "changedet/version.hpp"

namespace changedet {

std::string version() { return CHANGEDET_VERSION_STRING; }

Eigen::Matrix3d CameraIntrinsics::K() const {
  Eigen::Matrix3d k;
  k << fx, 0, cx, 0, fy, cy, 0, 0, 1;
  return k;
}

CameraIntrinsics CameraIntrinsics::scaled(double sx, double sy) const {
  CHANGEDET_CHECK(sx > 0 && sy > 0, "CameraIntrinsics::scaled: factors must be > 0, got " << sx
                                                                                         << ", " << sy);
  // Pixel centres: x' + 0.5 = (x + 0.5) * s.
  return CameraIntrinsics(fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5,
                          static_cast<int>(std::lround(width * sx)),
                          static_cast<int>(std::lround(height * sy)));
}

Eigen::Vector2d CameraIntrinsics::project(const Eigen::Vector3d& p) const {
  return Eigen::Vector2d(fx * p.x() / p.z() + cx, fy * p.y() / p.z() + cy);
}

void CameraIntrinsics::check() const {
  CHANGEDET_CHECK(std::isfinite(fx) && fx > 0, "camera intrinsics: fx must be finite and > 0, got " << fx);
  CHANGEDET_CHECK(std::isfinite(fy) && fy > 0, "camera intrinsics: fy must be finite and > 0, got " << fy);
  CHANGEDET_CHECK(std::isfinite(cx) && std::isfinite(cy),
                  "camera intrinsics: cx, cy must be finite, got " << cx << ", " << cy);
  CHANGEDET_CHECK(width >= 0 && height >= 0,
                  "camera intrinsics: negative size " << width << "x" << height);
}

Pose Pose::from_row_major(const std::array<double, 12>& v) {
  for (double x : v) CHANGEDET_CHECK(std::isfinite(x), "pose: non-finite value " << x);
  Pose p;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) p.R(r, c) = v[r * 4 + c];
    p.t(r) = v[r * 4 + 3];
  }
  return p;
}

std::array<double, 12> Pose::to_row_major() const {
  std::array<double, 12> v{};
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) v[r * 4 + c] = R(r, c);
    v[r * 4 + 3] = t(r);
  }
  return v;
}

Eigen::Matrix<double, 3, 4> Pose::matrix3x4() const {
  Eigen::Matrix<double, 3, 4> m;
  m.leftCols<3>() = R;
  m.col(3) = t;
  return m;
}

double Pose::rotation_deg() const {
  const double c = std::clamp((R.trace() - 1.0) / 2.0, -1.0, 1.0);
  return std::acos(c) * 180.0 / M_PI;
}

void FeatureSet::check() const {
  CHANGEDET_CHECK(descriptors.empty() || descriptors.rows == static_cast<int>(keypoints.size()),
                  "FeatureSet: " << keypoints.size() << " keypoints but " << descriptors.rows
                                 << " descriptor rows");
  if (!descriptors.empty() && descriptors.depth() == CV_32F) {
    CHANGEDET_CHECK(cv::checkRange(descriptors, true, nullptr, -1e30, 1e30),
                    "FeatureSet: descriptors hold NaN or Inf");
  }
}

Box Box::intersect(const Box& o) const {
  return Box(std::max(x0, o.x0), std::max(y0, o.y0), std::min(x1, o.x1), std::min(y1, o.y1));
}

double Box::iou(const Box& o) const {
  const double i = intersect(o).area();
  const double u = area() + o.area() - i;
  return u > 0 ? i / u : 0.0;
}

Box Box::clipped(int w, int h) const {
  return Box(std::clamp(x0, 0.0, double(w)), std::clamp(y0, 0.0, double(h)),
             std::clamp(x1, 0.0, double(w)), std::clamp(y1, 0.0, double(h)));
}

}  // namespace changedet
