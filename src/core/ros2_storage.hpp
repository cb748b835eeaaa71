// The storage files of a ROS 2 bag (docs/bags.md): MCAP (mcap_storage.cpp, read here from the
// published format) and rosbag2's SQLite .db3 (db3_storage.cpp). A Storage lists the topics and
// indexes the messages of a topic without holding them; read() returns one message's serialized
// (CDR) bytes. Private to src/core; Ros2BagSequence is the public face.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace changedet::ros2 {

struct TopicInfo {
  std::string type;      // "sensor_msgs/msg/Image" ("" when the file names none)
  std::string encoding;  // the serialization ("cdr")
  std::size_t messages = 0;
};

/// Where one message lies; what the fields mean is the storage's business.
struct MessageRef {
  std::uint64_t where = 0;     // MCAP: record offset (in the file or in its chunk); db3: row id
  std::uint64_t log_time = 0;  // ns, the time the recorder received it
  std::uint32_t chunk = 0;     // MCAP: chunk number + 1, 0 outside chunks
  std::uint16_t channel = 0;   // MCAP: channel id
};

class Storage {
 public:
  virtual ~Storage() = default;
  virtual const std::string& file() const = 0;
  /// Every topic of the file.
  virtual std::map<std::string, TopicInfo> topics() const = 0;
  /// The messages of `topic`, in file order. Only topics of a type the bag readers use
  /// (bag::kind_of() not Other) are indexed; others give none.
  virtual std::vector<MessageRef> messages(const std::string& topic) const = 0;
  /// One message's serialized bytes into `out`; an IoError naming the file and offset when it
  /// cannot be read. Not thread-safe.
  virtual void read(const MessageRef& m, std::vector<std::uint8_t>& out) = 0;
};

/// Opens an MCAP file: through its summary section and chunk indexes when it has them, by a
/// linear scan of its records otherwise (no summary, or an unfinished file without a footer:
/// read up to its last complete record). Throws IoError for what is not MCAP or is damaged.
std::unique_ptr<Storage> open_mcap_storage(const std::string& file);
/// Opens a rosbag2 SQLite file (tables topics and messages), read-only and immutable.
std::unique_ptr<Storage> open_db3_storage(const std::string& file);

/// True for bytes that start as an MCAP file ("\x89MCAP").
bool has_mcap_magic(const std::string& file);
/// True for bytes that start as an SQLite 3 database.
bool has_sqlite_magic(const std::string& file);

}  // namespace changedet::ros2
