// Core value types shared by every component: camera, pose, frame, features, boxes, tracks.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

namespace changedet {

/// Library version, e.g. "0.1.0"; equals `changedet.__version__` in Python.
std::string version();

/// Images every entry point takes (facade queries, the tracker, the local-feature
/// extractors, the Harris-Laplace detector, sequences): 8-bit, 1 (gray), 3 (BGR) or 4 (BGRA)
/// channels, 2-D, at least 1 pixel, at most kMaxImageSide pixels per side and kMaxImagePixels
/// pixels in all (a 20000 x 20000 frame is refused instead of exhausting memory; see
/// docs/reliability.md). 16-bit or float images are refused, not rescaled: convert them first.
inline constexpr int kMaxImageSide = 16384;
inline constexpr long long kMaxImagePixels = 40000000;  ///< e.g. 7680 x 5200 (SBoW peaks near 80 bytes a pixel)
/// Throws std::invalid_argument naming `what`, the size and the type (e.g. "CV_16UC1")
/// unless `image` is such an image with both sides >= min_side.
void check_image(const cv::Mat& image, const std::string& what, int min_side = 1);
/// A readable name of an OpenCV matrix type ("CV_8UC3").
std::string mat_type_name(int type);

/// Pinhole camera intrinsics in pixels. width/height are 0 when unknown.
struct CameraIntrinsics {
  double fx = 0, fy = 0, cx = 0, cy = 0;
  int width = 0, height = 0;

  CameraIntrinsics() = default;
  CameraIntrinsics(double fx_, double fy_, double cx_, double cy_, int w = 0, int h = 0)
      : fx(fx_), fy(fy_), cx(cx_), cy(cy_), width(w), height(h) {}

  bool valid() const { return fx > 0 && fy > 0; }
  Eigen::Matrix3d K() const;
  /// The same camera for an image resized by (sx, sy).
  CameraIntrinsics scaled(double sx, double sy) const;
  /// Project a point in camera coordinates (z forward) to pixels.
  Eigen::Vector2d project(const Eigen::Vector3d& p_cam) const;
  /// Throws std::invalid_argument naming the field when not usable.
  void check() const;
};

/// Rigid transform [R|t]. As a camera pose it maps camera to world coordinates
/// (KITTI odometry convention: x right, y down, z forward; pose_i = pose_{i-1} * rel_i).
struct Pose {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();

  Pose() = default;
  Pose(const Eigen::Matrix3d& R_, const Eigen::Vector3d& t_) : R(R_), t(t_) {}

  static Pose identity() { return Pose(); }
  /// From 12 numbers, row-major 3x4 (a poses.txt line). Throws on non-finite values.
  static Pose from_row_major(const std::array<double, 12>& v);
  std::array<double, 12> to_row_major() const;
  Eigen::Matrix<double, 3, 4> matrix3x4() const;

  Pose operator*(const Pose& o) const { return Pose(R * o.R, R * o.t + t); }
  Eigen::Vector3d operator*(const Eigen::Vector3d& p) const { return R * p + t; }
  Pose inverse() const { return Pose(R.transpose(), -(R.transpose() * t)); }
  /// Camera centre in world coordinates (for a camera-to-world pose).
  const Eigen::Vector3d& center() const { return t; }
  /// Rotation angle in degrees.
  double rotation_deg() const;
  bool finite() const { return R.allFinite() && t.allFinite(); }
};

/// One image of a sequence. The image itself is loaded lazily by the Sequence.
struct Frame {
  int index = 0;
  double timestamp = 0;      ///< seconds; the index when the source has no time
  std::string image_path;    ///< empty for video frames
  std::optional<Pose> pose;  ///< ground truth or GPS pose, camera-to-world
};

/// A local feature's location. scale is the characteristic scale (sigma) in pixels.
struct Keypoint {
  float x = 0, y = 0;
  float scale = 1;
  float angle = -1;  ///< degrees, -1 when not oriented
  float response = 0;
};

/// Keypoints with one descriptor row per keypoint (CV_32F float, or CV_8U packed bits).
struct FeatureSet {
  std::vector<Keypoint> keypoints;
  cv::Mat descriptors;

  std::size_t size() const { return keypoints.size(); }
  bool empty() const { return keypoints.empty(); }
  /// Throws when rows and keypoints disagree or descriptors hold NaN/Inf.
  void check() const;
};

/// Axis-aligned box in pixels, [x0, x1) x [y0, y1).
struct Box {
  double x0 = 0, y0 = 0, x1 = 0, y1 = 0;

  Box() = default;
  Box(double a, double b, double c, double d) : x0(a), y0(b), x1(c), y1(d) {}
  double width() const { return x1 > x0 ? x1 - x0 : 0; }
  double height() const { return y1 > y0 ? y1 - y0 : 0; }
  double area() const { return width() * height(); }
  bool empty() const { return area() <= 0; }
  bool contains(double x, double y) const { return x >= x0 && x < x1 && y >= y0 && y < y1; }
  Box intersect(const Box& o) const;
  double iou(const Box& o) const;
  /// Clipped to an image of the given size.
  Box clipped(int width, int height) const;
};

/// A feature track: the same scene point seen in consecutive frames.
/// points[k] is its position in frame start_frame + k.
struct Track {
  std::int64_t id = 0;
  int start_frame = 0;
  std::vector<cv::Point2f> points;

  int length() const { return static_cast<int>(points.size()); }
  int end_frame() const { return start_frame + length() - 1; }  ///< last frame seen
  bool covers(int frame) const { return frame >= start_frame && frame <= end_frame(); }
  const cv::Point2f& at_frame(int frame) const { return points.at(frame - start_frame); }
};

/// What the change scorer asks of a motion prior: is the image motion from a query
/// feature at (xq, yq) to its matched reference feature at (xr, yr) one that static
/// scene points never show? Implemented by the motion prior component (MotionVocabulary);
/// the scorer sees only this interface, so a no-prior mode is simply a null pointer.
class MotionAnomalyTest {
 public:
  virtual ~MotionAnomalyTest() = default;
  /// Coordinates in pixels of an image of `image_width` columns (thresholds scale with it).
  virtual bool is_anomalous(float xq, float yq, float xr, float yr, int image_width) const = 0;
};

}  // namespace changedet
