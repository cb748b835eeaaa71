// Helpers shared by the egomotion sources (not installed).
#pragma once

#include <opencv2/core.hpp>

namespace changedet::detail {

/// 8-bit gray view or copy of a 1/3/4-channel uint8 image; throws std::invalid_argument.
cv::Mat to_gray(const cv::Mat& image, const char* what);
/// Grey-level standard deviation below min_stddev.
bool is_blank(const cv::Mat& gray, double min_stddev);

}  // namespace changedet::detail
