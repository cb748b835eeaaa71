// rosbag2's SQLite storage (.db3, the default before MCAP, ROS 2 Foxy..Humble) through Debian's
// libsqlite3: table topics(id, name, type, serialization_format, ...) and table
// messages(id, topic_id, timestamp, data). Opened read-only and immutable (no lock or journal
// files are made beside the bag); SQLite checks the file's own structure.
#include <algorithm>
#include <cctype>
#include <memory>
#include <set>

#include <sqlite3.h>

#include "bag_common.hpp"
#include "changedet/core/check.hpp"
#include "ros2_storage.hpp"

namespace changedet::ros2 {
namespace {

// A file name as an SQLite URI path: every byte but unreserved ones and '/' percent-encoded.
std::string uri_of(const std::string& file) {
  std::string out = "file:";
  const char* hex = "0123456789ABCDEF";
  for (const unsigned char c : file) {
    if (std::isalnum(c) || c == '/' || c == '-' || c == '_' || c == '.' || c == '~') {
      out += static_cast<char>(c);
    } else {
      out += '%';
      out += hex[c >> 4];
      out += hex[c & 15];
    }
  }
  return out + "?immutable=1";
}

class Statement {
 public:
  Statement(sqlite3* db, const std::string& sql, const std::string& what) {
    CHANGEDET_IO_CHECK(sqlite3_prepare_v2(db, sql.c_str(), -1, &st_, nullptr) == SQLITE_OK,
                       what << ": not a rosbag2 SQLite bag (" << sqlite3_errmsg(db) << ")");
  }
  ~Statement() { sqlite3_finalize(st_); }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;
  sqlite3_stmt* get() const { return st_; }
  // The next row; false at the end; an IoError for an error (a damaged file).
  bool step(sqlite3* db, const std::string& what) {
    const int rc = sqlite3_step(st_);
    if (rc == SQLITE_ROW) return true;
    CHANGEDET_IO_CHECK(rc == SQLITE_DONE, what << ": cannot read the bag (" << sqlite3_errmsg(db) << ")");
    return false;
  }
  std::string text(int col) const {
    const auto* p = sqlite3_column_text(st_, col);
    return p ? std::string(reinterpret_cast<const char*>(p), static_cast<std::size_t>(sqlite3_column_bytes(st_, col)))
             : std::string();
  }

 private:
  sqlite3_stmt* st_ = nullptr;
};

class Db3Storage : public Storage {
 public:
  explicit Db3Storage(const std::string& file) : file_(file) {
    const int rc = sqlite3_open_v2(uri_of(file).c_str(), &db_, SQLITE_OPEN_READONLY | SQLITE_OPEN_URI, nullptr);
    if (rc != SQLITE_OK) {
      const std::string why = db_ ? sqlite3_errmsg(db_) : "out of memory";
      sqlite3_close(db_);
      throw IoError(file + ": cannot open the SQLite bag (" + why + ")");
    }
    try {
      load();
    } catch (...) {
      sqlite3_close(db_);
      throw;
    }
  }
  ~Db3Storage() override {
    read_.reset();
    sqlite3_close(db_);
  }

  const std::string& file() const override { return file_; }
  std::map<std::string, TopicInfo> topics() const override {
    std::map<std::string, TopicInfo> out;
    for (const auto& [id, t] : topics_) out[t.first] = t.second;
    return out;
  }
  std::vector<MessageRef> messages(const std::string& topic) const override {
    std::vector<MessageRef> out;
    for (const auto& [id, t] : topics_) {
      if (t.first != topic || bag::kind_of(t.second.type) == bag::Kind::Other) continue;
      Statement st(db_, "SELECT id, timestamp FROM messages WHERE topic_id = ? ORDER BY id", file_);
      sqlite3_bind_int64(st.get(), 1, id);
      while (st.step(db_, file_)) {
        MessageRef m;
        m.where = static_cast<std::uint64_t>(sqlite3_column_int64(st.get(), 0));
        m.log_time = static_cast<std::uint64_t>(sqlite3_column_int64(st.get(), 1));
        out.push_back(m);
      }
    }
    std::sort(out.begin(), out.end(), [](const MessageRef& a, const MessageRef& b) { return a.where < b.where; });
    return out;
  }
  void read(const MessageRef& m, std::vector<std::uint8_t>& out) override {
    const std::string what = file_ + ": message row " + std::to_string(m.where);
    if (!read_) read_ = std::make_unique<Statement>(db_, "SELECT data FROM messages WHERE id = ?", file_);
    sqlite3_reset(read_->get());
    sqlite3_bind_int64(read_->get(), 1, static_cast<sqlite3_int64>(m.where));
    CHANGEDET_IO_CHECK(read_->step(db_, what), what << ": no such message");
    const void* p = sqlite3_column_blob(read_->get(), 0);
    const int n = sqlite3_column_bytes(read_->get(), 0);
    out.assign(static_cast<const std::uint8_t*>(p), static_cast<const std::uint8_t*>(p) + (p ? n : 0));
    sqlite3_reset(read_->get());
  }

 private:
  void load() {
    Statement st(db_, "SELECT id, name, type, serialization_format FROM topics", file_);
    std::set<std::string> names;
    while (st.step(db_, file_)) {
      const sqlite3_int64 id = sqlite3_column_int64(st.get(), 0);
      TopicInfo t;
      const std::string name = st.text(1);
      t.type = st.text(2);
      t.encoding = st.text(3);
      CHANGEDET_IO_CHECK(!topics_.count(id), file_ << ": damaged bag (two topics of id " << id << ")");
      CHANGEDET_IO_CHECK(names.insert(name).second, file_ << ": damaged bag (two topics named " << name << ")");
      topics_[id] = {name, t};
    }
    Statement count(db_, "SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id", file_);
    while (count.step(db_, file_)) {
      const auto it = topics_.find(sqlite3_column_int64(count.get(), 0));
      if (it != topics_.end()) it->second.second.messages = static_cast<std::size_t>(sqlite3_column_int64(count.get(), 1));
    }
  }

  std::string file_;
  sqlite3* db_ = nullptr;
  std::map<sqlite3_int64, std::pair<std::string, TopicInfo>> topics_;  // id -> name, info
  std::unique_ptr<Statement> read_;
};

}  // namespace

std::unique_ptr<Storage> open_db3_storage(const std::string& file) { return std::make_unique<Db3Storage>(file); }

}  // namespace changedet::ros2
