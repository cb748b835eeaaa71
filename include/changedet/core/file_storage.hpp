// Reading OpenCV FileStorage files (YAML or JSON: options and config files) without
// trusting OpenCV's parsers with arbitrary text: the file is read and checked first for
// what OpenCV 4.6's parsers cannot handle (fuzz_options found an endless loop), then
// parsed from memory. Every failure is an IoError naming the file.
#pragma once

#include <cstddef>
#include <string>

#include <opencv2/core/persistence.hpp>

namespace changedet {

/// Opens a YAML or JSON file `path` for reading as a cv::FileStorage. `what` names the
/// file's role in errors ("options file"). Rejected with IoError: a missing or unreadable
/// file, more than `max_bytes`, NUL bytes, XML (OpenCV 4.6's XML parser crashes on truncated
/// tags), a YAML text in another layout than the one OpenCV writes (one document whose top
/// level is a block mapping or list in column 0; OpenCV 4.6's parser loops forever on some
/// others), and anything cv::FileStorage cannot parse (including non-OpenCV exceptions its
/// parser lets out). JSON texts go to OpenCV's parser unchecked.
cv::FileStorage open_file_storage(const std::string& path, const std::string& what,
                                  std::size_t max_bytes = std::size_t(1) << 20);

}  // namespace changedet
