#include "changedet/core/sequence.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <regex>
#include <sstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/videoio.hpp>

#include "changedet/core/check.hpp"
#include "changedet/core/map_file.hpp"

namespace fs = std::filesystem;

namespace changedet {
namespace {

bool is_image_file(const fs::path& p) {
  std::string e = p.extension().string();
  std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return std::tolower(c); });
  return e == ".png" || e == ".jpg" || e == ".jpeg" || e == ".pgm" || e == ".ppm" || e == ".bmp" ||
         e == ".tif" || e == ".tiff";
}

}  // namespace

std::vector<std::string> list_image_files(const std::string& dir) {
  std::vector<std::string> out;
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (it->is_regular_file(ec) && is_image_file(it->path())) out.push_back(it->path().string());
  }
  CHANGEDET_IO_CHECK(!ec, dir << ": cannot list folder: " << ec.message());
  std::sort(out.begin(), out.end());
  return out;
}

namespace {

// Parses all whitespace-separated numbers of a line; false when a token is not a number.
bool parse_numbers(const std::string& line, std::vector<double>& out) {
  out.clear();
  std::istringstream is(line);
  std::string tok;
  while (is >> tok) {
    char* end = nullptr;
    const double v = std::strtod(tok.c_str(), &end);
    if (end == tok.c_str() || *end != '\0') return false;
    out.push_back(v);
  }
  return true;
}

// Calls fn(lineno, numbers) for every line of a text file of numbers, skipping blank lines and
// lines starting with `comment` (0: none). A line with a token that is not a number is an
// IoError "file:line: <expected>"; fn checks the count and values with the same message.
template <typename Fn>
void for_each_number_line(const std::string& file, const char* what, char comment, const char* expected, Fn&& fn) {
  std::ifstream in(file);
  CHANGEDET_IO_CHECK(in, file << ": cannot open " << what);
  std::string line;
  std::vector<double> v;
  int lineno = 0;
  while (std::getline(in, line)) {
    ++lineno;
    if (line.find_first_not_of(" \t\r") == std::string::npos || (comment && line[0] == comment)) continue;
    CHANGEDET_IO_CHECK(parse_numbers(line, v), file << ":" << lineno << ": " << expected);
    fn(lineno, v);
  }
}

std::uint32_t be32(const std::uint8_t* p) {
  return (std::uint32_t(p[0]) << 24) | (std::uint32_t(p[1]) << 16) | (std::uint32_t(p[2]) << 8) | p[3];
}

void check_declared_size(const std::string& file, std::uint64_t w, std::uint64_t h) {
  CHANGEDET_IO_CHECK(w >= 1 && h >= 1, file << ": the header declares an empty " << w << "x" << h << " image");
  CHANGEDET_IO_CHECK(w <= std::uint64_t(kMaxImageSide) && h <= std::uint64_t(kMaxImageSide) &&
                         w * h <= std::uint64_t(kMaxImagePixels),
                     file << ": the header declares a " << w << "x" << h << " image, beyond the limit of "
                          << kMaxImageSide << " pixels per side and " << kMaxImagePixels << " pixels in all");
}

// PNG: signature, then chunks (u32 length, 4-byte type, data, CRC-32 of type + data) up to IEND.
void check_png(const std::string& file, const std::vector<std::uint8_t>& b) {
  std::size_t pos = 8;
  bool ihdr = false;
  while (true) {
    CHANGEDET_IO_CHECK(pos + 12 <= b.size(), file << ": truncated PNG (no IEND chunk after " << pos << " bytes)");
    const std::uint32_t len = be32(&b[pos]);
    CHANGEDET_IO_CHECK(len <= b.size() - pos - 12, file << ": truncated or corrupt PNG (a " << len
                                                        << "-byte chunk at byte " << pos << " runs past the end)");
    const std::uint8_t* type = &b[pos + 4];
    CHANGEDET_IO_CHECK(crc32(type, 4 + len) == be32(&b[pos + 8 + len]),
                       file << ": corrupt PNG (CRC mismatch in chunk '" << std::string(type, type + 4) << "' at byte "
                            << pos << ")");
    const std::string name(type, type + 4);
    if (!ihdr) {
      CHANGEDET_IO_CHECK(name == "IHDR" && len >= 8, file << ": corrupt PNG (first chunk is not IHDR)");
      check_declared_size(file, be32(&b[pos + 8]), be32(&b[pos + 12]));
      ihdr = true;
    }
    if (name == "IEND") return;
    pos += 12 + len;
  }
}

// JPEG: SOI; the frame header (SOFn) gives the size; the file must end with EOI (FF D9),
// allowing padding after it.
void check_jpeg(const std::string& file, const std::vector<std::uint8_t>& b) {
  std::size_t pos = 2;
  bool sized = false;
  while (!sized && pos + 4 <= b.size()) {
    if (b[pos] != 0xFF) break;  // entropy-coded data or garbage: stop walking
    const std::uint8_t marker = b[pos + 1];
    if (marker == 0xFF) {
      ++pos;  // fill byte
      continue;
    }
    if (marker == 0xD8 || marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) {
      pos += 2;
      continue;
    }
    const std::size_t len = (std::size_t(b[pos + 2]) << 8) | b[pos + 3];
    const bool sof = marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (sof && len >= 7 && pos + 9 <= b.size()) {
      check_declared_size(file, (std::uint64_t(b[pos + 7]) << 8) | b[pos + 8], (std::uint64_t(b[pos + 5]) << 8) | b[pos + 6]);
      sized = true;
    }
    if (marker == 0xDA) break;  // start of scan: the header is over
    pos += 2 + len;
  }
  std::size_t end = b.size();
  const std::size_t floor = end > 4096 ? end - 4096 : 0;
  while (end > floor && end >= 2 && !(b[end - 2] == 0xFF && b[end - 1] == 0xD9)) --end;
  CHANGEDET_IO_CHECK(end >= 4 && b[end - 2] == 0xFF && b[end - 1] == 0xD9,
                     file << ": truncated JPEG (no end-of-image marker)");
}

const Frame& frame_at(const std::vector<Frame>& frames, std::size_t i, const std::string& where) {
  CHANGEDET_CHECK(i < frames.size(), where << ": frame index " << i << " out of range (size "
                                           << frames.size() << ")");
  return frames[i];
}

// calib.txt: either "fx fy cx cy" on one line, or KITTI P0 (12 numbers, with or
// without a "P0:" prefix).
std::optional<CameraIntrinsics> read_calib(const std::string& file) {
  std::ifstream in(file);
  if (!in) return std::nullopt;
  std::string line;
  std::vector<double> v;
  int lineno = 0;
  while (std::getline(in, line)) {
    ++lineno;
    std::string body = line;
    const auto colon = line.find(':');
    if (colon != std::string::npos) {
      const std::string key = line.substr(0, colon);
      if (key != "P0") continue;  // other KITTI lines (P1.., Tr) do not concern the left camera
      body = line.substr(colon + 1);
    }
    if (body.find_first_not_of(" \t\r") == std::string::npos) continue;
    CHANGEDET_IO_CHECK(parse_numbers(body, v), file << ":" << lineno << ": not a list of numbers");
    CameraIntrinsics k;
    if (v.size() == 4) {
      k = CameraIntrinsics(v[0], v[1], v[2], v[3]);
    } else if (v.size() == 12) {
      k = CameraIntrinsics(v[0], v[5], v[2], v[6]);
    } else {
      throw IoError(file + ":" + std::to_string(lineno) + ": expected 4 numbers (fx fy cx cy) or 12 (P0), got " +
                    std::to_string(v.size()));
    }
    try {
      k.check();
    } catch (const std::invalid_argument& e) {
      throw IoError(file + ":" + std::to_string(lineno) + ": " + e.what());
    }
    return k;
  }
  throw IoError(file + ": no intrinsics found");
}

void attach_poses(std::vector<Frame>& frames, const std::string& poses_file) {
  std::error_code ec;
  if (!fs::exists(poses_file, ec)) return;
  const std::vector<Pose> poses = read_poses_file(poses_file);
  CHANGEDET_IO_CHECK(poses.size() == frames.size(), poses_file << ": " << poses.size()
                                                               << " poses for " << frames.size()
                                                               << " images");
  for (std::size_t i = 0; i < frames.size(); ++i) frames[i].pose = poses[i];
}

std::optional<CameraIntrinsics> with_image_size(std::optional<CameraIntrinsics> k,
                                                const std::vector<Frame>& frames) {
  if (!k || frames.empty() || frames[0].image_path.empty()) return k;
  // Read only the header-level size of the first image; cheap and tells users the size.
  try {
    const cv::Mat first = read_image_file(frames[0].image_path, cv::IMREAD_UNCHANGED);
    k->width = first.cols;
    k->height = first.rows;
  } catch (const IoError&) {
    // An unreadable first image is reported when it is loaded (or skipped).
  }
  return k;
}

}  // namespace

