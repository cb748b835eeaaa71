// ROS 2 bags as a Sequence (Ros2BagSequence, docs/bags.md): the storage files (MCAP or SQLite,
// ros2_storage.hpp) give the messages' bytes; the CDR messages are decoded here after the ROS 2
// message definitions, every length checked against the bytes left; topic choice, frame order,
// poses and pixel conversion are the ROS 1 reader's (bag_common.hpp).
#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <mutex>
#include <sstream>

#include <opencv2/imgcodecs.hpp>

#include "bag_common.hpp"
#include "changedet/core/check.hpp"
#include "changedet/core/sequence.hpp"
#include "ros2_storage.hpp"

namespace fs = std::filesystem;

namespace changedet {
namespace {

// A CDR message (OMG XCDR1, as rosbag2 records it): a 4-byte encapsulation header (0x00 0x01
// little endian, 0x00 0x00 big endian), then the fields, each primitive aligned to its size
// counted from the end of that header; strings are a u32 length counting a final NUL, then the
// bytes; sequences a u32 element count, then the elements.
class Cdr {
 public:
  Cdr(const std::vector<std::uint8_t>& bytes, std::string what) : p_(bytes.data()), n_(bytes.size()), what_(std::move(what)) {
    CHANGEDET_IO_CHECK(n_ >= 4, what_ << ": damaged message (" << n_ << " bytes, no CDR header)");
    CHANGEDET_IO_CHECK(p_[0] == 0 && p_[1] <= 1, what_ << ": unsupported CDR encapsulation 0x" << std::hex << int(p_[0])
                                                       << std::setw(2) << std::setfill('0') << int(p_[1])
                                                       << " (plain CDR only, as rosbag2 records)");
    little_ = p_[1] == 1;
    pos_ = 4;
  }
  std::uint8_t u8() { return static_cast<std::uint8_t>(get(1, "a byte")); }
  std::uint32_t u32() { return static_cast<std::uint32_t>(get(4, "a 32-bit number")); }
  std::int32_t i32() { return static_cast<std::int32_t>(u32()); }
  double f64() {
    const std::uint64_t b = get(8, "a float64");
    double v;
    std::memcpy(&v, &b, 8);
    return v;
  }
  std::string string(const char* field) {
    const std::uint32_t n = count(1, field);
    std::string s(reinterpret_cast<const char*>(p_ + pos_), n);
    pos_ += n;
    if (!s.empty() && s.back() == '\0') s.pop_back();
    return s;
  }
  // A sequence's element count, bounded by the bytes left.
  std::uint32_t count(std::size_t elem, const char* field) {
    const std::uint32_t n = u32();
    CHANGEDET_IO_CHECK(n <= (n_ - pos_) / elem, what_ << ": damaged message (" << field << ": " << n << " elements, "
                                                      << n_ - pos_ << " bytes left)");
    return n;
  }
  const std::uint8_t* bytes(std::size_t n) {
    const std::uint8_t* at = p_ + pos_;
    pos_ += n;  // count() bounded it
    return at;
  }
  // std_msgs/Header: builtin_interfaces/Time stamp (int32 sec, uint32 nanosec), string frame_id.
  double stamp() {
    const std::int32_t sec = i32();
    const std::uint32_t nsec = u32();
    string("header.frame_id");
    return sec + nsec * 1e-9;
  }
  // geometry_msgs/Pose: position x y z, orientation x y z w.
  void pose(double (&v)[7]) {
    for (double& x : v) x = f64();
  }

