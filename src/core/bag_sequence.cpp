// ROS 1 bags as a Sequence (BagSequence, docs/bags.md): rosbag (Debian's librosbag-storage)
// finds and reads the messages; the messages are decoded here from their serialized bytes
// (sensor_msgs/Image, CompressedImage, CameraInfo, nav_msgs/Odometry,
// geometry_msgs/PoseStamped), so no generated message headers are needed and every length is
// checked against the bytes of the message.
//
// rosbag does not check the lengths and offsets it reads from a file (a record header length
// or an index offset of a damaged bag makes it read past its buffers), so validate_bag() walks
// the file's record structure first and refuses what rosbag would misread.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <set>
#include <sstream>

#include <dlfcn.h>
#include <link.h>

#include <opencv2/imgcodecs.hpp>

#include <rosbag/bag.h>
#include <rosbag/exceptions.h>
#include <rosbag/query.h>
#include <rosbag/view.h>

#include "bag_common.hpp"
#include "changedet/core/check.hpp"
#include "changedet/core/sequence.hpp"
#include "changedet/core/serialize.hpp"

namespace fs = std::filesystem;

namespace changedet {
namespace {

const char* const kImage = "sensor_msgs/Image";
const char* const kCompressed = "sensor_msgs/CompressedImage";
const char* const kCameraInfo = "sensor_msgs/CameraInfo";
const char* const kOdometry = "nav_msgs/Odometry";
const char* const kPoseStamped = "geometry_msgs/PoseStamped";

// The message definitions' MD5 sums (ROS 1 Noetic; unchanged since 2010): a connection of the
// right type name but another definition would be decoded wrongly, so it is refused.
const std::map<std::string, std::string>& known_md5() {
  static const std::map<std::string, std::string> m = {
      {kImage, "060021388200f6f0f447d0fcd9c64743"},     {kCompressed, "8f7a12909da2c9d3332d540a0977563f"},
      {kCameraInfo, "c9a58c1b0b154e0e6da7578cb991d214"}, {kOdometry, "cd5e73d190d741a2f92e81eda573aca7"},
      {kPoseStamped, "d3812c3cbc69362b77dc0b19b345f8f5"}};
  return m;
}

// ---------------------------------------------------------------------------------------
// The record structure of a bag file (format 2.0): "#ROSBAG V2.0\n", then records
// { u32 header length, header fields { u32 length, "name=value" }, u32 data length, data }.

constexpr std::uint8_t kOpMessage = 0x02, kOpBagHeader = 0x03, kOpIndex = 0x04, kOpChunk = 0x05,
                       kOpChunkInfo = 0x06, kOpConnection = 0x07;
constexpr std::uint32_t kMaxHeaderBytes = 1u << 24;           // a record header is a few fields
constexpr std::uint64_t kMaxChunkBytes = std::uint64_t(1) << 30;  // uncompressed chunk size

std::uint32_t le32(const std::uint8_t* p) {
  return std::uint32_t(p[0]) | (std::uint32_t(p[1]) << 8) | (std::uint32_t(p[2]) << 16) | (std::uint32_t(p[3]) << 24);
}
std::uint64_t le64(const std::uint8_t* p) { return le32(p) | (std::uint64_t(le32(p + 4)) << 32); }

// Header fields; false (with `why`) when a field runs past the header or has no '='.
bool parse_fields(const std::uint8_t* p, std::size_t n, std::map<std::string, std::string>& out, std::string& why) {
  out.clear();
  std::size_t pos = 0;
  while (pos < n) {
    if (n - pos < 4) {
      why = "a header field length runs past the header";
      return false;
    }
    const std::uint32_t len = le32(p + pos);
    pos += 4;
    if (len > n - pos) {
      why = "a " + std::to_string(len) + "-byte header field runs past the header";
      return false;
    }
    const std::string field(reinterpret_cast<const char*>(p + pos), len);
    pos += len;
    const auto eq = field.find('=');
    if (eq == std::string::npos) {
      why = "a header field without '='";
      return false;
    }
    out[field.substr(0, eq)] = field.substr(eq + 1);
  }
  return true;
}

struct Record {
  std::uint64_t pos = 0;        // of its header length
  std::uint64_t data_pos = 0;   // of its data
  std::uint32_t data_len = 0;
  std::uint8_t op = 0;
  std::map<std::string, std::string> fields;
};

// Reads the record at `pos` of a region that ends at `end` (the file, or a chunk's data).
Record read_record(bag::FileReader& f, std::uint64_t pos, std::uint64_t end, const std::string& where) {
  Record r;
  r.pos = pos;
  CHANGEDET_IO_CHECK(pos <= end && end - pos >= 4, where << ": truncated bag (a record at byte " << pos
                                                          << " has no header length)");
  const std::uint32_t hlen = f.u32(pos, "record header length");
  CHANGEDET_IO_CHECK(hlen <= kMaxHeaderBytes && hlen <= end - pos - 4,
                     where << ": damaged bag (the record at byte " << pos << " declares a " << hlen
                           << "-byte header, past the end)");
  std::vector<std::uint8_t> h(hlen);
  f.read(pos + 4, h.data(), hlen, "record header");
  std::string why;
  CHANGEDET_IO_CHECK(parse_fields(h.data(), h.size(), r.fields, why),
                     where << ": damaged bag (record at byte " << pos << ": " << why << ")");
  const auto op = r.fields.find("op");
  CHANGEDET_IO_CHECK(op != r.fields.end() && op->second.size() == 1,
                     where << ": damaged bag (the record at byte " << pos << " has no op field)");
  r.op = static_cast<std::uint8_t>(op->second[0]);
  CHANGEDET_IO_CHECK(end - pos - 4 - hlen >= 4, where << ": truncated bag (the record at byte " << pos
                                                        << " has no data length)");
  r.data_len = f.u32(pos + 4 + hlen, "record data length");
  r.data_pos = pos + 8 + hlen;
  CHANGEDET_IO_CHECK(r.data_len <= end - r.data_pos, where << ": truncated bag (the record at byte " << pos << " declares "
                                                           << r.data_len << " data bytes, "
                                                           << end - r.data_pos << " are left)");
  return r;
}

// A fixed-size little-endian field of a record header.
std::uint64_t field_uint(const Record& r, const char* name, std::size_t bytes, const std::string& where) {
  const auto it = r.fields.find(name);
  CHANGEDET_IO_CHECK(it != r.fields.end() && it->second.size() == bytes,
                     where << ": damaged bag (record at byte " << r.pos << ": field '" << name << "' missing or not "
                           << bytes << " bytes)");
  const auto* p = reinterpret_cast<const std::uint8_t*>(it->second.data());
  return bytes == 8 ? le64(p) : bytes == 4 ? le32(p) : p[0];
}

// Walks the whole file (record headers only; the data of uncompressed chunks is walked too)
// and refuses what rosbag would read out of bounds or allocate without limit: lengths past
// their region, index entries that do not point at a message record of their chunk, an
// index position that is not a record, an unindexed bag.
void validate_bag(const std::string& file) {
  bag::FileReader f(file, "bag");
  char magic[13];
  f.read(0, magic, std::min<std::uint64_t>(13, f.size()), "the format line");
  CHANGEDET_IO_CHECK(f.size() >= 13 && std::memcmp(magic, "#ROSBAG V", 9) == 0,
                     file << ": not a ROS bag (no #ROSBAG V2.0 line)");
  CHANGEDET_IO_CHECK(std::memcmp(magic, "#ROSBAG V2.0\n", 13) == 0,
                     file << ": unsupported ROS bag version '" << std::string(magic + 9, 3)
                          << "' (2.0 only, rosbag's format since ROS C Turtle)");
  std::uint64_t pos = 13, index_pos = 0;
  bool header = false;
  std::set<std::uint64_t> records, chunks;
  struct Chunk {
    bool raw = false;
    std::uint64_t size = 0;
    std::map<std::uint32_t, std::uint8_t> inner;  // offset in the chunk -> op
  } chunk;
  bool have_chunk = false;
  while (pos < f.size()) {
    const Record r = read_record(f, pos, f.size(), file);
    records.insert(pos);
    switch (r.op) {
      case kOpBagHeader:
        CHANGEDET_IO_CHECK(!header && pos == 13, file << ": damaged bag (a bag header record at byte " << pos << ")");
        header = true;
        index_pos = field_uint(r, "index_pos", 8, file);
        field_uint(r, "conn_count", 4, file);
        field_uint(r, "chunk_count", 4, file);
        break;
      case kOpChunk: {
        const auto c = r.fields.find("compression");
        CHANGEDET_IO_CHECK(c != r.fields.end() && (c->second == "none" || c->second == "bz2" || c->second == "lz4"),
                           file << ": damaged bag (chunk at byte " << pos << ": unknown compression)");
        chunk = Chunk{};
        have_chunk = true;
        chunk.raw = c->second == "none";
        chunk.size = field_uint(r, "size", 4, file);
        chunks.insert(pos);
        CHANGEDET_IO_CHECK(chunk.size <= kMaxChunkBytes, file << ": damaged bag (chunk at byte " << pos << " declares "
                                                               << chunk.size << " uncompressed bytes)");
        if (chunk.raw) {
          CHANGEDET_IO_CHECK(chunk.size == r.data_len, file << ": damaged bag (uncompressed chunk at byte " << pos
                                                            << ": size " << chunk.size << " but " << r.data_len
                                                            << " data bytes)");
          for (std::uint64_t q = r.data_pos; q < r.data_pos + r.data_len;) {
            const Record m = read_record(f, q, r.data_pos + r.data_len, file);
            CHANGEDET_IO_CHECK(m.op == kOpMessage || m.op == kOpConnection,
                               file << ": damaged bag (record of op " << int(m.op) << " inside the chunk at byte " << pos
                                    << ")");
            field_uint(m, "conn", 4, file);
            if (m.op == kOpMessage) field_uint(m, "time", 8, file);
            chunk.inner[static_cast<std::uint32_t>(q - r.data_pos)] = m.op;
            q = m.data_pos + m.data_len;
          }
        }
        break;
      }
      case kOpIndex: {
        CHANGEDET_IO_CHECK(have_chunk, file << ": damaged bag (an index record at byte " << pos << " before any chunk)");
        CHANGEDET_IO_CHECK(field_uint(r, "ver", 4, file) == 1, file << ": damaged bag (index record version)");
        field_uint(r, "conn", 4, file);
        const std::uint64_t count = field_uint(r, "count", 4, file);
        CHANGEDET_IO_CHECK(count * 12 == r.data_len, file << ": damaged bag (index record at byte " << pos << ": "
                                                           << count << " entries in " << r.data_len << " bytes)");
        std::vector<std::uint8_t> entries(r.data_len);
        f.read(r.data_pos, entries.data(), entries.size(), "index entries");
        for (std::uint64_t k = 0; k < count; ++k) {
          // rosbag skips (and prints an error for) an entry outside (0, 1) .. TIME_MAX.
          const std::uint32_t sec = le32(&entries[k * 12]), nsec = le32(&entries[k * 12 + 4]);
          CHANGEDET_IO_CHECK(nsec < 1000000000u && (sec != 0 || nsec != 0),
                             file << ": damaged bag (index record at byte " << pos << ": entry " << k
                                  << " has the invalid time " << sec << " s " << nsec << " ns)");
          const std::uint32_t off = le32(&entries[k * 12 + 8]);
          const bool ok = chunk.raw ? (chunk.inner.count(off) && chunk.inner.at(off) == kOpMessage)
                                    : std::uint64_t(off) + 12 <= chunk.size;
          CHANGEDET_IO_CHECK(ok, file << ": damaged bag (index record at byte " << pos << ": entry " << k
                                      << " points at byte " << off << " of its chunk, which holds no message record)");
        }
        break;
      }
      case kOpConnection: {
        field_uint(r, "conn", 4, file);
        CHANGEDET_IO_CHECK(r.fields.count("topic"), file << ": damaged bag (connection record without a topic)");
        std::vector<std::uint8_t> d(r.data_len);
        f.read(r.data_pos, d.data(), d.size(), "connection header");
        std::map<std::string, std::string> conn;
        std::string why;
        CHANGEDET_IO_CHECK(parse_fields(d.data(), d.size(), conn, why),
                           file << ": damaged bag (connection record at byte " << pos << ": " << why << ")");
        CHANGEDET_IO_CHECK(conn.count("type") && conn.count("md5sum"),
                           file << ": damaged bag (connection record at byte " << pos << " without type or md5sum)");
        break;
      }
      case kOpChunkInfo: {
        field_uint(r, "ver", 4, file);
        const std::uint64_t at = field_uint(r, "chunk_pos", 8, file);
        CHANGEDET_IO_CHECK(chunks.count(at), file << ": damaged bag (chunk info at byte " << pos
                                                  << " names a chunk at byte " << at << ", where there is none)");
        field_uint(r, "start_time", 8, file);
        field_uint(r, "end_time", 8, file);
        const std::uint64_t count = field_uint(r, "count", 4, file);
        CHANGEDET_IO_CHECK(count * 8 == r.data_len, file << ": damaged bag (chunk info at byte " << pos << ")");
        break;
      }
      case kOpMessage:
        break;  // outside chunks: not indexed, rosbag ignores it
      default:
        throw IoError(file + ": damaged bag (record of unknown op " + std::to_string(r.op) + " at byte " +
                      std::to_string(pos) + ")");
    }
    pos = r.data_pos + r.data_len;
  }
  CHANGEDET_IO_CHECK(header, file << ": damaged bag (no bag header record)");
  CHANGEDET_IO_CHECK(index_pos != 0, file << ": the bag has no index (a recording that did not end cleanly; "
                                              "`rosbag reindex` repairs it)");
  CHANGEDET_IO_CHECK(records.count(index_pos), file << ": damaged bag (its index position " << index_pos
                                                    << " is not the start of a record)");
}

// ---------------------------------------------------------------------------------------
// Message decoding (ROS 1 serialization: little-endian, u32 length before strings and arrays)

struct Msg {
  ByteReader r;
  std::string what;
  Msg(const std::vector<std::uint8_t>& b, std::string w) : r(b, w), what(std::move(w)) {}
  std::uint32_t u32() { return r.get_u32(); }
  std::uint32_t length(std::size_t elem, const char* field) {
    const std::uint32_t n = r.get_u32();
    CHANGEDET_IO_CHECK(elem == 0 || n <= r.remaining() / elem,
                       what << ": damaged message (" << field << ": " << n << " elements, " << r.remaining()
                            << " bytes left)");
    return n;
  }
  std::string string(const char* field) {
    const std::uint32_t n = length(1, field);
    std::string s(n, '\0');
    r.get_bytes(s.data(), n);
    return s;
  }
  double f64() { return r.get_f64(); }
  double stamp() {  // std_msgs/Header: seq, stamp (sec, nsec), frame_id
    r.get_u32();
    const std::uint32_t sec = r.get_u32(), nsec = r.get_u32();
    string("header.frame_id");
    return sec + nsec * 1e-9;
  }
};

bag::PoseSample read_pose(const std::vector<std::uint8_t>& bytes, bag::Kind kind, const std::string& what) {
  Msg m(bytes, what);
  const double t = m.stamp();
  if (kind == bag::Kind::Odometry) m.string("child_frame_id");
  double v[7];
  for (double& x : v) x = m.f64();
  return bag::pose_sample(t, v, what);
}

std::optional<CameraIntrinsics> read_camera_info(const std::vector<std::uint8_t>& bytes, const std::string& what) {
  Msg m(bytes, what);
  m.stamp();
  const std::uint32_t h = m.u32(), w = m.u32();
  m.string("distortion_model");
  const std::uint32_t nd = m.length(8, "D");
  for (std::uint32_t i = 0; i < nd; ++i) m.f64();
  double K[9];
  for (double& k : K) k = m.f64();
  return bag::intrinsics_from_k(K, w, h, what);
}

cv::Mat decode_raw_image(const std::vector<std::uint8_t>& bytes, const std::string& what, int flags) {
  Msg m(bytes, what);
  m.stamp();
  bag::RawImage img;
  img.height = m.u32();
  img.width = m.u32();
  img.encoding = m.string("encoding");
  img.big_endian = m.r.get_u8() != 0;
  img.step = m.u32();
  img.size = m.length(1, "data");
  img.data = bytes.data() + (bytes.size() - m.r.remaining());
  return bag::decode_raw_image(img, what, flags);
}

// A sink for MessageInstance::write (rosbag's Stream concept: advance(n) gives n bytes to fill).
struct ByteSink {
  std::vector<std::uint8_t>* out;
  std::uint8_t* advance(std::uint32_t n) {
    out->resize(n);
    return out->data();
  }
};

// rosbag::Bag loads its encryption plugin library (pluginlib) when it is constructed and
// unloads it when destroyed: a dlopen with relocations and a dlclose per bag, 6x the cost of
// opening a small bag. Loaded once here with RTLD_NODELETE, it stays mapped and those become
// reference counts. Only a speed-up: without the library (another layout), nothing changes.
void keep_rosbag_plugins_loaded() {
  static const bool once = [] {
    std::string dir;  // where the loaded librosbag_storage lies
    dl_iterate_phdr(
        [](dl_phdr_info* info, std::size_t, void* out) {
          const std::string name = info->dlpi_name ? info->dlpi_name : "";
          if (name.find("/librosbag_storage.so") == std::string::npos) return 0;
          *static_cast<std::string*>(out) = fs::path(name).parent_path().string();
          return 1;
        },
        &dir);
    std::error_code ec;
    const fs::path plugins = fs::path(dir) / "ros" / "librosbag_default_encryption_plugins.so";
    if (!dir.empty() && fs::exists(plugins, ec)) dlopen(plugins.c_str(), RTLD_NOW | RTLD_NODELETE);
    return true;
  }();
  (void)once;
}

}  // namespace

// ---------------------------------------------------------------------------------------

struct BagSequence::Reader {
  std::mutex mutex;
  rosbag::Bag bag;
  std::vector<rosbag::MessageInstance> messages;  // bag order
  std::vector<std::size_t> order;                 // frame -> message
  std::vector<std::string> what;                  // per frame, for errors

