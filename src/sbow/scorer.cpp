// The likelihood of change L(f) = min over f^ in A(f) of d(f, f^) * (1 + M(f, f^)), and the
// heatmap overlay of L on the query image.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/sbow.hpp"

namespace changedet::sbow {

void ScorerOptions::check() const {
  CHANGEDET_CHECK(k >= 1 && k <= 1000, "ScorerOptions.k (K) must be in [1, 1000], got " << k);
}

namespace {
double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}
}  // namespace

std::vector<FeatureScore> score(const ImageFeatures& query, const std::vector<const ImageFeatures*>& references,
                                const MotionAnomalyTest* prior, const ScorerOptions& options, ScoreStats* stats) {
  const auto t0 = std::chrono::steady_clock::now();
  options.check();
  query.check();
  const bool apply_prior = prior != nullptr && options.use_motion_prior;
  if (apply_prior) {
    CHANGEDET_CHECK(query.image_width > 0,
                    "score: the query's image_width must be set when a motion prior is used, got " << query.image_width);
  }
  const int bits = query.codes.bits();
  std::vector<std::size_t> offset;  // first feature of each reference in the concatenation
  std::vector<float> scale_x, scale_y;  // reference pixels -> query pixels
  BinaryCodes all(bits > 0 ? bits : 128, 0);
  std::size_t total = 0;
  for (std::size_t r = 0; r < references.size(); ++r) {
    const ImageFeatures* ref = references[r];
    CHANGEDET_CHECK(ref != nullptr, "score: reference " << r << " is null");
    ref->check();
    // The motion prior compares the query's positions with the reference's: a reference from
    // an image of another size has its positions scaled to the query's image first.
    scale_x.push_back(ref->image_width > 0 && query.image_width > 0 ? float(query.image_width) / ref->image_width : 1.f);
    scale_y.push_back(ref->image_height > 0 && query.image_height > 0 ? float(query.image_height) / ref->image_height
                                                                      : 1.f);
    CHANGEDET_CHECK(ref->empty() || query.empty() || ref->codes.bits() == bits,
                    "score: reference " << r << " (frame " << ref->frame << ") has " << ref->codes.bits()
                                        << "-bit codes, the query " << bits);
    offset.push_back(total);
    if (!ref->empty()) all.append(ref->codes);
    total += ref->size();
  }
  offset.push_back(total);

  std::vector<FeatureScore> out(query.size());
  for (std::size_t i = 0; i < query.size(); ++i) {
    out[i].x = query.keypoints[i].x;
    out[i].y = query.keypoints[i].y;
    out[i].scale = query.keypoints[i].scale;
    // Nothing to explain the feature: the largest value L can take.
    out[i].likelihood = static_cast<float>(2 * bits);
  }
  ScoreStats st;
  st.query_features = query.size();
  st.reference_features = total;
  if (query.empty() || total == 0) {
    st.ms_total = ms_since(t0);
    if (stats) *stats = st;
    return out;
  }
  const auto t1 = std::chrono::steady_clock::now();
  const KnnResult knn = hamming_knn(query.codes, all, options.k);
  st.ms_knn = ms_since(t1);

  std::atomic<std::size_t> tests{0}, anomalous{0};
  const int k = options.k;
  cv::parallel_for_(cv::Range(0, static_cast<int>(query.size())), [&](const cv::Range& rg) {
    std::size_t my_tests = 0, my_anom = 0;
    for (int qi = rg.start; qi < rg.end; ++qi) {
      FeatureScore& fs = out[qi];
      double best = std::numeric_limits<double>::infinity();
      for (int j = 0; j < k; ++j) {
        const int idx = knn.index[static_cast<std::size_t>(qi) * k + j];
        if (idx < 0) break;
        const int d = knn.distance[static_cast<std::size_t>(qi) * k + j];
        // Neighbours come by ascending d and d * (1 + M) >= d: none further can do better.
        if (d >= best) break;
        const std::size_t r = static_cast<std::size_t>(
            std::upper_bound(offset.begin(), offset.end(), static_cast<std::size_t>(idx)) - offset.begin() - 1);
        const ImageFeatures& ref = *references[r];
        const int local = idx - static_cast<int>(offset[r]);
        bool m = false;
        if (apply_prior && !(options.skip_prior_on_anomaly_keyframes && ref.anomaly) && d > 0) {
          const Keypoint& kr = ref.keypoints[local];
          m = prior->is_anomalous(fs.x, fs.y, kr.x * scale_x[r], kr.y * scale_y[r], query.image_width);
          ++my_tests;
        }
        const double v = static_cast<double>(d) * (m ? 2.0 : 1.0);
        if (v < best) {
          best = v;
          fs.likelihood = static_cast<float>(v);
          fs.hamming = d;
          fs.anomalous_motion = m;
          fs.reference = static_cast<int>(r);
          fs.reference_frame = ref.frame;
          fs.reference_feature = local;
        }
      }
      if (fs.anomalous_motion) ++my_anom;
    }
    tests += my_tests;
    anomalous += my_anom;
  });
  st.motion_tests = tests.load();
  st.anomalous_matches = anomalous.load();
  st.ms_total = ms_since(t0);
  if (stats) *stats = st;
  return out;
}

