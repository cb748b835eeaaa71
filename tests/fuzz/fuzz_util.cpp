#include "fuzz_util.hpp"

#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>

#include <opencv2/core.hpp>
#include <opencv2/core/utils/logger.hpp>

#include "changedet/core/map_file.hpp"

namespace changedet::fuzz {
namespace fs = std::filesystem;

namespace {

std::string& temp_dir_storage() {
  static std::string dir;
  return dir;
}

void remove_temp_dir() {
  const std::string& d = temp_dir_storage();
  if (d.empty()) return;
  std::error_code ec;
  fs::remove_all(d, ec);
}

std::uint32_t get_u32(const std::uint8_t* p) {
  return std::uint32_t(p[0]) | std::uint32_t(p[1]) << 8 | std::uint32_t(p[2]) << 16 | std::uint32_t(p[3]) << 24;
}
std::uint64_t get_u64(const std::uint8_t* p) { return std::uint64_t(get_u32(p)) | std::uint64_t(get_u32(p + 4)) << 32; }
void put_u32(std::uint8_t* p, std::uint32_t v) {
  for (int k = 0; k < 4; ++k) p[k] = static_cast<std::uint8_t>(v >> (8 * k));
}

}  // namespace

void init() {
  static bool done = false;
  if (done) return;
  done = true;
  cv::setNumThreads(0);
  cv::utils::logging::setLogLevel(cv::utils::logging::LOG_LEVEL_SILENT);
}

const std::string& temp_dir() {
  std::string& d = temp_dir_storage();
  if (d.empty()) {
    const char* base = std::getenv("TMPDIR");
    std::string tmpl = std::string(base && *base ? base : "/tmp") + "/changedet-fuzz-XXXXXX";
    std::vector<char> buf(tmpl.begin(), tmpl.end());
    buf.push_back('\0');
    if (!::mkdtemp(buf.data())) {
      std::perror("changedet fuzz: mkdtemp");
      std::abort();
    }
    d = buf.data();
    std::atexit(remove_temp_dir);
  }
  return d;
}

void clear_temp_dir() {
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(temp_dir(), ec)) fs::remove_all(e.path(), ec);
}

std::string write_temp_file(const std::string& name, const void* data, std::size_t size) {
  if (name.empty() || name.find('/') != std::string::npos || name == "." || name == "..")
    fail("write_temp_file: bad name '" + name + "'");
  const std::string path = temp_dir() + "/" + name;
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(static_cast<const char*>(data), static_cast<std::streamsize>(size));
  if (!out) fail("write_temp_file: cannot write " + path);
  return path;
}

std::string write_temp_file(const std::string& name, const std::string& text) {
  return write_temp_file(name, text.data(), text.size());
}

void fail(const std::string& what) {
  std::fprintf(stderr, "changedet fuzz finding: %s\n", what.c_str());
  std::fflush(stderr);
  std::abort();
}

std::vector<std::pair<std::string, std::string>> split_parts(const std::string& text) {
  std::vector<std::pair<std::string, std::string>> parts;
  parts.emplace_back("", "");
  std::size_t pos = 0;
  while (pos < text.size()) {
    std::size_t end = text.find('\n', pos);
    const std::size_t next = end == std::string::npos ? text.size() : end + 1;
    if (end == std::string::npos) end = text.size();
    if (text.compare(pos, 3, "@@ ") == 0) {
      std::string name = text.substr(pos + 3, end - pos - 3);
      while (!name.empty() && (name.back() == '\r' || name.back() == ' ')) name.pop_back();
      parts.emplace_back(std::move(name), "");
    } else {
      parts.back().second.append(text, pos, next - pos);
    }
    pos = next;
  }
  return parts;
}

std::string join_parts(const std::vector<std::pair<std::string, std::string>>& parts) {
  std::string out;
  for (const auto& [name, body] : parts) {
    out += "@@ " + name + "\n" + body;
    if (!body.empty() && body.back() != '\n') out += '\n';
  }
  return out;
}

std::vector<std::pair<std::string, std::vector<std::uint8_t>>> parse_section_list(const std::uint8_t* data,
                                                                                   std::size_t size) {
  std::vector<std::pair<std::string, std::vector<std::uint8_t>>> out;
  std::size_t pos = 0;
  while (pos < size) {
    const std::size_t len = data[pos++];
    if (len > size - pos) break;
    std::string name(reinterpret_cast<const char*>(data + pos), len);
    pos += len;
    if (size - pos < 4) break;
    std::size_t n = get_u32(data + pos);
    pos += 4;
    n = std::min(n, size - pos);
    if (!name.empty()) out.emplace_back(std::move(name), std::vector<std::uint8_t>(data + pos, data + pos + n));
    pos += n;
  }
  return out;
}

std::vector<std::uint8_t> make_section_list(
    const std::vector<std::pair<std::string, std::vector<std::uint8_t>>>& sections) {
  std::vector<std::uint8_t> out;
  for (const auto& [name, bytes] : sections) {
    if (name.empty() || name.size() > 255) fail("make_section_list: bad section name '" + name + "'");
    out.push_back(static_cast<std::uint8_t>(name.size()));
    out.insert(out.end(), name.begin(), name.end());
    std::uint8_t n[4];
    put_u32(n, static_cast<std::uint32_t>(bytes.size()));
    out.insert(out.end(), n, n + 4);
    out.insert(out.end(), bytes.begin(), bytes.end());
  }
  return out;
}

void repair_map_crcs(std::vector<std::uint8_t>& f) {
  // Layout: see include/changedet/core/map_file.hpp.
  constexpr std::size_t kHeader = 48;
  if (f.size() < kHeader || std::memcmp(f.data(), "CHGDMAP\0", 8) != 0) return;
  const std::uint32_t count = get_u32(f.data() + 12);
  const std::uint64_t table_offset = get_u64(f.data() + 16);
  const std::uint64_t table_size = get_u64(f.data() + 24);
  if (table_offset <= f.size() && table_size <= f.size() - table_offset) {
    // Section entries: u16 name length, name, u64 offset, u64 size, u32 CRC.
    std::size_t pos = static_cast<std::size_t>(table_offset);
    const std::size_t end = pos + static_cast<std::size_t>(table_size);
    for (std::uint32_t i = 0; i < count && end - pos >= 2; ++i) {
      const std::size_t len = std::size_t(f[pos]) | std::size_t(f[pos + 1]) << 8;
      if (end - pos - 2 < len + 20) break;
      pos += 2 + len;
      const std::uint64_t off = get_u64(f.data() + pos);
      const std::uint64_t sz = get_u64(f.data() + pos + 8);
      if (off <= f.size() && sz <= f.size() - off)
        put_u32(f.data() + pos + 16, crc32(f.data() + off, static_cast<std::size_t>(sz)));
      pos += 20;
    }
    put_u32(f.data() + 32, crc32(f.data() + table_offset, static_cast<std::size_t>(table_size)));
  }
  put_u32(f.data() + 40, crc32(f.data(), 40));
}

}  // namespace changedet::fuzz

// libFuzzer calls this once before the first input (replay_main.cpp too).
extern "C" int LLVMFuzzerInitialize(int* /*argc*/, char*** /*argv*/) {
  changedet::fuzz::init();
  return 0;
}