 private:
  std::uint64_t get(std::size_t size, const char* what) {
    const std::size_t pad = (size - (pos_ - 4) % size) % size;
    CHANGEDET_IO_CHECK(pad + size <= n_ - pos_, what_ << ": damaged message (truncated while reading " << what << " at byte "
                                                      << pos_ << " of " << n_ << ")");
    pos_ += pad;
    std::uint64_t v = 0;
    for (std::size_t i = 0; i < size; ++i) {
      const std::uint64_t b = p_[pos_ + (little_ ? i : size - 1 - i)];
      v |= b << (8 * i);
    }
    pos_ += size;
    return v;
  }
  const std::uint8_t* p_;
  std::size_t n_, pos_ = 0;
  bool little_ = true;
  std::string what_;
};

std::optional<CameraIntrinsics> read_camera_info(const std::vector<std::uint8_t>& bytes, const std::string& what) {
  Cdr m(bytes, what);
  m.stamp();
  const std::uint32_t h = m.u32(), w = m.u32();
  m.string("distortion_model");
  const std::uint32_t nd = m.count(8, "d");
  for (std::uint32_t i = 0; i < nd; ++i) m.f64();
  double K[9];
  for (double& k : K) k = m.f64();
  return bag::intrinsics_from_k(K, w, h, what);
}

bag::PoseSample read_pose(const std::vector<std::uint8_t>& bytes, bag::Kind kind, const std::string& what) {
  Cdr m(bytes, what);
  const double t = m.stamp();
  if (kind == bag::Kind::Odometry) m.string("child_frame_id");
  double v[7];
  m.pose(v);
  return bag::pose_sample(t, v, what);
}

cv::Mat decode_image(const std::vector<std::uint8_t>& bytes, bag::Kind kind, const std::string& what, int flags) {
  Cdr m(bytes, what);
  m.stamp();
  if (kind == bag::Kind::CompressedImage) {
    const std::string format = m.string("format");
    const std::uint32_t n = m.count(1, "data");
    const std::uint8_t* data = m.bytes(n);
    return decode_image_bytes(std::vector<std::uint8_t>(data, data + n), what + " (" + format + ")", flags);
  }
  bag::RawImage img;
  img.height = m.u32();
  img.width = m.u32();
  img.encoding = m.string("encoding");
  img.big_endian = m.u8() != 0;
  img.step = m.u32();
  img.size = m.count(1, "data");
  img.data = m.bytes(img.size);
  return bag::decode_raw_image(img, what, flags);
}

std::string lower_extension(const std::string& file) {
  std::string ext = fs::path(file).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  return ext;
}

// The storage files of a rosbag2 folder: relative_file_paths of metadata.yaml (read line by line:
// the list under that key), else every .mcap and .db3 file of the folder.
std::vector<std::string> bag_folder_files(const std::string& dir) {
  const fs::path meta = fs::path(dir) / "metadata.yaml";
  std::ifstream in(meta);
  CHANGEDET_IO_CHECK(in, meta.string() << ": cannot read the bag's metadata");
  std::vector<std::string> names;
  std::string line;
  bool in_list = false;
  std::size_t key_indent = 0, lines = 0;
  while (std::getline(in, line)) {
    CHANGEDET_IO_CHECK(++lines <= 1000000 && line.size() <= 65536, meta.string() << ": not a rosbag2 metadata file");
    const std::size_t indent = line.find_first_not_of(' ');
    if (indent == std::string::npos) continue;
    const std::string text = line.substr(indent);
    if (text.rfind("relative_file_paths:", 0) == 0) {
      in_list = true;
      key_indent = indent;
      continue;
    }
    if (!in_list) continue;
    if (text.rfind("- ", 0) != 0 || indent < key_indent) {
      in_list = false;
      continue;
    }
    std::string name = text.substr(2);
    while (!name.empty() && (name.back() == ' ' || name.back() == '\r')) name.pop_back();
    if (name.size() >= 2 && (name.front() == '"' || name.front() == '\'') && name.back() == name.front())
      name = name.substr(1, name.size() - 2);
    if (!name.empty()) names.push_back(name);
  }
  std::vector<std::string> files;
  for (const std::string& name : names) {
    std::error_code ec;
    fs::path f = fs::path(dir) / name;
    // Early rosbag2 wrote the paths with the bag folder's name in front.
    if (!fs::is_regular_file(f, ec)) f = fs::path(dir) / fs::path(name).filename();
    CHANGEDET_IO_CHECK(fs::is_regular_file(f, ec), meta.string() << ": lists " << name << ", which is not in the folder");
    files.push_back(f.string());
  }
  if (names.empty()) {
    std::error_code ec;
    for (const auto& e : fs::directory_iterator(dir, ec)) {
      const std::string ext = lower_extension(e.path().string());
      if (e.is_regular_file(ec) && (ext == ".mcap" || ext == ".db3")) files.push_back(e.path().string());
    }
    std::sort(files.begin(), files.end());
  }
  CHANGEDET_IO_CHECK(!files.empty(), dir << ": a ROS 2 bag folder without .mcap or .db3 files");
  return files;
}

std::unique_ptr<ros2::Storage> open_storage(const std::string& file, std::string& storage) {
  const std::string ext = lower_extension(file);
  CHANGEDET_IO_CHECK(ext != ".zstd" && ext != ".lz4",
                     file << ": compressed by rosbag2's file compression; decompress it first (ros2 bag decompress)");
  const bool mcap = ros2::has_mcap_magic(file) || (ext == ".mcap" && !ros2::has_sqlite_magic(file));
  const std::string kind = mcap ? "mcap" : "sqlite3";
  CHANGEDET_IO_CHECK(storage.empty() || storage == kind,
                     file << ": a bag of " << storage << " and " << kind << " files");
  storage = kind;
  return mcap ? ros2::open_mcap_storage(file) : ros2::open_db3_storage(file);
}

}  // namespace

struct Ros2BagSequence::Reader {
  std::mutex mutex;
  std::vector<std::unique_ptr<ros2::Storage>> files;
  struct Message {
    std::size_t file = 0;
    ros2::MessageRef ref;
  };
  std::vector<Message> images;    // bag order
  std::vector<std::size_t> order;  // frame -> image message
  std::vector<std::string> what;   // per frame, for errors
  bag::Kind kind = bag::Kind::Image;