// ---------------------------------------------------------------------------------------

cv::Mat read_image_file(const std::string& file, int flags) {
  std::error_code ec;
  CHANGEDET_IO_CHECK(fs::is_regular_file(file, ec), file << ": image file is missing");
  std::vector<std::uint8_t> bytes;
  {
    std::ifstream in(file, std::ios::binary);
    CHANGEDET_IO_CHECK(in, file << ": cannot open image file");
    in.seekg(0, std::ios::end);
    const std::streamoff n = in.tellg();
    CHANGEDET_IO_CHECK(n > 0, file << ": empty image file");
    in.seekg(0);
    bytes.resize(static_cast<std::size_t>(n));
    CHANGEDET_IO_CHECK(in.read(reinterpret_cast<char*>(bytes.data()), n), file << ": cannot read image file");
  }
  return decode_image_bytes(bytes, file, flags);
}

cv::Mat decode_image_bytes(const std::vector<std::uint8_t>& bytes, const std::string& what, int flags) {
  CHANGEDET_IO_CHECK(!bytes.empty(), what << ": empty image data");
  static const std::uint8_t png_sig[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  if (bytes.size() >= 8 && std::equal(png_sig, png_sig + 8, bytes.begin())) check_png(what, bytes);
  else if (bytes.size() >= 3 && bytes[0] == 0xFF && bytes[1] == 0xD8 && bytes[2] == 0xFF) check_jpeg(what, bytes);
  cv::Mat m;
  try {
    m = cv::imdecode(bytes, flags);
  } catch (const cv::Exception& e) {
    throw IoError(what + ": cannot decode image: " + e.what());
  }
  CHANGEDET_IO_CHECK(!m.empty(), what << ": cannot decode image");
  return m;
}

std::vector<Pose> read_poses_file(const std::string& file) {
  std::vector<Pose> poses;
  const char* expected = "expected 12 numbers (row-major 3x4 pose)";
  for_each_number_line(file, "poses file", 0, expected, [&](int lineno, const std::vector<double>& v) {
    CHANGEDET_IO_CHECK(v.size() == 12, file << ":" << lineno << ": " << expected);
    std::array<double, 12> a{};
    std::copy(v.begin(), v.end(), a.begin());
    for (double x : a) CHANGEDET_IO_CHECK(std::isfinite(x), file << ":" << lineno << ": non-finite number");
    poses.push_back(Pose::from_row_major(a));
  });
  return poses;
}

void write_poses_file(const std::string& file, const std::vector<Pose>& poses) {
  std::ostringstream os;
  os.precision(12);
  for (const Pose& p : poses) {
    const auto a = p.to_row_major();
    for (int i = 0; i < 12; ++i) os << (i ? " " : "") << a[i];
    os << "\n";
  }
  const std::string s = os.str();
  write_file_atomically(file, s.data(), s.size());
}

bool Sequence::has_poses() const {
  if (empty()) return false;
  for (std::size_t i = 0; i < size(); ++i)
    if (!frame(i).pose) return false;
  return true;
}

double Sequence::path_length() const {
  double len = 0;
  for (std::size_t i = 1; i < size(); ++i) {
    const auto& a = frame(i - 1).pose;
    const auto& b = frame(i).pose;
    if (a && b) len += (b->center() - a->center()).norm();
  }
  return len;
}

std::unique_ptr<Sequence> Sequence::Open(const std::string& path, const SequenceOptions& options) {
  std::error_code ec;
  CHANGEDET_IO_CHECK(fs::exists(path, ec), path << ": no such file or folder");
  if (!fs::is_directory(path, ec) && BagSequence::Detect(path)) return std::make_unique<BagSequence>(path, options);
  if (Ros2BagSequence::Detect(path)) return std::make_unique<Ros2BagSequence>(path, options);
  CHANGEDET_CHECK(options.topic.empty() && options.pose_topic.empty() && options.camera_info_topic.empty(),
                  path << ": topics are for ROS bags; this is not one (a "
                       << (fs::is_directory(path, ec) ? "folder without a rosbag2 metadata.yaml"
                                                      : "file without the #ROSBAG header or MCAP magic")
                       << ")");
  if (fs::is_directory(path, ec)) {
    if (SequenceFolder::Detect(path)) return std::make_unique<SequenceFolder>(path);
    if (KittiSequence::Detect(path)) return std::make_unique<KittiSequence>(path);
    if (MalagaSequence::Detect(path)) return std::make_unique<MalagaSequence>(path);
    throw IoError(path + ": not a sequence folder (no images/, image_0/, image_l/ or Malaga images)");
  }
  return std::make_unique<VideoSequence>(path);
}

// ---------------------------------------------------------------------------------------
// Image files

const Frame& ImageFileSequence::frame(std::size_t i) const { return frame_at(frames_, i, dir_); }

cv::Mat ImageFileSequence::load_image(std::size_t i, int flags) const {
  return read_image_file(frame(i).image_path, flags);
}

// ---------------------------------------------------------------------------------------
// Sequence folder

bool SequenceFolder::Detect(const std::string& dir) {
  std::error_code ec;
  return fs::is_directory(fs::path(dir) / "images", ec);
}

SequenceFolder::SequenceFolder(const std::string& dir) : ImageFileSequence(dir) {
  const fs::path root(dir);
  std::error_code ec;
  CHANGEDET_IO_CHECK(fs::is_directory(root / "images", ec), dir << ": no images/ folder");
  const auto files = list_image_files((root / "images").string());
  for (std::size_t i = 0; i < files.size(); ++i) {
    Frame f;
    f.index = static_cast<int>(i);
    f.timestamp = static_cast<double>(i);
    f.image_path = files[i];
    frames_.push_back(std::move(f));
  }
  attach_poses(frames_, (root / "poses.txt").string());
  intrinsics_ = with_image_size(read_calib((root / "calib.txt").string()), frames_);
}


// ---------------------------------------------------------------------------------------
// KITTI

bool KittiSequence::Detect(const std::string& dir) {
  std::error_code ec;
  const fs::path r(dir);
  return fs::is_directory(r / "image_0", ec) || fs::is_directory(r / "image_l", ec);
}

KittiSequence::KittiSequence(const std::string& dir) : ImageFileSequence(dir) {
  const fs::path root(dir);
  std::error_code ec;
  fs::path images = root / "image_0";
  if (!fs::is_directory(images, ec)) images = root / "image_l";
  CHANGEDET_IO_CHECK(fs::is_directory(images, ec), dir << ": no image_0/ or image_l/ folder");
  const auto files = list_image_files(images.string());
  // times.txt (optional): one time stamp in seconds a line, one line an image. It used to be
  // read with `>>`, which stopped silently at the first bad line, and any count mismatch fell
  // back to frame numbers: a wrong time base nobody was told about.
  std::vector<double> times;
  const std::string times_file = (root / "times.txt").string();
  if (fs::exists(times_file, ec)) {
    const char* expected = "expected one finite time stamp (seconds)";
    for_each_number_line(times_file, "time stamps file", 0, expected, [&](int lineno, const std::vector<double>& v) {
      CHANGEDET_IO_CHECK(v.size() == 1 && std::isfinite(v[0]), times_file << ":" << lineno << ": " << expected);
      times.push_back(v[0]);
    });
    CHANGEDET_IO_CHECK(times.size() == files.size(),
                       times_file << ": " << times.size() << " time stamps for " << files.size() << " images");
  }
  for (std::size_t i = 0; i < files.size(); ++i) {
    Frame f;
    f.index = static_cast<int>(i);
    f.timestamp = times.empty() ? static_cast<double>(i) : times[i];
    f.image_path = files[i];
    frames_.push_back(std::move(f));
  }
  attach_poses(frames_, (root / "poses.txt").string());
  intrinsics_ = with_image_size(read_calib((root / "calib.txt").string()), frames_);
}


// ---------------------------------------------------------------------------------------
// Malaga Urban

namespace {

const std::regex& malaga_name() {
  static const std::regex re(R"(img_CAMERA1_([0-9]+(\.[0-9]+)?)_left\.jpg)");
  return re;
}

fs::path malaga_image_dir(const fs::path& root) {
  std::error_code ec;
  for (fs::directory_iterator it(root, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string n = it->path().filename().string();
    if (it->is_directory(ec) && n.size() > 7 && n.compare(n.size() - 7, 7, "_Images") == 0) return it->path();
  }
  return root;
}

std::vector<std::pair<double, std::string>> malaga_images(const fs::path& root) {
  std::vector<std::pair<double, std::string>> out;
  const fs::path dir = malaga_image_dir(root);
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    std::smatch m;
    const std::string n = it->path().filename().string();
    if (std::regex_match(n, m, malaga_name())) out.emplace_back(std::stod(m[1].str()), it->path().string());
  }
  std::sort(out.begin(), out.end());
  return out;
}

}  // namespace

bool MalagaSequence::Detect(const std::string& dir) { return !malaga_images(dir).empty(); }

MalagaSequence::MalagaSequence(const std::string& dir) : ImageFileSequence(dir) {
  const auto images = malaga_images(dir);
  CHANGEDET_IO_CHECK(!images.empty(), dir << ": no img_CAMERA1_<time>_left.jpg images");
  for (std::size_t i = 0; i < images.size(); ++i) {
    Frame f;
    f.index = static_cast<int>(i);
    f.timestamp = images[i].first;
    f.image_path = images[i].second;
    frames_.push_back(std::move(f));
  }
  // The rectified 1024x768 left camera of the Malaga Urban dataset.
  intrinsics_ = CameraIntrinsics(795.11588, 795.11588, 517.12973, 395.59665, 1024, 768);

  // GPS file: "% Time Lat Lon Alt fix #sats speed dir LocalX LocalY LocalZ ..." (comment lines '%').
  fs::path gps;
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string n = it->path().filename().string();
    if (n.size() > 8 && n.compare(n.size() - 8, 8, "_GPS.txt") == 0) gps = it->path();
  }
  if (gps.empty()) return;
  std::vector<std::pair<double, Eigen::Vector3d>> fixes;
  const char* expected = "expected at least 11 numbers";
  for_each_number_line(gps.string(), "GPS file", '%', expected, [&](int lineno, const std::vector<double>& v) {
    CHANGEDET_IO_CHECK(v.size() >= 11, gps.string() << ":" << lineno << ": " << expected);
    // strtod takes "inf", "nan" and overflows to HUGE_VAL; a huge finite value overflows in
    // the interpolation below (fuzz_sequence finding: "-0.0001e308000" made a non-finite pose).
    for (const std::size_t k : {std::size_t(0), std::size_t(8), std::size_t(9), std::size_t(10)}) {
      CHANGEDET_IO_CHECK(std::isfinite(v[k]) && std::abs(v[k]) <= 1e15,
                         gps.string() << ":" << lineno << ": field " << k + 1 << " (time or local position) is "
                                      << v[k] << ", not a finite number within +-1e15");
    }
    // Local X (east), Y (north), Z (up) -> camera-style world: x right(east), y down, z forward(north).
    fixes.emplace_back(v[0], Eigen::Vector3d(v[8], -v[10], v[9]));
  });
  if (fixes.size() < 2) return;
  std::sort(fixes.begin(), fixes.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  const auto position_at = [&](double t) {
    if (t <= fixes.front().first) return fixes.front().second;
    if (t >= fixes.back().first) return fixes.back().second;
    const auto hi = std::lower_bound(fixes.begin(), fixes.end(), t,
                                     [](const auto& f, double x) { return f.first < x; });
    const auto lo = hi - 1;
    const double a = (t - lo->first) / std::max(1e-9, hi->first - lo->first);
    return Eigen::Vector3d((1 - a) * lo->second + a * hi->second);
  };
  std::vector<Eigen::Vector3d> pos;
  for (const auto& f : frames_) pos.push_back(position_at(f.timestamp));
  double heading = 0;
  for (std::size_t i = 0; i < frames_.size(); ++i) {
    // Heading from the local direction of travel; kept from the last move when standing still.
    const std::size_t a = i == 0 ? 0 : i - 1, b = std::min(i + 1, frames_.size() - 1);
    const Eigen::Vector3d d = pos[b] - pos[a];
    if (std::hypot(d.x(), d.z()) > 0.05) heading = std::atan2(d.x(), d.z());
    // Camera yaw about the (down-pointing) y axis so that z looks along the travel direction.
    const Eigen::Matrix3d R = Eigen::AngleAxisd(heading, Eigen::Vector3d::UnitY()).toRotationMatrix();
    frames_[i].pose = Pose(R, pos[i]);
  }
}


// ---------------------------------------------------------------------------------------
// Readable frames

ReadableFrames::ReadableFrames(const Sequence& base) : base_(base) {
  const std::size_t n = base.size();
  std::vector<std::string> errors(n);
  std::vector<char> ok(n, 0);
  const auto probe = [&](std::size_t i) {
    try {
      ok[i] = !base.load_image(i, cv::IMREAD_GRAYSCALE).empty();
      if (!ok[i]) errors[i] = "empty image";
    } catch (const std::exception& e) {
      errors[i] = e.what();
    }
  };
  if (base.kind() == "video") {
    for (std::size_t i = 0; i < n; ++i) probe(i);  // sequential decoding is the fast way
  } else {
    cv::parallel_for_(cv::Range(0, static_cast<int>(n)), [&](const cv::Range& r) {
      for (int i = r.start; i < r.end; ++i) probe(static_cast<std::size_t>(i));
    });
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (ok[i]) {
      Frame f = base.frame(i);
      f.index = static_cast<int>(kept_.size());
      kept_.push_back(i);
      frames_.push_back(std::move(f));
    } else {
      skipped_.push_back({i, base.frame(i).image_path, errors[i]});
    }
  }
}

const Frame& ReadableFrames::frame(std::size_t i) const { return frame_at(frames_, i, base_.path()); }

std::size_t ReadableFrames::base_index(std::size_t i) const {
  frame(i);
  return kept_[i];
}

cv::Mat ReadableFrames::load_image(std::size_t i, int flags) const { return base_.load_image(base_index(i), flags); }

// ---------------------------------------------------------------------------------------
// Video

struct VideoSequence::Decoder {
  std::mutex mutex;
  cv::VideoCapture cap;
  long next = 0;  // index of the frame the capture will return next
};

VideoSequence::VideoSequence(const std::string& file) : file_(file), decoder_(new Decoder) {
  std::error_code ec;
  CHANGEDET_IO_CHECK(fs::is_regular_file(file, ec), file << ": video file is missing");
  // FFmpeg explicitly: predictable seeking and no GStreamer pipeline (which leaks at exit).
  CHANGEDET_IO_CHECK(decoder_->cap.open(file, cv::CAP_FFMPEG), file << ": cannot open as a video");
  long n = static_cast<long>(decoder_->cap.get(cv::CAP_PROP_FRAME_COUNT));
  double fps = decoder_->cap.get(cv::CAP_PROP_FPS);
  if (!(fps > 0 && fps < 1000)) fps = 0;
  if (n <= 0) {
    // Some containers do not say; count by decoding once (no images are kept).
    cv::Mat m;
    n = 0;
    while (decoder_->cap.grab()) ++n;
    decoder_->cap.set(cv::CAP_PROP_POS_FRAMES, 0);
  }
  CHANGEDET_IO_CHECK(n > 0, file << ": video has no frames");
  for (long i = 0; i < n; ++i) {
    Frame f;
    f.index = static_cast<int>(i);
    f.timestamp = fps > 0 ? i / fps : static_cast<double>(i);
    frames_.push_back(std::move(f));
  }
}

VideoSequence::~VideoSequence() = default;

const Frame& VideoSequence::frame(std::size_t i) const { return frame_at(frames_, i, file_); }

cv::Mat VideoSequence::load_image(std::size_t i, int flags) const {
  frame(i);
  std::lock_guard<std::mutex> lock(decoder_->mutex);
  auto& d = *decoder_;
  if (static_cast<long>(i) != d.next) {
    d.cap.set(cv::CAP_PROP_POS_FRAMES, static_cast<double>(i));
    d.next = static_cast<long>(i);
  }
  cv::Mat m;
  CHANGEDET_IO_CHECK(d.cap.read(m) && !m.empty(), file_ << ": cannot decode frame " << i);
  ++d.next;
  if ((flags & cv::IMREAD_COLOR) == 0 && flags != cv::IMREAD_UNCHANGED && m.channels() == 3) {
    cv::Mat g;
    cv::cvtColor(m, g, cv::COLOR_BGR2GRAY);
    return g;
  }
  return m;
}

}  // namespace changedet
