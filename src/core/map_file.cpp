#include "changedet/core/map_file.hpp"

#include <dirent.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <cerrno>
#include <cstring>
#include <mutex>
#include <random>
#include <set>

#include "changedet/core/check.hpp"
#include "changedet/core/serialize.hpp"

namespace changedet {
namespace {

constexpr char kMagic[8] = {'C', 'H', 'G', 'D', 'M', 'A', 'P', '\0'};
constexpr std::size_t kHeaderSize = 48;
constexpr std::size_t kMaxSections = 1u << 16;

// Slicing-by-8 tables: t[0] is the byte-at-a-time table of the reflected IEEE polynomial;
// t[k][b] is the CRC of byte b followed by k zero bytes, so eight bytes are folded in one step
// (about 4x the byte loop: image files and every map section are checked on read).
using CrcTables = std::array<std::array<std::uint32_t, 256>, 8>;
CrcTables make_crc_tables() {
  CrcTables t{};
  for (std::uint32_t i = 0; i < 256; ++i) {
    std::uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    t[0][i] = c;
  }
  for (std::uint32_t i = 0; i < 256; ++i)
    for (int k = 1; k < 8; ++k) t[k][i] = (t[k - 1][i] >> 8) ^ t[0][t[k - 1][i] & 0xFFu];
  return t;
}

std::uint32_t load_le32(const std::uint8_t* p) {
  return std::uint32_t(p[0]) | (std::uint32_t(p[1]) << 8) | (std::uint32_t(p[2]) << 16) | (std::uint32_t(p[3]) << 24);
}

std::string errno_text() { return std::strerror(errno); }

std::string dir_of(const std::string& path) {
  const auto slash = path.find_last_of('/');
  if (slash == std::string::npos) return ".";
  if (slash == 0) return "/";
  return path.substr(0, slash);
}

}  // namespace

std::uint32_t crc32(const void* data, std::size_t size, std::uint32_t crc) {
  static const CrcTables t = make_crc_tables();
  const auto* p = static_cast<const std::uint8_t*>(data);
  crc = ~crc;
  for (; size >= 8; size -= 8, p += 8) {
    const std::uint32_t lo = load_le32(p) ^ crc, hi = load_le32(p + 4);
    crc = t[7][lo & 0xFFu] ^ t[6][(lo >> 8) & 0xFFu] ^ t[5][(lo >> 16) & 0xFFu] ^ t[4][lo >> 24] ^
          t[3][hi & 0xFFu] ^ t[2][(hi >> 8) & 0xFFu] ^ t[1][(hi >> 16) & 0xFFu] ^ t[0][hi >> 24];
  }
  for (; size > 0; --size, ++p) crc = t[0][(crc ^ *p) & 0xFFu] ^ (crc >> 8);
  return ~crc;
}

std::size_t remove_stale_temp_files(const std::string& path) {
  const auto slash = path.find_last_of('/');
  const std::string prefix = (slash == std::string::npos ? path : path.substr(slash + 1)) + ".tmp.";
  DIR* d = ::opendir(dir_of(path).c_str());
  if (!d) return 0;
  std::vector<std::string> stale;
  while (const dirent* e = ::readdir(d)) {
    const std::string name = e->d_name;
    if (name.size() <= prefix.size() || name.compare(0, prefix.size(), prefix) != 0) continue;
    // <prefix><pid>.<rest>: the pid is all digits up to the next dot.
    const std::size_t dot = name.find('.', prefix.size());
    const std::string digits = name.substr(prefix.size(), dot == std::string::npos ? std::string::npos : dot - prefix.size());
    if (digits.empty() || digits.size() > 9 || digits.find_first_not_of("0123456789") != std::string::npos) continue;
    const pid_t pid = static_cast<pid_t>(std::stol(digits));
    if (pid <= 0 || pid == ::getpid()) continue;
    if (::kill(pid, 0) == 0 || errno != ESRCH) continue;  // running (or not ours to signal): keep
    stale.push_back(name);
  }
  ::closedir(d);
  std::size_t removed = 0;
  const std::string dir = slash == std::string::npos ? std::string() : path.substr(0, slash + 1);
  for (const auto& name : stale)
    if (::unlink((dir + name).c_str()) == 0) ++removed;
  return removed;
}

void check_writable(const std::string& path) {
  CHANGEDET_IO_CHECK(!path.empty(), "output path is empty");
  struct stat st {};
  if (::stat(path.c_str(), &st) == 0) {
    CHANGEDET_IO_CHECK(!S_ISDIR(st.st_mode), path << ": cannot write: it is a folder");
  }
  const std::string probe = path + ".tmp." + std::to_string(::getpid()) + ".probe";
  const int fd = ::open(probe.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  CHANGEDET_IO_CHECK(fd >= 0, path << ": cannot write: " << errno_text());
  ::close(fd);
  ::unlink(probe.c_str());
}

void write_file_atomically(const std::string& path, const void* data, std::size_t size) {
  CHANGEDET_CHECK(!path.empty(), "write_file_atomically: empty path");
  remove_stale_temp_files(path);
  // Unique temp name in the target's folder so rename() is atomic on the same filesystem.
  static std::atomic<unsigned> counter{0};
  std::random_device rd;
  const std::string tmp = path + ".tmp." + std::to_string(::getpid()) + "." +
                          std::to_string(counter++) + "." + std::to_string(rd() & 0xFFFFFu);
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  CHANGEDET_IO_CHECK(fd >= 0, path << ": cannot create temp file " << tmp << ": " << errno_text());
  const auto fail = [&](const std::string& what) {
    const std::string err = errno_text();
    ::close(fd);
    ::unlink(tmp.c_str());
    throw IoError(path + ": " + what + ": " + err);
  };
  const auto* p = static_cast<const std::uint8_t*>(data);
  std::size_t done = 0;
  while (done < size) {
    const ssize_t n = ::write(fd, p + done, size - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) fail("write failed");
    done += static_cast<std::size_t>(n);
  }
  if (::fsync(fd) != 0) fail("fsync failed");
  if (::close(fd) != 0) {
    const std::string err = errno_text();
    ::unlink(tmp.c_str());
    throw IoError(path + ": close failed: " + err);
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    const std::string err = errno_text();
    ::unlink(tmp.c_str());
    throw IoError(path + ": rename from temp file failed: " + err);
  }
  // Make the rename itself durable.
  const int dfd = ::open(dir_of(path).c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::fsync(dfd);
    ::close(dfd);
  }
}

// ---------------------------------------------------------------------------------------
// Writer

void MapFileWriter::add_section(const std::string& name, std::vector<std::uint8_t> bytes) {
  CHANGEDET_CHECK(!name.empty() && name.size() <= 255,
                  "map section name must have 1..255 bytes, got '" << name << "'");
  for (auto& s : sections_) {
    if (s.first == name) {
      s.second = std::move(bytes);
      return;
    }
  }
  CHANGEDET_CHECK(sections_.size() < kMaxSections, "too many map sections");
  sections_.emplace_back(name, std::move(bytes));
}

bool MapFileWriter::has_section(const std::string& name) const {
  for (const auto& s : sections_)
    if (s.first == name) return true;
  return false;
}

std::vector<std::string> MapFileWriter::section_names() const {
  std::vector<std::string> out;
  for (const auto& s : sections_) out.push_back(s.first);
  return out;
}

void MapFileWriter::write(const std::string& path) const {
  std::vector<std::uint8_t> file(kHeaderSize, 0);
  ByteWriter table;
  for (const auto& [name, bytes] : sections_) {
    while (file.size() % 8) file.push_back(0);
    const std::uint64_t offset = file.size();
    file.insert(file.end(), bytes.begin(), bytes.end());
    table.put<std::uint16_t>(static_cast<std::uint16_t>(name.size()));
    table.put_bytes(name.data(), name.size());
    table.put_u64(offset);
    table.put_u64(bytes.size());
    table.put_u32(crc32(bytes.data(), bytes.size()));
  }
  while (file.size() % 8) file.push_back(0);
  const std::uint64_t table_offset = file.size();
  const auto& tb = table.bytes();
  file.insert(file.end(), tb.begin(), tb.end());

  ByteWriter header;
  header.put_bytes(kMagic, 8);
  header.put_u32(kFormatVersion);
  header.put_u32(static_cast<std::uint32_t>(sections_.size()));
  header.put_u64(table_offset);
  header.put_u64(tb.size());
  header.put_u32(crc32(tb.data(), tb.size()));
  header.put_u32(0);
  header.put_u32(crc32(header.bytes().data(), 40));
  header.put_u32(0);
  std::memcpy(file.data(), header.bytes().data(), kHeaderSize);
  write_file_atomically(path, file.data(), file.size());
}

// ---------------------------------------------------------------------------------------
// Reader

struct MapFileReader::Verified {
  std::mutex mutex;
  std::set<std::string> done;
};

MapFileReader::MapFileReader(const std::string& path) : path_(path), verified_(new Verified) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  CHANGEDET_IO_CHECK(fd >= 0, path << ": cannot open map file: " << errno_text());
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    throw IoError(path + ": not a regular file");
  }
  file_size_ = static_cast<std::uint64_t>(st.st_size);
  if (file_size_ < kHeaderSize) {
    ::close(fd);
    throw IoError(path + ": not a changedet map (file of " + std::to_string(file_size_) +
                  " bytes is shorter than the 48-byte header)");
  }
  void* m = ::mmap(nullptr, file_size_, PROT_READ, MAP_PRIVATE, fd, 0);
  ::close(fd);
  CHANGEDET_IO_CHECK(m != MAP_FAILED, path << ": mmap failed: " << errno_text());
  base_ = static_cast<const std::uint8_t*>(m);

