#include "changedet/core/types.hpp"

#include <algorithm>
#include <cmath>

#include "changedet/core/check.hpp"
#include "changedet/version.hpp"

namespace changedet {

std::string version() { return CHANGEDET_VERSION_STRING; }

std::string mat_type_name(int type) {
  static const char* const depths[] = {"8U", "8S", "16U", "16S", "32S", "32F", "64F", "16F"};
  const int depth = CV_MAT_DEPTH(type), cn = CV_MAT_CN(type);
  return std::string("CV_") + depths[depth] + "C" + std::to_string(cn);
}

void check_image(const cv::Mat& image, const std::string& what, int min_side) {
  CHANGEDET_CHECK(!image.empty(), what << ": empty image");
  CHANGEDET_CHECK(image.dims == 2, what << ": expected a 2-D image, got " << image.dims << " dimensions");
  CHANGEDET_CHECK(image.depth() == CV_8U, what << ": expected an 8-bit image, got " << mat_type_name(image.type())
                                               << " (convert 16-bit or float images to 8-bit first)");
  const int c = image.channels();
  CHANGEDET_CHECK(c == 1 || c == 3 || c == 4,
                  what << ": expected 1, 3 or 4 channels (gray, BGR, BGRA), got " << mat_type_name(image.type()));
  CHANGEDET_CHECK(image.cols <= kMaxImageSide && image.rows <= kMaxImageSide &&
                      static_cast<long long>(image.cols) * image.rows <= kMaxImagePixels,
                  what << ": image " << image.cols << "x" << image.rows << " exceeds the limit of " << kMaxImageSide
                       << " pixels per side and " << kMaxImagePixels << " pixels in all");
  CHANGEDET_CHECK(image.cols >= min_side && image.rows >= min_side,
                  what << ": image " << image.cols << "x" << image.rows << " is too small (at least " << min_side
                       << " pixels per side)");
}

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
