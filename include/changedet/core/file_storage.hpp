// Reading OpenCV FileStorage files (YAML, JSON, XML: options and config files) without
// trusting OpenCV's parsers with arbitrary text: the file is read and checked first for
// what OpenCV 4.6's parsers cannot handle (fuzz_options found an endless loop), then
// parsed from memory. Every failure is an IoError naming the file.
#pragma once

#include <cstddef>
#include <string>

#include <opencv2/core/persistence.hpp>

namespace changedet {

/// Opens `path` for reading as a cv::FileStorage. `what` names the file's role in errors
/// ("options file"). Rejected with IoError: a missing or unreadable file, more than
/// `max_bytes`, NUL bytes, a YAML text with more than one document (OpenCV 4.6 loops forever
/// on some: a '-' line after a '...' or '---' that ends the first document), and anything
/// cv::FileStorage cannot parse.
cv::FileStorage open_file_storage(const std::string& path, const std::string& what,
                                  std::size_t max_bytes = std::size_t(1) << 20);

}  // namespace changedet
