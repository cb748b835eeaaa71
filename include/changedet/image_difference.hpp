// Image-difference baselines (QUALITY.md "Baselines"): what a user could pick instead of a
// map of features. Both give a per-pixel change map of the query, read at feature points.
//   flow_difference:   register each reference onto the query by dense optical flow (DIS),
//                      |grey difference| smoothed, minimum over references.
//   median_background: the per-pixel median of a static camera's map frames, |query - it|
//                      smoothed.
#pragma once

#include <vector>

#include <opencv2/core.hpp>

#include "changedet/core.hpp"

namespace changedet::imgdiff {

struct DifferenceOptions {
  double sigma = 3.0;  ///< Gaussian smoothing of |difference|, pixels
  void check() const;
};

/// Grey uint8 version of a 1/3/4-channel uint8 image (check_image's rules).
cv::Mat to_grey(const cv::Mat& image, const char* what);

/// |query - warp(reference)| for each reference, where the warp is OpenCV's DIS optical flow
/// (preset MEDIUM) from the query to the reference, applied with remap (linear, replicate
/// border); smoothed by a Gaussian of `sigma`; the per-pixel minimum over references.
/// References of another size are resized to the query's first. CV_32F, query-sized, grey
/// levels. No references: throws.
cv::Mat flow_difference(const cv::Mat& query, const std::vector<cv::Mat>& references,
                        const DifferenceOptions& options = {});

/// Per-pixel median of the frames' grey images (all one size; at least one).
cv::Mat median_background(const std::vector<cv::Mat>& frames);

/// |query - background| smoothed by `sigma` (CV_32F). The background is resized to the
/// query's size when they differ.
cv::Mat background_difference(const cv::Mat& query, const cv::Mat& background, const DifferenceOptions& options = {});

/// Whether frames look like one static viewpoint: the mean |frame - median| over the
/// frames, in grey levels, is at most `max_mean_difference` (a moving camera differs by
/// tens of grey levels nearly everywhere; a static one only where objects move).
bool is_static_viewpoint(const std::vector<cv::Mat>& frames, const cv::Mat& median, double max_mean_difference = 12.0,
                         double* mean_difference = nullptr);

/// Values of a CV_32F map at points (bilinear; points outside are clamped to the border).
std::vector<float> sample(const cv::Mat& map, const std::vector<cv::Point2f>& points);

}  // namespace changedet::imgdiff
