// Helpers shared by the C++ tests: where the real data lives, temp folders.
#pragma once

#include <catch2/catch.hpp>

#include <filesystem>
#include <string>

namespace changedet::test {

inline std::string shared_data(const std::string& rel) {
  return std::string(CHANGEDET_SHARED_DATA_DIR) + "/" + rel;
}
inline std::string opencv_data(const std::string& rel) {
  return std::string(CHANGEDET_OPENCV_DATA_DIR) + "/" + rel;
}
inline std::string onnx_data(const std::string& rel) {
  return std::string(CHANGEDET_ONNX_DATA_DIR) + "/" + rel;
}

/// A fresh, empty folder under the build tree for one test.
inline std::string temp_dir(const std::string& name) {
  namespace fs = std::filesystem;
  const fs::path p = fs::path(CHANGEDET_TEST_TMP_DIR) / name;
  fs::remove_all(p);
  fs::create_directories(p);
  return p.string();
}

}  // namespace changedet::test

/// Skips the rest of a test case with a message when `path` is absent (Catch2 v2 has no SKIP).
#define CHANGEDET_REQUIRE_DATA(path)                                          \
  do {                                                                        \
    if (!std::filesystem::exists(path)) {                                     \
      WARN("skipped: test data not found at " << (path));                     \
      return;                                                                 \
    }                                                                         \
  } while (0)
