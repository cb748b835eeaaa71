// Readers for image sequences. Images are loaded on demand, so a sequence of
// 17,000 frames costs only its file list in memory.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "changedet/core/types.hpp"

namespace changedet {

/// How Sequence::Open reads a source. Only ROS bags (1 and 2) use these today; for the other kinds a
/// non-empty topic is refused (std::invalid_argument), so a typo is not silently ignored.
struct SequenceOptions {
  /// The bag's image topic (sensor_msgs/Image or sensor_msgs/CompressedImage); "" = the bag's
  /// only image topic. None, several, or an unknown name: an IoError listing the image topics.
  std::string topic;
  /// The pose topic (nav_msgs/Odometry or geometry_msgs/PoseStamped); "" = the bag's only
  /// pose topic when there is exactly one (none: frames without poses; several: an IoError
  /// listing them), "none" = do not read poses.
  std::string pose_topic;
  /// The sensor_msgs/CameraInfo topic; "" = `<camera namespace>/camera_info`, the camera
  /// namespace being the image topic without its last name (and without a trailing
  /// `/compressed`): /cam/image_raw/compressed -> /cam/camera_info. Absent: no intrinsics.
  std::string camera_info_topic;
};

/// An ordered sequence of frames with lazily loaded images.
class Sequence {
 public:
  virtual ~Sequence() = default;

  /// Opens a sequence folder (INTERFACES.md), a KITTI odometry folder, a Malaga Urban
  /// extract, a ROS 1 bag (BagSequence), a ROS 2 bag (Ros2BagSequence) or a video file,
  /// chosen by what `path` holds.
  /// Throws IoError when none fits.
  static std::unique_ptr<Sequence> Open(const std::string& path, const SequenceOptions& options = {});

  /// "folder", "kitti", "malaga", "bag" (ROS 1), "ros2_bag" or "video".
  virtual std::string kind() const = 0;
  virtual const std::string& path() const = 0;
  virtual std::size_t size() const = 0;
  virtual const Frame& frame(std::size_t i) const = 0;
  /// Intrinsics when the source provides them (calib.txt, P0, Malaga's rectified camera).
  virtual std::optional<CameraIntrinsics> intrinsics() const = 0;
  /// Loads frame i's image (cv::IMREAD_* flags). Throws IoError naming the file when
  /// it is missing or unreadable.
  virtual cv::Mat load_image(std::size_t i, int imread_flags = 1 /*cv::IMREAD_COLOR*/) const = 0;

  bool empty() const { return size() == 0; }
  bool has_poses() const;
  /// Sum of distances between consecutive poses (metres); 0 without poses.
  double path_length() const;
};

/// A sequence of image files on disk (the base of the folder, KITTI and Malaga readers):
/// the frame list is kept, images are read on demand.
class ImageFileSequence : public Sequence {
 public:
  const std::string& path() const override { return dir_; }
  std::size_t size() const override { return frames_.size(); }
  const Frame& frame(std::size_t i) const override;
  std::optional<CameraIntrinsics> intrinsics() const override { return intrinsics_; }
  cv::Mat load_image(std::size_t i, int imread_flags = 1) const override;

 protected:
  explicit ImageFileSequence(std::string dir) : dir_(std::move(dir)) {}
  std::string dir_;
  std::vector<Frame> frames_;
  std::optional<CameraIntrinsics> intrinsics_;
};

/// INTERFACES.md sequence folder: images/*.png|jpg, optional poses.txt and calib.txt.
class SequenceFolder : public ImageFileSequence {
 public:
  explicit SequenceFolder(const std::string& dir);
  std::string kind() const override { return "folder"; }
  static bool Detect(const std::string& dir);
};

/// KITTI odometry layout: image_0/ (or image_l/), poses.txt, calib.txt with P0 (with or
/// without the "P0:" prefix), times.txt when present.
class KittiSequence : public ImageFileSequence {
 public:
  explicit KittiSequence(const std::string& dir);
  std::string kind() const override { return "kitti"; }
  static bool Detect(const std::string& dir);
};

/// Malaga Urban extract: rectified left images img_CAMERA1_<time>_left.jpg (in the folder
/// or a *_Images sub-folder) and, when present, the *_GPS.txt file, whose local X/Y/Z
/// positions (interpolated at each image's time stamp, heading from the track direction)
/// become the frame poses. Intrinsics: the dataset's rectified 1024x768 camera.
class MalagaSequence : public ImageFileSequence {
 public:
  explicit MalagaSequence(const std::string& dir);
  std::string kind() const override { return "malaga"; }
  static bool Detect(const std::string& dir);
};

/// A video file read through cv::VideoCapture; frames are decoded on demand
/// (sequential access is fast, random access seeks).
class VideoSequence : public Sequence {
 public:
  explicit VideoSequence(const std::string& file);
  ~VideoSequence() override;
  std::string kind() const override { return "video"; }
  const std::string& path() const override { return file_; }
  std::size_t size() const override { return frames_.size(); }
  const Frame& frame(std::size_t i) const override;
  std::optional<CameraIntrinsics> intrinsics() const override { return std::nullopt; }
  cv::Mat load_image(std::size_t i, int imread_flags = 1) const override;