  std::vector<Message> messages(const std::string& topic) const {
    std::vector<Message> out;
    for (std::size_t f = 0; f < files.size(); ++f)
      for (const ros2::MessageRef& m : files[f]->messages(topic)) out.push_back({f, m});
    return out;
  }
  void read(const Message& m, std::vector<std::uint8_t>& out) { files[m.file]->read(m.ref, out); }
};

bool Ros2BagSequence::Detect(const std::string& path) {
  std::error_code ec;
  if (fs::is_directory(path, ec)) {
    std::ifstream in(fs::path(path) / "metadata.yaml");
    std::string head(4096, '\0');
    in.read(head.data(), static_cast<std::streamsize>(head.size()));
    head.resize(static_cast<std::size_t>(in.gcount()));
    return head.find("rosbag2_bagfile_information") != std::string::npos;
  }
  if (!fs::is_regular_file(path, ec)) return false;
  const std::string ext = lower_extension(path);
  return ext == ".mcap" || ext == ".db3" || ros2::has_mcap_magic(path);
}

Ros2BagSequence::Ros2BagSequence(const std::string& path, const SequenceOptions& options)
    : RosBagSequence(path), reader_(new Reader) {
  std::error_code ec;
  CHANGEDET_IO_CHECK(fs::exists(path, ec), path << ": bag is missing");
  files_ = fs::is_directory(path, ec) ? bag_folder_files(path) : std::vector<std::string>{path};
  Reader& rd = *reader_;
  for (const std::string& f : files_) rd.files.push_back(open_storage(f, storage_));

  // The topics of every file (a split bag has them in each).
  bag::Topics topics;
  std::map<std::string, std::string> encoding;
  for (const auto& s : rd.files) {
    for (const auto& [name, t] : s->topics()) {
      bag::Topic& into = topics[name];
      CHANGEDET_IO_CHECK(into.type.empty() || into.type == t.type,
                         s->file() << ": topic " << name << " is " << t.type << " here and " << into.type << " before");
      into.type = t.type;
      into.messages += t.messages;
      encoding[name] = t.encoding;
    }
  }
  const auto check_cdr = [&](const std::string& name) {
    CHANGEDET_IO_CHECK(encoding.at(name) == "cdr", path << ": topic " << name << " is encoded as '" << encoding.at(name)
                                                        << "', not cdr");
  };

  topic_ = bag::choose_image_topic(path, topics, options.topic);
  type_ = topics.at(topic_).type;
  rd.kind = bag::kind_of(type_);
  check_cdr(topic_);

  // Index the image messages and read each one's header stamp.
  rd.images = rd.messages(topic_);
  CHANGEDET_IO_CHECK(!rd.images.empty(), path << ": " << topic_ << " has no messages");
  std::vector<double> stamp, record;
  std::vector<std::uint8_t> bytes;
  for (std::size_t k = 0; k < rd.images.size(); ++k) {
    const std::string where = path + ": " + topic_ + " message " + std::to_string(k);
    rd.read(rd.images[k], bytes);
    Cdr m(bytes, where);
    stamp.push_back(m.stamp());
    record.push_back(rd.images[k].ref.log_time * 1e-9);
  }
  bag::FrameOrder order = bag::order_frames(stamp, record, path + ": " + topic_ + " message ", frames_);
  rd.order = std::move(order.order);
  rd.what = std::move(order.what);

  // Intrinsics from the camera's CameraInfo (its first message).
  const std::string info = bag::choose_camera_info_topic(path, topics, options.camera_info_topic, topic_);
  if (!info.empty()) {
    check_cdr(info);
    const std::vector<Reader::Message> infos = rd.messages(info);
    if (!infos.empty()) {
      const std::string where = path + ": " + info + " message 0";
      rd.read(infos.front(), bytes);
      intrinsics_ = read_camera_info(bytes, where);
    }
  }

  // Poses, interpolated to the frames' times.
  pose_topic_ = bag::choose_pose_topic(path, topics, options.pose_topic);
  if (pose_topic_.empty()) return;
  check_cdr(pose_topic_);
  const bag::Kind pose_kind = bag::kind_of(topics.at(pose_topic_).type);
  std::vector<bag::PoseSample> samples;
  const std::vector<Reader::Message> poses = rd.messages(pose_topic_);
  for (std::size_t k = 0; k < poses.size(); ++k) {
    const std::string where = path + ": " + pose_topic_ + " message " + std::to_string(k);
    rd.read(poses[k], bytes);
    bag::PoseSample s = read_pose(bytes, pose_kind, where);
    if (order.use_record_time) s.t = poses[k].ref.log_time * 1e-9;
    samples.push_back(s);
  }
  bag::interpolate_poses(std::move(samples), frames_);
}

Ros2BagSequence::~Ros2BagSequence() = default;

cv::Mat Ros2BagSequence::load_image(std::size_t i, int flags) const {
  frame(i);
  Reader& rd = *reader_;
  const std::string& where = rd.what[i];
  std::vector<std::uint8_t> bytes;
  {
    std::lock_guard<std::mutex> lock(rd.mutex);
    try {
      rd.read(rd.images[rd.order[i]], bytes);
    } catch (const IoError& e) {
      throw IoError(where + ": " + e.what());
    }
  }
  try {
    return decode_image(bytes, rd.kind, where, flags);
  } catch (const cv::Exception& e) {
    throw IoError(where + ": cannot convert the image: " + e.what());
  }
}

}  // namespace changedet