// ---- Overlay ---------------------------------------------------------------------------

cv::Mat render_overlay(const cv::Mat& image, const std::vector<FeatureScore>& scores,
                       const std::vector<Box>& gt_boxes, const OverlayOptions& options,
                       const std::vector<ChangeRegion>& regions) {
  check_image(image, "render_overlay");
  CHANGEDET_CHECK(options.alpha >= 0 && options.alpha <= 1,
                  "OverlayOptions.alpha must be in [0, 1], got " << options.alpha);
  CHANGEDET_CHECK(options.footprint > 0 && std::isfinite(options.footprint),
                  "OverlayOptions.footprint must be > 0, got " << options.footprint);
  CHANGEDET_CHECK(options.clip_quantile > 0 && options.clip_quantile <= 1,
                  "OverlayOptions.clip_quantile must be in (0, 1], got " << options.clip_quantile);
  CHANGEDET_CHECK(options.regions >= 0, "OverlayOptions.regions must be >= 0, got " << options.regions);
  cv::Mat bgr;
  if (image.channels() == 1)
    cv::cvtColor(image, bgr, cv::COLOR_GRAY2BGR);
  else if (image.channels() == 4)
    cv::cvtColor(image, bgr, cv::COLOR_BGRA2BGR);
  else
    bgr = image.clone();
  std::vector<float> ls;
  for (const FeatureScore& s : scores) {
    CHANGEDET_CHECK(std::isfinite(s.likelihood) && std::isfinite(s.x) && std::isfinite(s.y) && s.scale > 0,
                    "render_overlay: a score at (" << s.x << ", " << s.y << ") is not finite");
    ls.push_back(s.likelihood);
  }
  // Colour range: L at quantile (1 - clip_quantile) -> cold, at clip_quantile -> hot.
  float lo = 0, clip = 1;
  if (!ls.empty()) {
    std::vector<float> sorted = ls;
    std::sort(sorted.begin(), sorted.end());
    auto at = [&](double q) {
      return sorted[std::min(sorted.size() - 1, static_cast<std::size_t>(std::lround(q * (sorted.size() - 1))))];
    };
    clip = at(options.clip_quantile);
    lo = std::min(at(1.0 - options.clip_quantile), clip);
    if (clip - lo < 1e-6f) lo = std::min(0.0f, clip - 1e-6f);
  }
  // Heat at 1/4 resolution: each feature a Gaussian splat of its normalised L, max-combined.
  const int f = 4;
  cv::Mat heat(std::max(1, bgr.rows / f), std::max(1, bgr.cols / f), CV_32F, cv::Scalar(0));
  const double max_sigma = 0.03 * std::max(bgr.cols, bgr.rows);
  for (const FeatureScore& s : scores) {
    const float v = std::clamp((s.likelihood - lo) / (clip - lo), 0.0f, 1.0f);
    const double sg = std::clamp(options.footprint * s.scale, 2.0, max_sigma) / f;
    const int cx = static_cast<int>(s.x / f), cy = static_cast<int>(s.y / f);
    const int rad = static_cast<int>(std::ceil(2.5 * sg));
    for (int y = std::max(0, cy - rad); y <= std::min(heat.rows - 1, cy + rad); ++y) {
      float* p = heat.ptr<float>(y);
      for (int x = std::max(0, cx - rad); x <= std::min(heat.cols - 1, cx + rad); ++x) {
        const double d2 = (x - cx) * (x - cx) + (y - cy) * (y - cy);
        p[x] = std::max(p[x], static_cast<float>(v * std::exp(-0.5 * d2 / (sg * sg))));
      }
    }
  }
  cv::Mat heat_full, heat8, color;
  cv::resize(heat, heat_full, bgr.size(), 0, 0, cv::INTER_LINEAR);
  heat_full.convertTo(heat8, CV_8U, 255.0);
  cv::applyColorMap(heat8, color, cv::COLORMAP_JET);
  cv::Mat out(bgr.size(), CV_8UC3);
  for (int y = 0; y < out.rows; ++y) {
    const cv::Vec3b* pi = bgr.ptr<cv::Vec3b>(y);
    const cv::Vec3b* pc = color.ptr<cv::Vec3b>(y);
    const float* ph = heat_full.ptr<float>(y);
    cv::Vec3b* po = out.ptr<cv::Vec3b>(y);
    for (int x = 0; x < out.cols; ++x) {
      const double w = options.alpha * (0.25 + 0.75 * std::clamp(ph[x], 0.0f, 1.0f));
      for (int c = 0; c < 3; ++c) po[x][c] = cv::saturate_cast<std::uint8_t>((1 - w) * pi[x][c] + w * pc[x][c]);
    }
  }
  const int th = std::max(1, out.cols / 400);
  for (const Box& b : gt_boxes) {
    cv::rectangle(out, cv::Point(static_cast<int>(b.x0), static_cast<int>(b.y0)),
                  cv::Point(static_cast<int>(b.x1) - 1, static_cast<int>(b.y1) - 1), cv::Scalar(255, 255, 255), 2 * th);
  }
  // The ten most likely changes, as circles of their scale.
  std::vector<std::size_t> order(scores.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  const std::size_t top = std::min<std::size_t>(10, order.size());
  std::partial_sort(order.begin(), order.begin() + top, order.end(),
                    [&](std::size_t a, std::size_t b) { return scores[a].likelihood > scores[b].likelihood; });
  for (std::size_t t = 0; t < top; ++t) {
    const FeatureScore& s = scores[order[t]];
    const int r = std::max(4, static_cast<int>(3 * s.scale));
    cv::circle(out, cv::Point(static_cast<int>(s.x), static_cast<int>(s.y)), r, cv::Scalar(0, 0, 0), th + 2,
               cv::LINE_AA);
    cv::circle(out, cv::Point(static_cast<int>(s.x), static_cast<int>(s.y)), r, cv::Scalar(255, 255, 255), th,
               cv::LINE_AA);
  }
  // The best change regions, numbered by rank.
  const std::size_t shown = std::min<std::size_t>(regions.size(), static_cast<std::size_t>(options.regions));
  for (std::size_t k = 0; k < shown; ++k) {
    const Box& b = regions[k].box;
    CHANGEDET_CHECK(std::isfinite(b.x0) && std::isfinite(b.y0) && std::isfinite(b.x1) && std::isfinite(b.y1),
                    "render_overlay: region " << k << " has a non-finite box");
    const cv::Point p0(static_cast<int>(std::clamp(b.x0, -1.0, 1e6)), static_cast<int>(std::clamp(b.y0, -1.0, 1e6)));
    const cv::Point p1(static_cast<int>(std::clamp(b.x1, -1.0, 1e6)) - 1, static_cast<int>(std::clamp(b.y1, -1.0, 1e6)) - 1);
    cv::rectangle(out, p0, p1, cv::Scalar(0, 0, 0), th + 2);
    cv::rectangle(out, p0, p1, cv::Scalar(255, 0, 255), th);
    const std::string label = std::to_string(k + 1);
    const double font = 0.4 * th + 0.1;
    const cv::Point at(p0.x + 2, std::max(p0.y + 2 + static_cast<int>(12 * font), 10));
    cv::putText(out, label, at, cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(0, 0, 0), th + 2, cv::LINE_AA);
    cv::putText(out, label, at, cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(255, 0, 255), th, cv::LINE_AA);
  }
  return out;
}

void write_overlay_png(const std::string& path, const cv::Mat& image, const std::vector<FeatureScore>& scores,
                       const std::vector<Box>& gt_boxes, const OverlayOptions& options,
                       const std::vector<ChangeRegion>& regions) {
  CHANGEDET_CHECK(!path.empty(), "write_overlay_png: empty path");
  const cv::Mat out = render_overlay(image, scores, gt_boxes, options, regions);
  std::vector<std::uint8_t> png;
  CHANGEDET_IO_CHECK(cv::imencode(".png", out, png, {cv::IMWRITE_PNG_COMPRESSION, 9}),
                     path << ": PNG encoding failed");
  write_file_atomically(path, png.data(), png.size());
}

}  // namespace changedet::sbow