 private:
  struct Decoder;
  std::string file_;
  std::vector<Frame> frames_;
  std::unique_ptr<Decoder> decoder_;
};

/// What the ROS 1 and ROS 2 bag readers share: the frames (in header-stamp order), the intrinsics
/// and the topics read (docs/bags.md).
class RosBagSequence : public Sequence {
 public:
  const std::string& path() const override { return path_; }
  std::size_t size() const override { return frames_.size(); }
  const Frame& frame(std::size_t i) const override;
  std::optional<CameraIntrinsics> intrinsics() const override { return intrinsics_; }

  /// The image topic read and its message type as the bag names it ("sensor_msgs/Image",
  /// "sensor_msgs/msg/CompressedImage", ...); the pose topic ("" without poses).
  const std::string& topic() const { return topic_; }
  const std::string& message_type() const { return type_; }
  const std::string& pose_topic() const { return pose_topic_; }

 protected:
  explicit RosBagSequence(std::string path) : path_(std::move(path)) {}
  std::string path_, topic_, type_, pose_topic_;
  std::vector<Frame> frames_;
  std::optional<CameraIntrinsics> intrinsics_;
};

/// A ROS 1 bag (format 2.0, any chunk compression rosbag reads) through Debian's
/// librosbag-storage (docs/bags.md). Open indexes the image topic's messages and reads each
/// once for its header stamp (nothing is kept but the stamps and rosbag's index); load_image
/// reads and decodes one message. Frames are in header-stamp order (ties: bag order; the
/// bag's record times when every image stamp is 0). sensor_msgs/Image encodings: mono8, 8UC1,
/// bgr8, rgb8, 8UC3, bgra8, rgba8, mono16 and 16UC1 (to 8 bits by dropping the low byte, as
/// OpenCV reads a 16-bit PNG), bayer_rggb8/bggr8/gbrg8/grbg8 (OpenCV demosaicing), uyvy and
/// yuyv (yuv422, yuv422_yuy2); sensor_msgs/CompressedImage: what cv::imdecode reads, PNG and
/// JPEG checked as read_image_file checks files. Intrinsics: K of the first CameraInfo
/// message (fx fy cx cy, its width and height). Poses: the pose messages taken as
/// camera-to-world poses, interpolated to each image stamp (position linearly, rotation by
/// slerp); frames outside the pose messages' time span get none. A damaged bag is an IoError
/// at open; a damaged or unsupported image message, an IoError from load_image naming the
/// message (so UnreadableFrames::Skip can leave it out). Thread-safe: reads are serialised.
class BagSequence : public RosBagSequence {
 public:
  explicit BagSequence(const std::string& file, const SequenceOptions& options = {});
  ~BagSequence() override;
  std::string kind() const override { return "bag"; }
  cv::Mat load_image(std::size_t i, int imread_flags = 1) const override;
  /// True for a file that starts like a ROS bag ("#ROSBAG V").
  static bool Detect(const std::string& file);

