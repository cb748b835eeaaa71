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

/// An ordered sequence of frames with lazily loaded images.
class Sequence {
 public:
  virtual ~Sequence() = default;

  /// Opens a sequence folder (INTERFACES.md), a KITTI odometry folder, a Malaga Urban
  /// extract or a video file, chosen by what `path` holds. Throws IoError when none fits.
  static std::unique_ptr<Sequence> Open(const std::string& path);

  /// "folder", "kitti", "malaga" or "video".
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

/// Reads a poses.txt (12 numbers a line). Throws IoError naming file and line.
std::vector<Pose> read_poses_file(const std::string& file);
/// Writes poses.txt atomically.
void write_poses_file(const std::string& file, const std::vector<Pose>& poses);

}  // namespace changedet