  try {
    CHANGEDET_IO_CHECK(std::memcmp(base_, kMagic, 8) == 0,
                       path << ": not a changedet map (wrong magic)");
    ByteReader h(base_ + 8, kHeaderSize - 8, path + ": header");
    version_ = h.get_u32();
    const std::uint32_t count = h.get_u32();
    const std::uint64_t table_offset = h.get_u64();
    const std::uint64_t table_size = h.get_u64();
    const std::uint32_t table_crc = h.get_u32();
    h.get_u32();
    const std::uint32_t header_crc = h.get_u32();
    CHANGEDET_IO_CHECK(header_crc == crc32(base_, 40), path << ": header CRC mismatch (corrupt header)");
    CHANGEDET_IO_CHECK(version_ >= 1 && version_ <= MapFileWriter::kFormatVersion,
                       path << ": map format version " << version_
                            << " is not supported (this build reads up to version "
                            << MapFileWriter::kFormatVersion << "; upgrade changedet)");
    CHANGEDET_IO_CHECK(table_offset >= kHeaderSize && table_offset <= file_size_ &&
                           table_size <= file_size_ - table_offset,
                       path << ": truncated (section table at " << table_offset << "+" << table_size
                            << " lies beyond the file's " << file_size_ << " bytes)");
    CHANGEDET_IO_CHECK(crc32(base_ + table_offset, table_size) == table_crc,
                       path << ": section table CRC mismatch (corrupt table)");
    ByteReader t(base_ + table_offset, table_size, path + ": section table");
    CHANGEDET_IO_CHECK(count <= table_size / 22, path << ": section count " << count
                                                      << " does not fit the table");
    for (std::uint32_t i = 0; i < count; ++i) {
      MapSectionInfo s;
      const auto len = t.get<std::uint16_t>();
      CHANGEDET_IO_CHECK(len <= t.remaining(), path << ": section " << i << " has a " << len
                                                    << "-byte name beyond the table (corrupt table)");
      s.name.resize(len);
      t.get_bytes(s.name.data(), len);
      s.offset = t.get_u64();
      s.size = t.get_u64();
      s.crc = t.get_u32();
      CHANGEDET_IO_CHECK(s.offset >= kHeaderSize && s.offset <= table_offset &&
                             s.size <= table_offset - s.offset,
                         path << ": section '" << s.name << "' at " << s.offset << "+" << s.size
                              << " lies outside the data area (truncated or corrupt)");
      CHANGEDET_IO_CHECK(by_name_.emplace(s.name, sections_.size()).second,
                         path << ": duplicate section '" << s.name << "'");
      sections_.push_back(std::move(s));
    }
    t.expect_end();
  } catch (...) {
    ::munmap(const_cast<std::uint8_t*>(base_), file_size_);
    base_ = nullptr;
    throw;
  }
}

