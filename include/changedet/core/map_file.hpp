// The view-sequence map container: one versioned, little-endian binary file with a
// table of named sections, each with its offset, size and CRC-32. Components add their
// own sections without knowing of each other.
//
// Layout (all integers little-endian):
//   header (48 bytes): magic "CHGDMAP\0", u32 format version, u32 section count,
//                      u64 table offset, u64 table size, u32 table CRC-32,
//                      u32 reserved (0), u32 header CRC-32 over the first 40 bytes,
//                      u32 reserved (0)
//   section payloads, each 8-byte aligned
//   table: per section u16 name length, name bytes, u64 offset, u64 size, u32 CRC-32
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace changedet {

/// CRC-32 (IEEE 802.3, as zlib) of a byte range; `crc` continues a previous value.
std::uint32_t crc32(const void* data, std::size_t size, std::uint32_t crc = 0);

/// Writes a whole file atomically: a temp file `<path>.tmp.<pid>.<n>.<r>` in the same folder,
/// fsync, rename, fsync of the folder. On any error the temp file is removed and the target
/// is untouched; a writer killed mid-way leaves the old file intact and its temp behind, which
/// the next write of the same path removes (remove_stale_temp_files).
void write_file_atomically(const std::string& path, const void* data, std::size_t size);

/// Removes the temp files `<path>.tmp.<pid>.*` of writers that are gone: those whose <pid> is
/// no running process of this machine (kill(pid, 0) fails with ESRCH). Temps of running
/// processes (this one included) are kept. Returns how many were removed; errors are ignored
/// (a folder that cannot be listed removes nothing).
std::size_t remove_stale_temp_files(const std::string& path);

/// Throws IoError naming the path unless a file can be created at `path` (the folder exists
/// and is writable, and `path` is not a folder). Nothing is left behind; an existing file is
/// not modified. For programs that should fail before a long computation, not after it.
void check_writable(const std::string& path);

/// Collects named sections, then writes them as one map file atomically.
class MapFileWriter {
 public:
  static constexpr std::uint32_t kFormatVersion = 1;

  /// Adds (or replaces) a section. Names: 1..255 bytes.
  void add_section(const std::string& name, std::vector<std::uint8_t> bytes);
  bool has_section(const std::string& name) const;
  std::vector<std::string> section_names() const;
  /// Writes the file atomically (temp file + fsync + rename). Throws IoError.
  void write(const std::string& path) const;

 private:
  std::vector<std::pair<std::string, std::vector<std::uint8_t>>> sections_;
};

/// A section's place in a map file.
struct MapSectionInfo {
  std::string name;
  std::uint64_t offset = 0;
  std::uint64_t size = 0;
  std::uint32_t crc = 0;
};

/// Opens a map file by memory mapping it; validates header and section table at once
/// and each section's CRC when it is first read. Errors (IoError) name the file and,
/// where it applies, the section.
class MapFileReader {
 public:
  explicit MapFileReader(const std::string& path);
  ~MapFileReader();
  MapFileReader(const MapFileReader&) = delete;
  MapFileReader& operator=(const MapFileReader&) = delete;

  const std::string& path() const { return path_; }
  std::uint32_t format_version() const { return version_; }
  std::uint64_t file_size() const { return file_size_; }
  const std::vector<MapSectionInfo>& sections() const { return sections_; }
  bool has_section(const std::string& name) const;
  const MapSectionInfo& info(const std::string& name) const;

  /// A view of a section's bytes inside the mapping, CRC-checked on first access.
  /// Valid while the reader lives. Thread-safe.
  struct View {
    const std::uint8_t* data = nullptr;
    std::size_t size = 0;
  };
  View view(const std::string& name) const;
  /// A copy of a section's bytes.
  std::vector<std::uint8_t> read(const std::string& name) const;
  /// Checks every section's CRC; throws on the first bad one.
  void verify_all() const;

 private:
  std::string path_;
  std::uint32_t version_ = 0;
  std::uint64_t file_size_ = 0;
  const std::uint8_t* base_ = nullptr;
  std::vector<MapSectionInfo> sections_;
  std::map<std::string, std::size_t> by_name_;
  struct Verified;
  std::unique_ptr<Verified> verified_;
};

}  // namespace changedet
