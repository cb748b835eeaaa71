// What the ROS 1 (bag_sequence.cpp) and ROS 2 (ros2_bag_sequence.cpp) bag readers share once a
// message is decoded: the message kinds, topic selection and its error messages, frame order,
// pose interpolation, intrinsics from K and raw pixel buffers to cv::Mat (docs/bags.md).
// Private to src/core.
#pragma once

#include <cstdint>
#include <fstream>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Geometry>
#include <opencv2/core.hpp>

#include "changedet/core/sequence.hpp"
#include "changedet/core/types.hpp"

namespace changedet::bag {

/// A bag file read at byte offsets, each read checked against the file's size: an IoError
/// "<file>: truncated <format> (<what> at byte <pos> runs past the end, <size> bytes)".
/// `format` names the kind of file in errors ("bag", "MCAP").
class FileReader {
 public:
  FileReader(const std::string& file, std::string format);
  std::uint64_t size() const { return size_; }
  void read(std::uint64_t pos, void* out, std::uint64_t n, const char* what);
  std::uint32_t u32(std::uint64_t pos, const char* what);  // little endian

 private:
  std::string file_, format_;
  std::ifstream in_;
  std::uint64_t size_ = 0;
};

/// The message types the readers use, by ROS 1 ("sensor_msgs/Image") or ROS 2
/// ("sensor_msgs/msg/Image") name.
enum class Kind { Image, CompressedImage, CameraInfo, Odometry, PoseStamped, Other };
Kind kind_of(const std::string& type);

struct Topic {
  std::string type;  // as the bag names it
  std::size_t messages = 0;
};
using Topics = std::map<std::string, Topic>;

/// The image topic: `requested`, or the only image topic; an IoError listing the image topics
/// when there is none, several, or `requested` is not one.
std::string choose_image_topic(const std::string& file, const Topics& topics, const std::string& requested);
/// The CameraInfo topic: `requested`, or `<camera namespace>/camera_info` of the image topic;
/// "" when that default is absent; an IoError when `requested` is not a CameraInfo topic.
std::string choose_camera_info_topic(const std::string& file, const Topics& topics, const std::string& requested,
                                     const std::string& image_topic);
/// The pose topic: "" for none (`requested` "none", or no pose topic), `requested`, or the
/// only pose topic; an IoError listing the pose topics when several or `requested` is not one.
std::string choose_pose_topic(const std::string& file, const Topics& topics, const std::string& requested);

/// One pose message: its time and the camera-to-world pose.
struct PoseSample {
  double t = 0;
  Eigen::Vector3d p;
  Eigen::Quaterniond q;
};
/// From geometry_msgs/Pose's numbers (x y z, qx qy qz qw); an IoError for a non-finite number
/// or a quaternion whose norm is not 1 (+-1e-3).
PoseSample pose_sample(double t, const double (&xyz_xyzw)[7], const std::string& what);
/// Sets each frame's pose from the samples (position linearly, rotation by slerp; a sample at a
/// frame's own time exactly); frames outside the samples' time span get none.
void interpolate_poses(std::vector<PoseSample> samples, std::vector<Frame>& frames);

/// Frames in stamp order (ties: bag order); the record times when every stamp is 0. `order`
/// maps frame -> message; `what_prefix` + message index + time names each frame in errors.
struct FrameOrder {
  bool use_record_time = false;
  std::vector<std::size_t> order;
  std::vector<std::string> what;
};
FrameOrder order_frames(const std::vector<double>& stamps, const std::vector<double>& record_times,
                        const std::string& what_prefix, std::vector<Frame>& frames);

/// Intrinsics from a CameraInfo's K (row-major 3x3) and size; none for an all-zero K.
std::optional<CameraIntrinsics> intrinsics_from_k(const double (&K)[9], std::uint32_t width, std::uint32_t height,
                                                  const std::string& what);

/// The pixels of a sensor_msgs/Image converted as the imread flags ask (docs/bags.md lists the
/// encodings); `data` holds `size` bytes.
struct RawImage {
  std::uint32_t height = 0, width = 0, step = 0;
  std::string encoding;
  bool big_endian = false;
  const std::uint8_t* data = nullptr;
  std::size_t size = 0;
};
cv::Mat decode_raw_image(const RawImage& image, const std::string& what, int imread_flags);

}  // namespace changedet::bag