  // Reads one message's bytes; rosbag's own exceptions (and anything else it throws) become
  // IoErrors naming the message.
  void read(const rosbag::MessageInstance& m, std::vector<std::uint8_t>& out, const std::string& where) {
    try {
      ByteSink sink{&out};
      out.clear();
      const std::uint32_t n = m.size();
      CHANGEDET_IO_CHECK(n <= kMaxChunkBytes, where << ": a message of " << n << " bytes");
      m.write(sink);
      CHANGEDET_IO_CHECK(out.size() == n, where << ": read " << out.size() << " bytes of " << n);
    } catch (const IoError&) {
      throw;
    } catch (const std::exception& e) {
      throw IoError(where + ": cannot read the message: " + e.what());
    }
  }
};

bool BagSequence::Detect(const std::string& file) {
  std::error_code ec;
  if (!fs::is_regular_file(file, ec)) return false;
  std::string ext = fs::path(file).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  if (ext == ".bag") return true;
  std::ifstream in(file, std::ios::binary);
  char magic[9] = {};
  return in.read(magic, 9) && std::memcmp(magic, "#ROSBAG V", 9) == 0;
}

BagSequence::BagSequence(const std::string& file, const SequenceOptions& options)
    : RosBagSequence(file), reader_(new Reader) {
  std::error_code ec;
  CHANGEDET_IO_CHECK(fs::is_regular_file(file, ec), file << ": bag file is missing");
  validate_bag(file);
  keep_rosbag_plugins_loaded();
  Reader& rd = *reader_;
  bag::Topics topics;
  std::map<std::string, std::string> md5;  // per topic
  try {
    rd.bag.open(file, rosbag::bagmode::Read);
    rosbag::View all(rd.bag);
    for (const rosbag::ConnectionInfo* c : all.getConnections()) {
      bag::Topic& t = topics[c->topic];
      std::string& sum = md5[c->topic];
      CHANGEDET_IO_CHECK(t.type.empty() || t.type == c->datatype,
                         file << ": topic " << c->topic << " has messages of two types, " << t.type << " and "
                              << c->datatype);
      CHANGEDET_IO_CHECK(sum.empty() || sum == c->md5sum,
                         file << ": topic " << c->topic << " has two definitions of " << c->datatype);
      t.type = c->datatype;
      sum = c->md5sum;
    }
    for (auto& [name, t] : topics) t.messages = rosbag::View(rd.bag, rosbag::TopicQuery(name)).size();
  } catch (const IoError&) {
    throw;
  } catch (const std::exception& e) {
    throw IoError(file + ": not a readable ROS bag: " + e.what());
  }
  const auto check_md5 = [&](const std::string& name) {
    const std::string& type = topics.at(name).type;
    CHANGEDET_IO_CHECK(known_md5().at(type) == md5.at(name), file << ": topic " << name << " is " << type
                                                                  << " of another definition (MD5 " << md5.at(name)
                                                                  << ", expected " << known_md5().at(type) << ")");
  };

  topic_ = bag::choose_image_topic(file, topics, options.topic);
  type_ = topics.at(topic_).type;
  check_md5(topic_);

  // Index the image messages and read each one's header stamp.
  std::vector<double> stamp, record;
  try {
    rosbag::View view(rd.bag, rosbag::TopicQuery(topic_));
    for (const rosbag::MessageInstance& m : view) rd.messages.push_back(m);
  } catch (const std::exception& e) {
    throw IoError(file + ": cannot index " + topic_ + ": " + e.what());
  }
  CHANGEDET_IO_CHECK(!rd.messages.empty(), file << ": " << topic_ << " has no messages");
  std::vector<std::uint8_t> bytes;
  for (std::size_t k = 0; k < rd.messages.size(); ++k) {
    const std::string where = file + ": " + topic_ + " message " + std::to_string(k);
    rd.read(rd.messages[k], bytes, where);
    Msg msg(bytes, where);
    stamp.push_back(msg.stamp());
    record.push_back(rd.messages[k].getTime().toSec());
  }
  bag::FrameOrder order = bag::order_frames(stamp, record, file + ": " + topic_ + " message ", frames_);
  rd.order = std::move(order.order);
  rd.what = std::move(order.what);

  // Intrinsics from the camera's CameraInfo.
  const std::string info = bag::choose_camera_info_topic(file, topics, options.camera_info_topic, topic_);
  if (!info.empty()) {
    check_md5(info);
    try {
      rosbag::View v(rd.bag, rosbag::TopicQuery(info));
      if (v.begin() != v.end()) {
        rd.read(*v.begin(), bytes, file + ": " + info + " message 0");
        intrinsics_ = read_camera_info(bytes, file + ": " + info + " message 0");
      }
    } catch (const IoError&) {
      throw;
    } catch (const std::exception& e) {
      throw IoError(file + ": cannot read " + info + ": " + e.what());
    }
  }

  // Poses, interpolated to the frames' times.
  pose_topic_ = bag::choose_pose_topic(file, topics, options.pose_topic);
  if (pose_topic_.empty()) return;
  check_md5(pose_topic_);
  const bag::Kind pose_kind = bag::kind_of(topics.at(pose_topic_).type);
  std::vector<bag::PoseSample> samples;
  try {
    rosbag::View v(rd.bag, rosbag::TopicQuery(pose_topic_));
    std::size_t k = 0;
    for (const rosbag::MessageInstance& m : v) {
      const std::string where = file + ": " + pose_topic_ + " message " + std::to_string(k++);
      rd.read(m, bytes, where);
      bag::PoseSample s = read_pose(bytes, pose_kind, where);
      if (order.use_record_time) s.t = m.getTime().toSec();
      samples.push_back(s);
    }
  } catch (const IoError&) {
    throw;
  } catch (const std::exception& e) {
    throw IoError(file + ": cannot read " + pose_topic_ + ": " + e.what());
  }
  bag::interpolate_poses(std::move(samples), frames_);
}

BagSequence::~BagSequence() = default;

cv::Mat BagSequence::load_image(std::size_t i, int flags) const {
  frame(i);
  Reader& rd = *reader_;
  const std::string& where = rd.what[i];
  std::vector<std::uint8_t> bytes;
  {
    std::lock_guard<std::mutex> lock(rd.mutex);
    rd.read(rd.messages[rd.order[i]], bytes, where);
  }
  try {
    if (type_ == kImage) return decode_raw_image(bytes, where, flags);
    Msg m(bytes, where);
    m.stamp();
    const std::string format = m.string("format");
    const std::uint32_t n = m.length(1, "data");
    const std::size_t at = bytes.size() - m.r.remaining();
    const std::vector<std::uint8_t> data(bytes.begin() + at, bytes.begin() + at + n);
    return decode_image_bytes(data, where + " (" + format + ")", flags);
  } catch (const cv::Exception& e) {
    throw IoError(where + ": cannot convert the image: " + e.what());
  }
}

}  // namespace changedet