MapFileReader::~MapFileReader() {
  if (base_) ::munmap(const_cast<std::uint8_t*>(base_), file_size_);
}

bool MapFileReader::has_section(const std::string& name) const { return by_name_.count(name) > 0; }

const MapSectionInfo& MapFileReader::info(const std::string& name) const {
  const auto it = by_name_.find(name);
  CHANGEDET_IO_CHECK(it != by_name_.end(), path_ << ": map has no section '" << name << "'");
  return sections_[it->second];
}

MapFileReader::View MapFileReader::view(const std::string& name) const {
  const MapSectionInfo& s = info(name);
  View v{base_ + s.offset, static_cast<std::size_t>(s.size)};
  {
    std::lock_guard<std::mutex> lock(verified_->mutex);
    if (verified_->done.count(name)) return v;
  }
  CHANGEDET_IO_CHECK(crc32(v.data, v.size) == s.crc,
                     path_ << ": section '" << name << "' CRC mismatch (corrupt data)");
  std::lock_guard<std::mutex> lock(verified_->mutex);
  verified_->done.insert(name);
  return v;
}

std::vector<std::uint8_t> MapFileReader::read(const std::string& name) const {
  const View v = view(name);
  return std::vector<std::uint8_t>(v.data, v.data + v.size);
}

void MapFileReader::verify_all() const {
  for (const auto& s : sections_) view(s.name);
}

}  // namespace changedet
