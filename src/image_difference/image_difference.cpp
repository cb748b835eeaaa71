// Image-difference baselines: flow-registered difference and median background.
#include <algorithm>
#include <cmath>

#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "changedet/image_difference.hpp"

namespace changedet::imgdiff {

void DifferenceOptions::check() const {
  CHANGEDET_CHECK(std::isfinite(sigma) && sigma >= 0 && sigma <= 100,
                  "DifferenceOptions.sigma must be in [0, 100] pixels, got " << sigma);
}

cv::Mat to_grey(const cv::Mat& image, const char* what) {
  check_image(image, what);
  cv::Mat g;
  if (image.channels() == 1) g = image;
  else if (image.channels() == 3) cv::cvtColor(image, g, cv::COLOR_BGR2GRAY);
  else cv::cvtColor(image, g, cv::COLOR_BGRA2GRAY);
  return g;
}

namespace {
cv::Mat smoothed_abs_difference(const cv::Mat& a8, const cv::Mat& b8, double sigma) {
  cv::Mat a, b, d;
  a8.convertTo(a, CV_32F);
  b8.convertTo(b, CV_32F);
  cv::absdiff(a, b, d);
  if (sigma > 0) cv::GaussianBlur(d, d, cv::Size(), sigma, sigma, cv::BORDER_REPLICATE);
  return d;
}
}  // namespace

cv::Mat flow_difference(const cv::Mat& query, const std::vector<cv::Mat>& references, const DifferenceOptions& options) {
  options.check();
  CHANGEDET_CHECK(!references.empty(), "flow_difference: no reference images");
  const cv::Mat q = to_grey(query, "flow_difference: query");
  cv::Mat best;
  for (std::size_t r = 0; r < references.size(); ++r) {
    cv::Mat ref = to_grey(references[r], "flow_difference: reference");
    if (ref.size() != q.size()) cv::resize(ref, ref, q.size(), 0, 0, cv::INTER_AREA);
    // Flow from the query to the reference: query pixel p sees reference pixel p + flow(p).
    cv::Ptr<cv::DISOpticalFlow> dis = cv::DISOpticalFlow::create(cv::DISOpticalFlow::PRESET_MEDIUM);
    cv::Mat flow;
    dis->calc(q, ref, flow);
    cv::Mat map(q.size(), CV_32FC2);
    for (int y = 0; y < q.rows; ++y) {
      const cv::Point2f* f = flow.ptr<cv::Point2f>(y);
      cv::Point2f* m = map.ptr<cv::Point2f>(y);
      for (int x = 0; x < q.cols; ++x) m[x] = cv::Point2f(x + f[x].x, y + f[x].y);
    }
    cv::Mat warped;
    cv::remap(ref, warped, map, cv::noArray(), cv::INTER_LINEAR, cv::BORDER_REPLICATE);
    const cv::Mat d = smoothed_abs_difference(q, warped, options.sigma);
    if (best.empty()) best = d;
    else cv::min(best, d, best);
  }
  return best;
}

cv::Mat median_background(const std::vector<cv::Mat>& frames) {
  CHANGEDET_CHECK(!frames.empty(), "median_background: no frames");
  std::vector<cv::Mat> grey;
  for (const cv::Mat& f : frames) {
    grey.push_back(to_grey(f, "median_background: frame"));
    CHANGEDET_CHECK(grey.back().size() == grey.front().size(),
                    "median_background: frames of " << grey.front().cols << "x" << grey.front().rows << " and "
                                                    << grey.back().cols << "x" << grey.back().rows);
  }
  cv::Mat out(grey[0].size(), CV_8U);
  const std::size_t n = grey.size();
  cv::parallel_for_(cv::Range(0, out.rows), [&](const cv::Range& rg) {
    std::vector<int> hist(256);
    for (int y = rg.start; y < rg.end; ++y) {
      std::vector<const std::uint8_t*> rows(n);
      for (std::size_t k = 0; k < n; ++k) rows[k] = grey[k].ptr<std::uint8_t>(y);
      std::uint8_t* o = out.ptr<std::uint8_t>(y);
      for (int x = 0; x < out.cols; ++x) {
        std::fill(hist.begin(), hist.end(), 0);
        for (std::size_t k = 0; k < n; ++k) ++hist[rows[k][x]];
        // The lower median: the smallest v with at least half the frames <= v.
        std::size_t seen = 0;
        int v = 0;
        while ((seen += hist[v]) * 2 < n) ++v;
        o[x] = static_cast<std::uint8_t>(v);
      }
    }
  });
  return out;
}

cv::Mat background_difference(const cv::Mat& query, const cv::Mat& background, const DifferenceOptions& options) {
  options.check();
  const cv::Mat q = to_grey(query, "background_difference: query");
  cv::Mat b = to_grey(background, "background_difference: background");
  if (b.size() != q.size()) cv::resize(b, b, q.size(), 0, 0, cv::INTER_AREA);
  return smoothed_abs_difference(q, b, options.sigma);
}

bool is_static_viewpoint(const std::vector<cv::Mat>& frames, const cv::Mat& median, double max_mean_difference,
                         double* mean_difference) {
  CHANGEDET_CHECK(!frames.empty(), "is_static_viewpoint: no frames");
  const cv::Mat m = to_grey(median, "is_static_viewpoint: median");
  double sum = 0;
  for (const cv::Mat& f : frames) {
    const cv::Mat g = to_grey(f, "is_static_viewpoint: frame");
    CHANGEDET_CHECK(g.size() == m.size(), "is_static_viewpoint: a frame is " << g.cols << "x" << g.rows
                                                                             << ", the median " << m.cols << "x" << m.rows);
    cv::Mat d;
    cv::absdiff(g, m, d);
    sum += cv::mean(d)[0];
  }
  const double mean = sum / frames.size();
  if (mean_difference) *mean_difference = mean;
  return mean <= max_mean_difference;
}

std::vector<float> sample(const cv::Mat& map, const std::vector<cv::Point2f>& points) {
  CHANGEDET_CHECK(map.type() == CV_32F && !map.empty(), "imgdiff::sample: expected a non-empty CV_32F map");
  std::vector<float> out;
  out.reserve(points.size());
  const float xmax = static_cast<float>(map.cols - 1), ymax = static_cast<float>(map.rows - 1);
  for (const cv::Point2f& p : points) {
    CHANGEDET_CHECK(std::isfinite(p.x) && std::isfinite(p.y), "imgdiff::sample: point (" << p.x << ", " << p.y << ") is not finite");
    const float x = std::clamp(p.x, 0.0f, xmax), y = std::clamp(p.y, 0.0f, ymax);
    const int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
    const int x1 = std::min(x0 + 1, map.cols - 1), y1 = std::min(y0 + 1, map.rows - 1);
    const float ax = x - x0, ay = y - y0;
    const float v = (1 - ay) * ((1 - ax) * map.at<float>(y0, x0) + ax * map.at<float>(y0, x1)) +
                    ay * ((1 - ax) * map.at<float>(y1, x0) + ax * map.at<float>(y1, x1));
    out.push_back(v);
  }
  return out;
}

}  // namespace changedet::imgdiff
