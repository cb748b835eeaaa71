#include "changedet/core/file_storage.hpp"

#include <fstream>
#include <iterator>

#include <opencv2/core.hpp>

#include "changedet/core/check.hpp"

namespace changedet {
namespace {

// OpenCV 4.6's YAML parser (persistence_yml.cpp, parse()) spins forever when, after the
// first document has ended (a '...' line, or a '---' line less indented than it), a line
// starts with '-'. Our files hold one document: after a line that ends it, only blank and
// comment lines may follow.
void check_single_yaml_document(const std::string& text, const std::string& where) {
  bool content = false, started = false, ended = false;
  std::size_t pos = 0;
  int lineno = 0;
  while (pos < text.size()) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    ++lineno;
    std::size_t b = pos;
    while (b < end && (text[b] == ' ' || text[b] == '\t' || text[b] == '\r')) ++b;
    const bool blank = b == end || text[b] == '#';
    const bool directive = b == pos && b < end && text[b] == '%' && !content && !started;
    if (!blank && !directive) {
      CHANGEDET_IO_CHECK(!ended, where << ":" << lineno
                                       << ": only one YAML document is supported (content after the end of the first)");
      if (text.compare(b, 3, "...") == 0) {
        ended = true;
      } else if (text.compare(b, 3, "---") == 0) {
        if (content || started) {
          ended = true;
        } else {
          started = true;
          // "--- value" opens the document with content on the same line.
          std::size_t r = b + 3;
          while (r < end && (text[r] == ' ' || text[r] == '\t' || text[r] == '\r')) ++r;
          content = r < end && text[r] != '#';
        }
      } else {
        content = true;
      }
    }
    pos = end + 1;
  }
}

}  // namespace

cv::FileStorage open_file_storage(const std::string& path, const std::string& what, std::size_t max_bytes) {
  std::ifstream in(path, std::ios::binary);
  CHANGEDET_IO_CHECK(in, path << ": cannot open " << what);
  std::string text;
  char buf[65536];
  while (in.read(buf, sizeof buf) || in.gcount() > 0) {
    text.append(buf, static_cast<std::size_t>(in.gcount()));
    CHANGEDET_IO_CHECK(text.size() <= max_bytes, path << ": " << what << " is larger than " << max_bytes << " bytes");
  }
  CHANGEDET_IO_CHECK(!in.bad(), path << ": cannot read " << what);
  CHANGEDET_IO_CHECK(text.find('\0') == std::string::npos, path << ": " << what << " holds NUL bytes (not a text file)");
  std::size_t start = text.compare(0, 3, "\xEF\xBB\xBF") == 0 ? 3 : 0;  // UTF-8 byte order mark
  while (start < text.size() && (text[start] == ' ' || text[start] == '\t' || text[start] == '\r' || text[start] == '\n'))
    ++start;
  if (text.compare(start, 5, "%YAML") == 0) check_single_yaml_document(text, path);
  cv::FileStorage fs;
  try {
    fs.open(text, cv::FileStorage::READ | cv::FileStorage::MEMORY);
  } catch (const cv::Exception& e) {
    throw IoError(path + ": cannot parse " + what + ": " + e.what());
  } catch (const std::exception& e) {
    // OpenCV 4.6's YAML parser lets std::length_error out on an empty key in a nested
    // mapping (fuzz_options finding).
    throw IoError(path + ": cannot parse " + what + " (OpenCV's parser failed: " + e.what() + ")");
  }
  CHANGEDET_IO_CHECK(fs.isOpened(), path << ": cannot parse " << what);
  return fs;
}

}  // namespace changedet
