// Shared by the ROS 1 and ROS 2 bag readers (bag_common.hpp, docs/bags.md).
#include "bag_common.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <sstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/core/check.hpp"
#include "changedet/core/serialize.hpp"

namespace changedet::bag {

FileReader::FileReader(const std::string& file, std::string format)
    : file_(file), format_(std::move(format)), in_(file, std::ios::binary) {
  CHANGEDET_IO_CHECK(in_, file << ": cannot open the " << format_);
  std::error_code ec;
  size_ = std::filesystem::file_size(file, ec);
  CHANGEDET_IO_CHECK(!ec, file << ": cannot read the " << format_ << "'s size: " << ec.message());
}

void FileReader::read(std::uint64_t pos, void* out, std::uint64_t n, const char* what) {
  CHANGEDET_IO_CHECK(pos <= size_ && n <= size_ - pos, file_ << ": truncated " << format_ << " (" << what << " at byte "
                                                               << pos << " runs past the end, " << size_ << " bytes)");
  in_.clear();
  in_.seekg(static_cast<std::streamoff>(pos));
  CHANGEDET_IO_CHECK(in_.read(static_cast<char*>(out), static_cast<std::streamsize>(n)),
                     file_ << ": cannot read " << what << " at byte " << pos);
}

std::uint32_t FileReader::u32(std::uint64_t pos, const char* what) {
  std::uint8_t b[4];
  read(pos, b, 4, what);
  return std::uint32_t(b[0]) | (std::uint32_t(b[1]) << 8) | (std::uint32_t(b[2]) << 16) | (std::uint32_t(b[3]) << 24);
}

Kind kind_of(const std::string& type) {
  static const std::map<std::string, Kind> kinds = {
      {"sensor_msgs/Image", Kind::Image},           {"sensor_msgs/msg/Image", Kind::Image},
      {"sensor_msgs/CompressedImage", Kind::CompressedImage}, {"sensor_msgs/msg/CompressedImage", Kind::CompressedImage},
      {"sensor_msgs/CameraInfo", Kind::CameraInfo}, {"sensor_msgs/msg/CameraInfo", Kind::CameraInfo},
      {"nav_msgs/Odometry", Kind::Odometry},        {"nav_msgs/msg/Odometry", Kind::Odometry},
      {"geometry_msgs/PoseStamped", Kind::PoseStamped}, {"geometry_msgs/msg/PoseStamped", Kind::PoseStamped}};
  const auto it = kinds.find(type);
  return it == kinds.end() ? Kind::Other : it->second;
}

namespace {

bool is_image(Kind k) { return k == Kind::Image || k == Kind::CompressedImage; }
bool is_pose(Kind k) { return k == Kind::Odometry || k == Kind::PoseStamped; }
bool any_kind(Kind) { return true; }

std::string describe(const Topics& topics, bool (*keep)(Kind)) {
  std::ostringstream os;
  bool first = true;
  for (const auto& [name, t] : topics) {
    if (!keep(kind_of(t.type))) continue;
    os << (first ? "" : ", ") << name << " (" << t.type << ", " << t.messages << " messages)";
    first = false;
  }
  return first ? std::string("none") : os.str();
}

std::string seconds(double t) {
  std::ostringstream os;
  os.precision(15);
  os << t;
  return os.str();
}

// Converts a decoded 8-bit image of 1, 3 (BGR) or 4 (BGRA) channels to what the imread flags
// ask for, as cv::imdecode would.
cv::Mat apply_flags(cv::Mat m, int flags) {
  if (flags == cv::IMREAD_UNCHANGED) return m;
  cv::Mat out;
  if (flags & cv::IMREAD_COLOR) {
    if (m.channels() == 3) return m;
    cv::cvtColor(m, out, m.channels() == 1 ? cv::COLOR_GRAY2BGR : cv::COLOR_BGRA2BGR);
  } else {
    if (m.channels() == 1) return m;
    cv::cvtColor(m, out, m.channels() == 3 ? cv::COLOR_BGR2GRAY : cv::COLOR_BGRA2GRAY);
  }
  return out;
}

}  // namespace

std::string choose_image_topic(const std::string& file, const Topics& topics, const std::string& requested) {
  const std::string choose = "pick one with --topic (Python: topic=, C++: SequenceOptions::topic)";
  if (requested.empty()) {
    std::vector<std::string> images;
    for (const auto& [name, t] : topics)
      if (is_image(kind_of(t.type))) images.push_back(name);
    CHANGEDET_IO_CHECK(!images.empty(), file << ": no image topic (sensor_msgs/Image or sensor_msgs/CompressedImage); "
                                             << "the bag's topics: " << describe(topics, any_kind));
    CHANGEDET_IO_CHECK(images.size() == 1, file << ": " << images.size() << " image topics, " << choose << ": "
                                                << describe(topics, is_image));
    return images[0];
  }
  const auto it = topics.find(requested);
  CHANGEDET_IO_CHECK(it != topics.end() && is_image(kind_of(it->second.type)),
                     file << ": " << requested
                          << (it == topics.end() ? " is not a topic of the bag" : " is not an image topic")
                          << "; image topics: " << describe(topics, is_image));
  return requested;
}

std::string choose_camera_info_topic(const std::string& file, const Topics& topics, const std::string& requested,
                                     const std::string& image_topic) {
  std::string info = requested;
  if (info.empty()) {
    std::string ns = image_topic;
    const auto strip = [&] {
      const auto slash = ns.rfind('/');
      ns = slash == std::string::npos ? std::string() : ns.substr(0, slash);
    };
    if (ns.size() > 11 && ns.compare(ns.size() - 11, 11, "/compressed") == 0) strip();
    strip();
    info = ns + "/camera_info";
  }
  const auto it = topics.find(info);
  if (it != topics.end() && kind_of(it->second.type) == Kind::CameraInfo) return info;
  CHANGEDET_IO_CHECK(requested.empty(), file << ": " << info << " is not a sensor_msgs/CameraInfo topic "
                                             << "of the bag; its topics: " << describe(topics, any_kind));
  return "";
}

std::string choose_pose_topic(const std::string& file, const Topics& topics, const std::string& requested) {
  if (requested == "none") return "";
  if (requested.empty()) {
    std::vector<std::string> poses;
    for (const auto& [name, t] : topics)
      if (is_pose(kind_of(t.type))) poses.push_back(name);
    if (poses.empty()) return "";
    CHANGEDET_IO_CHECK(poses.size() == 1, file << ": " << poses.size() << " pose topics, pick one with --pose-topic "
                                               << "(Python: pose_topic=; \"none\" reads no poses): "
                                               << describe(topics, is_pose));
    return poses[0];
  }
  const auto it = topics.find(requested);
  CHANGEDET_IO_CHECK(it != topics.end() && is_pose(kind_of(it->second.type)),
                     file << ": " << requested << " is not a nav_msgs/Odometry or geometry_msgs/PoseStamped "
                          << "topic of the bag; pose topics: " << describe(topics, is_pose));
  return requested;
}

PoseSample pose_sample(double t, const double (&v)[7], const std::string& what) {
  for (double x : v) CHANGEDET_IO_CHECK(std::isfinite(x), what << ": non-finite pose");
  PoseSample s;
  s.t = t;
  s.p = Eigen::Vector3d(v[0], v[1], v[2]);
  s.q = Eigen::Quaterniond(v[6], v[3], v[4], v[5]);  // x y z w in the message
  const double n = s.q.norm();
  CHANGEDET_IO_CHECK(std::abs(n - 1) < 1e-3, what << ": orientation quaternion of norm " << n << ", not a rotation");
  s.q.normalize();
  return s;
}

void interpolate_poses(std::vector<PoseSample> samples, std::vector<Frame>& frames) {
  std::stable_sort(samples.begin(), samples.end(), [](const PoseSample& a, const PoseSample& b) { return a.t < b.t; });
  if (samples.empty()) return;
  for (Frame& f : frames) {
    const double t = f.timestamp;
    if (t < samples.front().t || t > samples.back().t) continue;
    auto hi = std::lower_bound(samples.begin(), samples.end(), t, [](const PoseSample& s, double x) { return s.t < x; });
    if (hi->t == t) {  // a pose at the image's own stamp: exactly it
      f.pose = Pose(hi->q.toRotationMatrix(), hi->p);
      continue;
    }
    const auto lo = hi - 1;
    const double a = (t - lo->t) / (hi->t - lo->t);
    const Eigen::Vector3d p = (1 - a) * lo->p + a * hi->p;
    f.pose = Pose(lo->q.slerp(a, hi->q).toRotationMatrix(), p);
  }
}

FrameOrder order_frames(const std::vector<double>& stamps, const std::vector<double>& record_times,
                        const std::string& what_prefix, std::vector<Frame>& frames) {
  FrameOrder out;
  // A publisher that never sets header stamps: the bag's record times instead.
  out.use_record_time = std::all_of(stamps.begin(), stamps.end(), [](double t) { return t == 0; });
  const std::vector<double>& time = out.use_record_time ? record_times : stamps;
  out.order.resize(time.size());
  for (std::size_t k = 0; k < time.size(); ++k) out.order[k] = k;
  std::stable_sort(out.order.begin(), out.order.end(), [&](std::size_t a, std::size_t b) { return time[a] < time[b]; });
  frames.clear();
  for (std::size_t i = 0; i < out.order.size(); ++i) {
    Frame f;
    f.index = static_cast<int>(i);
    f.timestamp = time[out.order[i]];
    out.what.push_back(what_prefix + std::to_string(out.order[i]) + " (t = " + seconds(f.timestamp) + " s)");
    frames.push_back(std::move(f));
  }
  return out;
}

std::optional<CameraIntrinsics> intrinsics_from_k(const double (&K)[9], std::uint32_t w, std::uint32_t h,
                                                  const std::string& what) {
  if (K[0] == 0 && K[4] == 0) return std::nullopt;  // an uncalibrated camera (all zeros)
  CameraIntrinsics k(K[0], K[4], K[2], K[5], static_cast<int>(std::min<std::uint32_t>(w, 1u << 30)),
                     static_cast<int>(std::min<std::uint32_t>(h, 1u << 30)));
  try {
    k.check();
  } catch (const std::invalid_argument& e) {
    throw IoError(what + ": " + e.what());
  }
  return k;
}

cv::Mat decode_raw_image(const RawImage& image, const std::string& what, int flags) {
  const std::uint32_t height = image.height, width = image.width, step = image.step;
  const std::string& enc = image.encoding;
  const bool big_endian = image.big_endian;
  const std::size_t n = image.size;
  const std::uint8_t* data = image.data;
  CHANGEDET_IO_CHECK(width >= 1 && height >= 1 && width <= std::uint32_t(kMaxImageSide) &&
                         height <= std::uint32_t(kMaxImageSide) &&
                         std::uint64_t(width) * height <= std::uint64_t(kMaxImagePixels),
                     what << ": a " << width << "x" << height << " image (1.." << kMaxImageSide << " pixels a side, at most "
                          << kMaxImagePixels << " in all)");
  struct Layout {
    int type;
    int code;  // cvtColor code to BGR(A)/grey, -1 none
  };
  static const std::map<std::string, Layout> layouts = {
      {"mono8", {CV_8UC1, -1}},  {"8UC1", {CV_8UC1, -1}},   {"bgr8", {CV_8UC3, -1}},
      {"8UC3", {CV_8UC3, -1}},   {"rgb8", {CV_8UC3, cv::COLOR_RGB2BGR}},
      {"bgra8", {CV_8UC4, -1}},  {"rgba8", {CV_8UC4, cv::COLOR_RGBA2BGRA}},
      {"mono16", {CV_16UC1, -1}}, {"16UC1", {CV_16UC1, -1}},
      // ROS names a Bayer pattern by its first two rows, OpenCV by the second row's second
      // and third pixels: rggb = OpenCV's BG.
      {"bayer_rggb8", {CV_8UC1, cv::COLOR_BayerBG2BGR}}, {"bayer_bggr8", {CV_8UC1, cv::COLOR_BayerRG2BGR}},
      {"bayer_gbrg8", {CV_8UC1, cv::COLOR_BayerGR2BGR}}, {"bayer_grbg8", {CV_8UC1, cv::COLOR_BayerGB2BGR}},
      {"uyvy", {CV_8UC2, cv::COLOR_YUV2BGR_UYVY}}, {"yuv422", {CV_8UC2, cv::COLOR_YUV2BGR_UYVY}},
      {"yuyv", {CV_8UC2, cv::COLOR_YUV2BGR_YUYV}}, {"yuv422_yuy2", {CV_8UC2, cv::COLOR_YUV2BGR_YUYV}}};
  const auto it = layouts.find(enc);
  if (it == layouts.end()) {
    std::string names;
    for (const auto& [k, v] : layouts) names += (names.empty() ? "" : ", ") + k;
    throw IoError(what + ": unsupported image encoding '" + enc + "' (read: " + names + ")");
  }
  const Layout lay = it->second;
  const std::uint64_t row = std::uint64_t(width) * CV_ELEM_SIZE(lay.type);
  CHANGEDET_IO_CHECK(step >= row, what << ": step " << step << " is less than a " << enc << " row of " << width
                                       << " pixels (" << row << " bytes)");
  CHANGEDET_IO_CHECK(std::uint64_t(step) * height <= n, what << ": " << n << " data bytes for " << height
                                                             << " rows of step " << step);
  CHANGEDET_IO_CHECK(CV_MAT_CN(lay.type) != 2 || width % 2 == 0, what << ": a " << enc << " image of odd width " << width);
  const cv::Mat view(static_cast<int>(height), static_cast<int>(width), lay.type, const_cast<std::uint8_t*>(data), step);
  cv::Mat img;
  if (CV_MAT_DEPTH(lay.type) == CV_16U) {
    cv::Mat w = view.clone();
    const bool host_big = !ByteWriter::host_is_little_endian();
    if (big_endian != host_big) {
      for (int y = 0; y < w.rows; ++y) {
        auto* p = w.ptr<std::uint16_t>(y);
        for (int x = 0; x < w.cols; ++x) p[x] = static_cast<std::uint16_t>((p[x] >> 8) | (p[x] << 8));
      }
    }
    // As OpenCV reads a 16-bit PNG into 8 bits: the high byte.
    img.create(w.size(), CV_8UC1);
    for (int y = 0; y < w.rows; ++y) {
      const auto* s = w.ptr<std::uint16_t>(y);
      auto* d = img.ptr<std::uint8_t>(y);
      for (int x = 0; x < w.cols; ++x) d[x] = static_cast<std::uint8_t>(s[x] >> 8);
    }
  } else if (lay.code >= 0) {
    cv::cvtColor(view, img, lay.code);
  } else {
    img = view.clone();
  }
  return apply_flags(img, flags);
}


}  // namespace changedet::bag

namespace changedet {

const Frame& RosBagSequence::frame(std::size_t i) const {
  CHANGEDET_CHECK(i < frames_.size(), path_ << ": frame index " << i << " out of range (size " << frames_.size() << ")");
  return frames_[i];
}

}  // namespace changedet
