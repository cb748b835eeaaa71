#include "changedet/core/file_storage.hpp"

#include <algorithm>
#include <fstream>
#include <iterator>

#include <opencv2/core.hpp>

#include "changedet/core/check.hpp"

namespace changedet {
namespace {

// OpenCV 4.6's YAML parser (persistence_yml.cpp, parse()) spins forever when its first
// document ends before the end of the text and a line starting with '-' follows: after the
// first document it skips three characters, whatever they are, and then finds no way past
// the '-'. A document ends early at a '...' line, and at any line less indented than its top
// level (fuzz_options found both, e.g. " -R" then ")--" then "- 2"). We accept the layout
// OpenCV writes, which cannot end early: the top level starts in column 0 as a block mapping
// or list (not '{' or '[', not on the '---' line); at most one '---', before it; after a
// '...' only blank and comment lines.
void check_yaml_layout(const std::string& text, const std::string& where) {
  bool content = false, started = false, ended = false;
  std::size_t pos = 0;
  int lineno = 0;
  const auto fail = [&](const char* what) {
    throw IoError(where + ":" + std::to_string(lineno) + ": " + what +
                  " (only one YAML document, its top level a block mapping in column 0)");
  };
  while (pos < text.size()) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    ++lineno;
    std::size_t b = pos;
    while (b < end && (text[b] == ' ' || text[b] == '\t' || text[b] == '\r')) ++b;
    const bool blank = b == end || text[b] == '#';
    const bool directive = b == pos && b < end && text[b] == '%' && !content && !started;
    if (!blank && !directive) {
      if (ended) fail("content after the end of the document");
      const bool dashes = text.compare(b, 3, "---") == 0;
      if (text.compare(b, 3, "...") == 0) {
        ended = true;
      } else if (dashes && !content && !started) {
        started = true;
        std::size_t r = b + 3;
        while (r < end && (text[r] == ' ' || text[r] == '\t' || text[r] == '\r')) ++r;
        if (r < end && text[r] != '#') fail("content on the '---' line");
      } else if (dashes && (content || started) && b == pos) {
        fail("a second document");
      } else if (!content) {
        if (b != pos) fail("the top level is indented");
        if (text[b] == '{' || text[b] == '[') fail("the top level is a flow collection");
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
  // OpenCV 4.6's XML parser dereferences a null pointer on a truncated tag ("<?xml version=",
  // fuzz_options finding) and reads past its buffer elsewhere (its own FIXIT notes): XML is
  // not passed to it at all.
  CHANGEDET_IO_CHECK(text.compare(start, 1, "<") != 0,
                     path << ": XML " << what << "s are not read (OpenCV's XML parser is not safe on malformed "
                          << "files); write it as YAML or JSON");
  // OpenCV 4.6's base64 reader (FileStorage::Impl::parseBase64, behind "$base64$" strings in
  // JSON and YAML and YAML's !!binary / !^binary tags) never returns on some malformed
  // blocks (fuzz_options finding, CI run of f44c03d: an unterminated "$base64$" string
  // followed by spaces and a number, 47 bytes). Options files hold no binary blocks, so
  // none is passed to it.
  for (const char* marker : {"$base64$", "!!binary", "!^binary"}) {
    const std::size_t at = text.find(marker);
    CHANGEDET_IO_CHECK(at == std::string::npos,
                       path << ":" << 1 + std::count(text.begin(), text.begin() + static_cast<std::ptrdiff_t>(at), '\n')
                            << ": " << what << "s hold no binary blocks ('" << marker
                            << "' is not read: OpenCV's base64 reader is not safe on malformed blocks)");
  }
  if (text.compare(start, 5, "%YAML") == 0) check_yaml_layout(text, path);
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