 private:
  struct Reader;
  std::unique_ptr<Reader> reader_;
};

/// A ROS 2 bag (docs/bags.md): a rosbag2 folder (metadata.yaml and the .mcap or .db3 files it
/// lists), a single .mcap file or a single .db3 file. MCAP is read from the published format
/// (chunks uncompressed, zstd or lz4; the summary section and message indexes when present, a
/// linear scan of the records otherwise), .db3 through SQLite. Messages are CDR:
/// sensor_msgs/msg/Image and CompressedImage (the encodings and checks of BagSequence),
/// CameraInfo, nav_msgs/msg/Odometry, geometry_msgs/msg/PoseStamped. Topics are chosen, frames
/// ordered, poses interpolated and intrinsics read as for a ROS 1 bag (SequenceOptions), with the
/// same error messages. Lazy: open indexes the messages and reads each image message once for
/// its stamp; load_image reads and decodes one. Thread-safe: reads are serialised.
class Ros2BagSequence : public RosBagSequence {
 public:
  explicit Ros2BagSequence(const std::string& path, const SequenceOptions& options = {});
  ~Ros2BagSequence() override;
  std::string kind() const override { return "ros2_bag"; }
  cv::Mat load_image(std::size_t i, int imread_flags = 1) const override;
  /// "mcap" or "sqlite3" (rosbag2's storage identifiers), and the storage files read.
  const std::string& storage() const { return storage_; }
  const std::vector<std::string>& files() const { return files_; }
  /// True for a folder holding a rosbag2 metadata.yaml, a file starting with the MCAP magic, and
  /// a .mcap or .db3 file.
  static bool Detect(const std::string& path);

 private:
  struct Reader;
  std::string storage_;
  std::vector<std::string> files_;
  std::unique_ptr<Reader> reader_;
};

/// Decodes an encoded image held in memory as read_image_file decodes a file (the same PNG
/// and JPEG checks first); `what` names the source in errors.
cv::Mat decode_image_bytes(const std::vector<std::uint8_t>& bytes, const std::string& what,
                           int imread_flags = 1 /*cv::IMREAD_COLOR*/);

/// What a map build does with a frame whose image is missing or cannot be decoded.
enum class UnreadableFrames {
  Fail,  ///< stop with an IoError naming the file (the default)
  Skip   ///< leave the frame out (ReadableFrames) and report it in the build's stats
};

/// One frame a ReadableFrames view left out.
struct SkippedFrame {
  std::size_t index = 0;  ///< its index in the base sequence
  std::string path;       ///< its image file ("" for a video frame)
  std::string error;      ///< why it could not be read
};

/// The frames of a sequence whose image can be read, in order, as a sequence of their own:
/// frame i of the view is the i-th readable frame (Frame::index = i; path, time stamp and
/// pose are kept). Construction decodes every image once (in parallel) to find out;
/// skipped() lists the others. An image that becomes unreadable later still throws from
/// load_image. The base sequence must outlive the view.
class ReadableFrames : public Sequence {
 public:
  explicit ReadableFrames(const Sequence& base);
  std::string kind() const override { return base_.kind(); }
  const std::string& path() const override { return base_.path(); }
  std::size_t size() const override { return kept_.size(); }
  const Frame& frame(std::size_t i) const override;
  std::optional<CameraIntrinsics> intrinsics() const override { return base_.intrinsics(); }
  cv::Mat load_image(std::size_t i, int imread_flags = 1) const override;

  const std::vector<SkippedFrame>& skipped() const { return skipped_; }
  /// Index in the base sequence of the view's frame i.
  std::size_t base_index(std::size_t i) const;

 private:
  const Sequence& base_;
  std::vector<std::size_t> kept_;
  std::vector<Frame> frames_;
  std::vector<SkippedFrame> skipped_;
};

/// Reads an image file as cv::imread does (cv::IMREAD_* flags), refusing with an IoError
/// naming the file what would decode wrongly, noisily or into a huge buffer: a missing or
/// unreadable file; a PNG whose chunk structure or CRCs are broken (truncated or corrupt; libpng
/// would print its own error); a JPEG without its end-of-image marker (truncated: libjpeg would
/// fill the rest grey and print a warning); a PNG or JPEG header declaring more than
/// kMaxImageSide / kMaxImagePixels (check_image's limits). Other formats are only decoded.
/// The sequence readers and the CLI read images through it.
cv::Mat read_image_file(const std::string& path, int imread_flags = 1 /*cv::IMREAD_COLOR*/);

/// The image files (png, jpg, jpeg, pgm, ppm, bmp, tif, tiff; any case) of a folder, sorted by
/// path. Throws IoError when the folder cannot be listed.
std::vector<std::string> list_image_files(const std::string& dir);

/// Reads a poses.txt (12 numbers a line). Throws IoError naming file and line.
std::vector<Pose> read_poses_file(const std::string& file);
/// Writes poses.txt atomically.
void write_poses_file(const std::string& file, const std::vector<Pose>& poses);

}  // namespace changedet
