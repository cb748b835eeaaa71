// The verified scorer: a query feature is explained only by a similar reference feature at
// the place and scale where the reference's geometry puts it; its unexplained cost is
// standardized by the query's own cost distribution and pooled with its neighbours'.
// Change regions group the scored features.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <numeric>
#include <unordered_set>

#include <opencv2/calib3d.hpp>

#include "changedet/sbow.hpp"

namespace changedet::sbow {

void VerifiedScorerOptions::check() const {
  const auto frac = [](double v) { return std::isfinite(v) && v > 0 && v <= 1; };
  CHANGEDET_CHECK(k >= 1 && k <= 1000, "VerifiedScorerOptions.k must be in [1, 1000], got " << k);
  CHANGEDET_CHECK(ratio > 0 && ratio <= 1, "VerifiedScorerOptions.ratio must be in (0, 1], got " << ratio);
  CHANGEDET_CHECK(frac(max_match_bits), "VerifiedScorerOptions.max_match_bits must be in (0, 1], got " << max_match_bits);
  CHANGEDET_CHECK(min_inliers >= 8 && min_inliers <= 100000,
                  "VerifiedScorerOptions.min_inliers must be in [8, 100000], got " << min_inliers);
  CHANGEDET_CHECK(frac(epipolar), "VerifiedScorerOptions.epipolar must be in (0, 1], got " << epipolar);
  CHANGEDET_CHECK(flow_neighbours >= 1 && flow_neighbours <= 64,
                  "VerifiedScorerOptions.flow_neighbours must be in [1, 64], got " << flow_neighbours);
  CHANGEDET_CHECK(frac(search_radius), "VerifiedScorerOptions.search_radius must be in (0, 1], got " << search_radius);
  CHANGEDET_CHECK(frac(max_search_radius) && max_search_radius >= search_radius,
                  "VerifiedScorerOptions.max_search_radius must be in [search_radius, 1], got " << max_search_radius);
  CHANGEDET_CHECK(std::isfinite(scale_tolerance) && scale_tolerance > 0 && scale_tolerance <= 10,
                  "VerifiedScorerOptions.scale_tolerance must be in (0, 10] octaves, got " << scale_tolerance);
  CHANGEDET_CHECK(frac(support_radius), "VerifiedScorerOptions.support_radius must be in (0, 1], got " << support_radius);
  CHANGEDET_CHECK(support_neighbours >= 0 && support_neighbours <= 64,
                  "VerifiedScorerOptions.support_neighbours must be in [0, 64], got " << support_neighbours);
  CHANGEDET_CHECK(support_weight >= 0 && support_weight <= 1,
                  "VerifiedScorerOptions.support_weight must be in [0, 1], got " << support_weight);
  CHANGEDET_CHECK(ransac_iterations >= 10 && ransac_iterations <= 100000,
                  "VerifiedScorerOptions.ransac_iterations must be in [10, 100000], got " << ransac_iterations);
  CHANGEDET_CHECK(std::isfinite(paper_weight) && paper_weight >= 0 && paper_weight <= 10,
                  "VerifiedScorerOptions.paper_weight must be in [0, 10], got " << paper_weight);
  CHANGEDET_CHECK(std::isfinite(chance_cap) && chance_cap > 0 && chance_cap <= 1,
                  "VerifiedScorerOptions.chance_cap must be in (0, 1], got " << chance_cap);
  CHANGEDET_CHECK(probe_inlier_share >= 0 && probe_inlier_share <= 1,
                  "VerifiedScorerOptions.probe_inlier_share must be in [0, 1], got " << probe_inlier_share);
  CHANGEDET_CHECK(reference_inlier_share >= 0 && reference_inlier_share <= 1,
                  "VerifiedScorerOptions.reference_inlier_share must be in [0, 1], got " << reference_inlier_share);
  CHANGEDET_CHECK(probe_min_inliers >= 0 && probe_min_inliers <= 100000,
                  "VerifiedScorerOptions.probe_min_inliers must be in [0, 100000], got " << probe_min_inliers);
  CHANGEDET_CHECK(std::isfinite(probe_spacing) && probe_spacing > 0 && probe_spacing <= 1,
                  "VerifiedScorerOptions.probe_spacing must be in (0, 1], got " << probe_spacing);
  CHANGEDET_CHECK(max_probes >= 0 && max_probes <= 1000000,
                  "VerifiedScorerOptions.max_probes must be in [0, 1000000], got " << max_probes);
}

void RegionOptions::check() const {
  CHANGEDET_CHECK(std::isfinite(min_score), "RegionOptions.min_score must be finite, got " << min_score);
  CHANGEDET_CHECK(std::isfinite(min_z), "RegionOptions.min_z must be finite, got " << min_z);
  CHANGEDET_CHECK(std::isfinite(link) && link > 0 && link <= 1, "RegionOptions.link must be in (0, 1], got " << link);
  CHANGEDET_CHECK(std::isfinite(box_margin) && box_margin >= 0 && box_margin <= 100,
                  "RegionOptions.box_margin must be in [0, 100], got " << box_margin);
}

namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// Points bucketed in square cells, for "every point within r of p" and "the k nearest".
class PointGrid {
 public:
  PointGrid(const std::vector<cv::Point2f>& points, float cell) : points_(points), cell_(std::max(cell, 1.0f)) {
    if (points.empty()) return;
    float x0 = points[0].x, y0 = points[0].y, x1 = x0, y1 = y0;
    for (const auto& p : points) {
      x0 = std::min(x0, p.x), y0 = std::min(y0, p.y), x1 = std::max(x1, p.x), y1 = std::max(y1, p.y);
    }
    ox_ = x0, oy_ = y0;
    // Bounded cell count: positions are finite (checked by the caller) but may be far apart.
    cols_ = clamped_cell((x1 - x0) / cell_ + 1, 512);
    rows_ = clamped_cell((y1 - y0) / cell_ + 1, 512);
    cols_ = std::max(cols_, 1), rows_ = std::max(rows_, 1);
    cell_ = std::max({cell_, (x1 - x0) / cols_ + 1e-3f, (y1 - y0) / rows_ + 1e-3f});
    start_.assign(static_cast<std::size_t>(cols_) * rows_ + 1, 0);
    std::vector<int> cell_of(points.size());
    for (std::size_t i = 0; i < points.size(); ++i) {
      cell_of[i] = cell_index(points[i]);
      ++start_[cell_of[i] + 1];
    }
    std::partial_sum(start_.begin(), start_.end(), start_.begin());
    items_.resize(points.size());
    std::vector<int> fill(start_.begin(), start_.end() - 1);
    for (std::size_t i = 0; i < points.size(); ++i) items_[fill[cell_of[i]]++] = static_cast<int>(i);
  }

  // Calls fn(index) for every point within `radius` of p.
  template <class Fn>
  void within(cv::Point2f p, float radius, Fn&& fn) const {
    if (points_.empty()) return;
    const int cx0 = clamped_cell((p.x - radius - ox_) / cell_, cols_ - 1);
    const int cx1 = clamped_cell((p.x + radius - ox_) / cell_, cols_ - 1);
    const int cy0 = clamped_cell((p.y - radius - oy_) / cell_, rows_ - 1);
    const int cy1 = clamped_cell((p.y + radius - oy_) / cell_, rows_ - 1);
    const float r2 = radius * radius;
    for (int cy = cy0; cy <= cy1; ++cy)
      for (int cx = cx0; cx <= cx1; ++cx) {
        const int c = cy * cols_ + cx;
        for (int k = start_[c]; k < start_[c + 1]; ++k) {
          const int i = items_[k];
          const float dx = points_[i].x - p.x, dy = points_[i].y - p.y;
          if (dx * dx + dy * dy <= r2) fn(i);
        }
      }
  }

  // The k nearest points to p (fewer when there are fewer), nearest first, `skip` excluded.
  void nearest(cv::Point2f p, int k, std::vector<std::pair<float, int>>& out, int skip = -1) const {
    out.clear();
    if (points_.empty() || k <= 0) return;
    // Rings of cells around p's cell until k are found and the ring lies beyond the k-th.
    const int pcx = clamped_cell((p.x - ox_) / cell_, cols_ - 1);
    const int pcy = clamped_cell((p.y - oy_) / cell_, rows_ - 1);
    const int max_ring = std::max(cols_, rows_);
    for (int ring = 0; ring <= max_ring; ++ring) {
      for (int cy = pcy - ring; cy <= pcy + ring; ++cy) {
        if (cy < 0 || cy >= rows_) continue;
        const bool edge_row = cy == pcy - ring || cy == pcy + ring;
        for (int cx = pcx - ring; cx <= pcx + ring; cx += (edge_row || ring == 0) ? 1 : 2 * ring) {
          if (cx < 0 || cx >= cols_) continue;
          const int c = cy * cols_ + cx;
          for (int q = start_[c]; q < start_[c + 1]; ++q) {
            const int i = items_[q];
            if (i == skip) continue;
            const float dx = points_[i].x - p.x, dy = points_[i].y - p.y;
            out.emplace_back(dx * dx + dy * dy, i);
          }
        }
      }
      if (static_cast<int>(out.size()) >= k) {
        std::nth_element(out.begin(), out.begin() + (k - 1), out.end());
        const float kth = out[k - 1].first;
        // Every point outside the rings searched so far is at least ring * cell away.
        const float reach = ring * cell_;
        if (kth <= reach * reach) break;
      }
    }
    std::sort(out.begin(), out.end());
    if (static_cast<int>(out.size()) > k) out.resize(k);
  }

 private:
  // floor(v) clamped to [0, hi] before the cast: positions are finite but may be ~1e30
  // (a map's stored keypoints), where a float-to-int cast is undefined.
  static int clamped_cell(double v, int hi) {
    if (!(v > 0)) return 0;  // also NaN (inf / inf)
    return static_cast<int>(std::min(std::floor(v), static_cast<double>(hi)));
  }
  int cell_index(cv::Point2f p) const {
    const int cx = clamped_cell((p.x - ox_) / cell_, cols_ - 1);
    const int cy = clamped_cell((p.y - oy_) / cell_, rows_ - 1);
    return cy * cols_ + cx;
  }
  const std::vector<cv::Point2f>& points_;
  float cell_;
  float ox_ = 0, oy_ = 0;
  int cols_ = 1, rows_ = 1;
  std::vector<int> start_, items_;
};

float median_of(std::vector<float>& v) {
  if (v.empty()) return 0;
  const std::size_t h = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + h, v.end());
  const float hi = v[h];
  if (v.size() % 2) return hi;
  return 0.5f * (hi + *std::max_element(v.begin(), v.begin() + h));
}

int hamming_rows(const std::uint64_t* a, const std::uint64_t* b, int words) {
  int d = 0;
  for (int w = 0; w < words; ++w) d += __builtin_popcountll(a[w] ^ b[w]);
  return d;
}

// One reference as the scorer sees it: positions in query pixels, and its geometry.
struct Reference {
  const ImageFeatures* features = nullptr;
  int width = 0, height = 0;         // its image in query pixels
  std::vector<cv::Point2f> points;   // keypoints scaled to the query's image
  std::vector<float> log2_scale;     // log2 of their scales (scaled too)
  bool model = false;                // a geometric model was fitted
  bool skip = false;                 // left out of the scoring (far worse than the best)
  bool use_epipolar = false;         // the fundamental matrix constrains (the camera moved)
  cv::Matx33d F;                     // query -> reference: x_r^T F x_q = 0
  std::vector<cv::Point2f> inlier_query;  // inliers' query positions
  std::vector<cv::Point2f> inlier_shift;  // reference - query position
  std::vector<float> inlier_log2_scale;   // log2(reference scale / query scale)
};

// Distance of reference point xr to the epipolar line F * xq.
double epipolar_distance(const cv::Matx33d& F, cv::Point2f xq, cv::Point2f xr) {
  const cv::Vec3d l = F * cv::Vec3d(xq.x, xq.y, 1.0);
  const double n = std::hypot(l[0], l[1]);
  if (n < 1e-12) return 0;
  return std::abs(l[0] * xr.x + l[1] * xr.y + l[2]) / n;
}

}  // namespace

namespace {

// Per-reference geometry from the query's features: every reference's positions in query
// pixels, tentative matches, a fundamental matrix (RANSAC), the inliers' displacements.
// best_d / best_j / second_d: the best and second-best Hamming neighbour of every query
// feature in every reference (n x m).
struct Geometry {
  std::vector<Reference> refs;
  std::vector<int> best_d, best_j, second_d;
  std::vector<cv::Point2f> qpts;
  std::vector<float> qls;
};

Geometry fit_geometry(const ImageFeatures& query, const std::vector<const ImageFeatures*>& references,
                      const VerifiedScorerOptions& options, const char* what) {
  Geometry g;
  const int bits = query.codes.bits();
  const int words = query.codes.words();
  const std::size_t n = query.size();
  const float width = static_cast<float>(std::max(query.image_width, 1));
  std::vector<Reference>& refs = g.refs;
  refs.resize(references.size());
  for (std::size_t r = 0; r < references.size(); ++r) {
    const ImageFeatures* ref = references[r];
    CHANGEDET_CHECK(ref != nullptr, what << ": reference " << r << " is null");
    ref->check();
    CHANGEDET_CHECK(ref->empty() || query.empty() || ref->codes.bits() == bits,
                    what << ": reference " << r << " (frame " << ref->frame << ") has " << ref->codes.bits()
                         << "-bit codes, the query " << bits);
    const float sx = ref->image_width > 0 && query.image_width > 0 ? float(query.image_width) / ref->image_width : 1.f;
    const float sy = ref->image_height > 0 && query.image_height > 0 ? float(query.image_height) / ref->image_height : 1.f;
    const float ls = 0.5f * std::log2(sx * sy);
    refs[r].features = ref;
    refs[r].width = query.image_width;  // positions are scaled to the query's image
    refs[r].height = query.image_height;
    for (const Keypoint& k : ref->keypoints) {
      CHANGEDET_CHECK(std::isfinite(k.x) && std::isfinite(k.y) && std::isfinite(k.scale) && k.scale > 0,
                      what << ": reference " << r << " has a keypoint at (" << k.x << ", " << k.y << ") of scale "
                           << k.scale);
      refs[r].points.emplace_back(k.x * sx, k.y * sy);
      refs[r].log2_scale.push_back(std::log2(k.scale) + ls);
    }
  }
  g.qpts.resize(n);
  g.qls.resize(n);
  std::vector<cv::Point2f>& qpts = g.qpts;
  std::vector<float>& qls = g.qls;
  for (std::size_t i = 0; i < n; ++i) {
    const Keypoint& k = query.keypoints[i];
    CHANGEDET_CHECK(std::isfinite(k.x) && std::isfinite(k.y) && std::isfinite(k.scale) && k.scale > 0,
                    what << ": query keypoint " << i << " at (" << k.x << ", " << k.y << ") of scale " << k.scale);
    qpts[i] = {k.x, k.y};
    qls[i] = std::log2(k.scale);
  }
  const std::size_t m = refs.size();
  std::vector<int>& best_d = g.best_d;
  std::vector<int>& best_j = g.best_j;
  std::vector<int>& second_d = g.second_d;
  best_d.assign(n * m, -1);
  best_j.assign(n * m, -1);
  second_d.assign(n * m, -1);
  if (n == 0) return g;
  // 1. Best and second-best Hamming neighbour of every query feature in every reference.
  cv::parallel_for_(cv::Range(0, static_cast<int>(n)), [&](const cv::Range& rg) {
    for (int i = rg.start; i < rg.end; ++i) {
      const std::uint64_t* q = query.codes.row(i);
      for (std::size_t r = 0; r < m; ++r) {
        const ImageFeatures& ref = *refs[r].features;
        int d1 = std::numeric_limits<int>::max(), d2 = d1, j1 = -1;
        for (std::size_t j = 0; j < ref.size(); ++j) {
          const int d = hamming_rows(q, ref.codes.row(j), words);
          if (d < d1) {
            d2 = d1, d1 = d, j1 = static_cast<int>(j);
          } else if (d < d2) {
            d2 = d;
          }
        }
        if (j1 < 0) continue;
        best_d[i * m + r] = d1;
        best_j[i * m + r] = j1;
        second_d[i * m + r] = d2 == std::numeric_limits<int>::max() ? bits : d2;
      }
    }
  });

  // 2. Per reference: tentative matches, a fundamental matrix, the inliers' displacements.
  const double epi_px = options.epipolar * width;
  cv::parallel_for_(cv::Range(0, static_cast<int>(m)), [&](const cv::Range& rg) {
    for (int r = rg.start; r < rg.end; ++r) {
      Reference& ref = refs[r];
      std::vector<cv::Point2f> a, b;
      std::vector<int> qi;
      for (std::size_t i = 0; i < n; ++i) {
        const int d1 = best_d[i * m + r];
        if (d1 < 0 || d1 > options.max_match_bits * bits || d1 >= options.ratio * second_d[i * m + r]) continue;
        a.push_back(qpts[i]);
        b.push_back(ref.points[best_j[i * m + r]]);
        qi.push_back(static_cast<int>(i));
      }
      ref.inlier_query.clear();
      if (static_cast<int>(a.size()) < options.min_inliers) continue;
      // A camera that did not move (or barely) has no epipolar geometry: the shift alone
      // constrains. Otherwise RANSAC on the fundamental matrix.
      std::vector<float> shifts;
      for (std::size_t t = 0; t < a.size(); ++t) shifts.push_back(std::hypot(b[t].x - a[t].x, b[t].y - a[t].y));
      const float median_shift = median_of(shifts);
      std::vector<std::uint8_t> inlier(a.size(), 1);
      if (median_shift > 2 * epi_px) {
        cv::Mat mask;
        cv::Mat F;
        try {
          F = cv::findFundamentalMat(a, b, cv::FM_RANSAC, epi_px, 0.99, options.ransac_iterations, mask);
        } catch (const cv::Exception&) {
          F.release();
        }
        if (F.rows == 3 && F.cols == 3 && !mask.empty()) {
          ref.F = cv::Matx33d(F.ptr<double>());
          ref.use_epipolar = true;
          for (std::size_t t = 0; t < a.size(); ++t) inlier[t] = mask.at<std::uint8_t>(static_cast<int>(t)) != 0;
        } else {
          std::fill(inlier.begin(), inlier.end(), 0);
        }
      } else {
        // Static camera: a match is an inlier when its shift is small.
        for (std::size_t t = 0; t < a.size(); ++t) inlier[t] = shifts[t] <= 2 * epi_px + options.search_radius * width;
      }
      for (std::size_t t = 0; t < a.size(); ++t) {
        if (!inlier[t]) continue;
        ref.inlier_query.push_back(a[t]);
        ref.inlier_shift.push_back(b[t] - a[t]);
        ref.inlier_log2_scale.push_back(ref.log2_scale[best_j[qi[t] * m + r]] - qls[qi[t]]);
      }
      ref.model = static_cast<int>(ref.inlier_query.size()) >= options.min_inliers;
    }
  });
  return g;
}

}  // namespace

namespace {

// Distances between a query code and unrelated codes of B bits are Binomial(B, 1/2). The
// smallest of n of them is <= d with probability p = 1 - (1 - F(d))^n; distance(d, n) is
// the d' with F(d') = p (linear between integers in log F), at most the cap quantile's
// distance and never below d.
class ChanceEquivalent {
 public:
  ChanceEquivalent(int bits, double cap) : bits_(bits) {
    if (cap <= 0) return;
    log_cdf_.resize(static_cast<std::size_t>(bits) + 1);
    double acc = -std::numeric_limits<double>::infinity();
    // log C(B, d) by its recurrence: std::lgamma writes the global signgam (a data race when
    // queries are scored on several threads).
    double log_choose = 0;
    for (int d = 0; d <= bits; ++d) {
      if (d > 0) log_choose += std::log(static_cast<double>(bits - d + 1)) - std::log(static_cast<double>(d));
      const double log_pmf = log_choose - bits * std::log(2.0);
      acc = std::max(acc, log_pmf) + std::log1p(std::exp(-std::abs(acc - log_pmf)));
      log_cdf_[static_cast<std::size_t>(d)] = std::min(acc, 0.0);
    }
    cap_distance_ = invert(std::log(cap));
  }
  float distance(int d, std::size_t n) const {
    if (log_cdf_.empty() || d < 0) return static_cast<float>(d);
    const double f = std::exp(log_cdf_[static_cast<std::size_t>(std::min(d, bits_))]);
    // log p = log(1 - (1 - f)^n), computed without cancellation for small f.
    const double log_q = static_cast<double>(n) * std::log1p(-std::min(f, 1.0 - 1e-16));
    if (!(log_q < 0)) return static_cast<float>(d);
    const double log_p = std::log(-std::expm1(log_q));
    // Only ever raised: a best already worse than the cap stays as it is.
    return static_cast<float>(std::max<double>(d, std::min(invert(log_p), cap_distance_)));
  }

 private:
  double invert(double log_p) const {
    if (log_p <= log_cdf_[0]) return 0.0;
    for (int d = 1; d <= bits_; ++d) {
      const double hi = log_cdf_[static_cast<std::size_t>(d)], lo = log_cdf_[static_cast<std::size_t>(d) - 1];
      if (log_p <= hi) return hi > lo ? d - 1 + (log_p - lo) / (hi - lo) : d;
    }
    return bits_;
  }
  int bits_;
  std::vector<double> log_cdf_;
  double cap_distance_ = 0;
};

// The verified score of every feature of `query`, with `geometry` fitted on its first
// features (the query's own; probe points may follow).
std::vector<FeatureScore> score_with_geometry(const ImageFeatures& query, Geometry geometry,
                                              const std::vector<const ImageFeatures*>& references,
                                              const MotionAnomalyTest* prior, const ScorerOptions& paper_options,
                                              const VerifiedScorerOptions& options, VerifiedScoreStats* stats,
                                              std::chrono::steady_clock::time_point t0) {
  const int bits = query.codes.bits();
  const int words = query.codes.words();
  const std::size_t n = query.size();
  const float width = static_cast<float>(std::max(query.image_width, 1));
  VerifiedScoreStats st;
  st.query_features = n;
  // Points after the fitted ones: positions and scales; no unverified neighbours.
  for (std::size_t i = geometry.qpts.size(); i < n; ++i) {
    const Keypoint& k = query.keypoints[i];
    CHANGEDET_CHECK(std::isfinite(k.x) && std::isfinite(k.y) && std::isfinite(k.scale) && k.scale > 0,
                    "score_verified: query keypoint " << i << " at (" << k.x << ", " << k.y << ") of scale " << k.scale);
    geometry.qpts.emplace_back(k.x, k.y);
    geometry.qls.push_back(std::log2(k.scale));
  }
  geometry.best_d.resize(n * geometry.refs.size(), -1);
  geometry.best_j.resize(n * geometry.refs.size(), -1);
  geometry.second_d.resize(n * geometry.refs.size(), -1);
  std::vector<Reference>& refs = geometry.refs;
  const std::vector<cv::Point2f>& qpts = geometry.qpts;
  const std::vector<float>& qls = geometry.qls;
  const std::vector<int>& best_d = geometry.best_d;
  const std::vector<int>& best_j = geometry.best_j;
  const std::size_t m = refs.size();
  const double epi_px = options.epipolar * width;
  std::vector<FeatureScore> out(n);
  for (std::size_t i = 0; i < n; ++i) {
    out[i].x = qpts[i].x;
    out[i].y = qpts[i].y;
    out[i].scale = query.keypoints[i].scale;
  }
  const int chance = std::max(1, bits / 2);  // the cost of a feature nothing explains
  std::vector<float> cost(n, static_cast<float>(chance));
  if (n == 0) {
    st.ms_total = ms_since(t0);
    if (stats) *stats = st;
    return out;
  }

  // References far worse than the best one (a wrong place, far away) are left out.
  {
    std::size_t best_inliers = 0;
    for (const Reference& ref : refs)
      if (ref.model) best_inliers = std::max(best_inliers, ref.inlier_query.size());
    for (Reference& ref : refs)
      if (ref.model && ref.inlier_query.size() < options.reference_inlier_share * best_inliers) ref.skip = true;
  }
  for (const Reference& ref : refs) {
    if (ref.model && !ref.skip) {
      ++st.references_used;
      st.inliers += ref.inlier_query.size();
    }
  }
  for (std::size_t i = 0; i < n * m; ++i) st.tentative_matches += best_d[i] >= 0 && best_d[i] <= options.max_match_bits * bits;

  // 3. Every feature's cost: the best verified candidate over the references with a model;
  // a reference without one offers its unverified best neighbour (the paper's rule).
  std::vector<PointGrid> inlier_grid, ref_grid;
  inlier_grid.reserve(m);
  ref_grid.reserve(m);
  const float search_min = static_cast<float>(options.search_radius * width);
  const float search_max = static_cast<float>(options.max_search_radius * width);
  for (const Reference& ref : refs) {
    inlier_grid.emplace_back(ref.inlier_query, width / 16);
    ref_grid.emplace_back(ref.points, search_min);
  }
  std::vector<std::uint8_t> verified(n, 0);
  const bool chance_correction = options.chance_correction;
  const ChanceEquivalent chance_equivalent(bits, chance_correction ? options.chance_cap : 0.0);
  // Every reference with a model saw the query's place without moving: a static camera.
  bool static_camera = false;
  for (const Reference& ref : refs) {
    if (ref.skip || !ref.model) continue;
    if (ref.use_epipolar) {
      static_camera = false;
      break;
    }
    static_camera = true;
  }
  st.static_camera = static_camera;
  cv::parallel_for_(cv::Range(0, static_cast<int>(n)), [&](const cv::Range& rg) {
    std::vector<std::pair<float, int>> near;
    std::vector<float> dx, dy, dl, spread, per_ref;
    for (int i = rg.start; i < rg.end; ++i) {
      FeatureScore& fs = out[i];
      int best = chance;
      bool observed = false;
      const std::uint64_t* q = query.codes.row(i);
      per_ref.clear();
      std::size_t candidates = 0;  // reference features the best one was chosen from
      for (std::size_t r = 0; r < m; ++r) {
        const Reference& ref = refs[r];
        if (ref.skip) continue;
        if (!ref.model) {
          const int d = best_d[i * m + r];
          if (d >= 0) observed = true;
          if (d >= 0) candidates += ref.features->size();
          if (d >= 0 && d < best) {
            best = d;
            fs.reference = static_cast<int>(r);
            fs.reference_frame = ref.features->frame;
            fs.reference_feature = best_j[i * m + r];
          }
          continue;
        }
        inlier_grid[r].nearest(qpts[i], options.flow_neighbours, near);
        if (near.empty()) continue;
        dx.clear(), dy.clear(), dl.clear();
        for (const auto& [d2, t] : near) {
          dx.push_back(ref.inlier_shift[t].x);
          dy.push_back(ref.inlier_shift[t].y);
          dl.push_back(ref.inlier_log2_scale[t]);
        }
        const float mx = median_of(dx), my = median_of(dy), ml = median_of(dl);
        spread.clear();
        for (const auto& [d2, t] : near)
          spread.push_back(std::hypot(ref.inlier_shift[t].x - mx, ref.inlier_shift[t].y - my));
        const float radius = std::clamp(search_min + 2 * median_of(spread), search_min, search_max);
        const cv::Point2f predicted(qpts[i].x + mx, qpts[i].y + my);
        // Outside the reference's image that reference cannot say anything.
        // The reference's detector ignores its image border (more at coarse scales).
        const float margin = std::max(search_min, 8.0f + 3.0f * std::exp2(qls[i] + ml));
        const float rw = static_cast<float>(ref.width), rh = static_cast<float>(ref.height);
        if (predicted.x < margin || predicted.y < margin || predicted.x > rw - margin || predicted.y > rh - margin)
          continue;
        observed = true;
        const ImageFeatures& rf = *ref.features;
        int best_here = chance;
        ref_grid[r].within(predicted, radius, [&](int j) {
          if (std::abs(ref.log2_scale[j] - qls[i] - ml) > options.scale_tolerance) return;
          if (ref.use_epipolar && epipolar_distance(ref.F, qpts[i], ref.points[j]) > 2 * epi_px) return;
          verified[i] = 1;
          ++candidates;
          const int d = hamming_rows(q, rf.codes.row(j), words);
          best_here = std::min(best_here, d);
          if (d < best) {
            best = d;
            fs.reference = static_cast<int>(r);
            fs.reference_frame = rf.frame;
            fs.reference_feature = j;
          }
        });
        per_ref.push_back(static_cast<float>(best_here));
      }
      // A static camera's references are one viewpoint at other times: what most of them
      // show at a place is its normal look (a car that passed in one of them is not), so
      // their median explains a feature, not their minimum.
      if (static_camera && per_ref.size() >= 3) best = static_cast<int>(std::lround(median_of(per_ref)));
      cost[i] = static_cast<float>(best);
      // The best of many candidates is close by chance: 500 unrelated codes of 128 bits
      // hold one within 47 bits. The cost said as the distance of a single candidate that
      // would be as likely under "nothing here matches", so a feature's cost means the same
      // in a dense and in a sparse neighbourhood.
      if (chance_correction && !static_camera && candidates > 1)
        cost[i] = chance_equivalent.distance(best, candidates);
      fs.hamming = best;
      fs.unobserved = !observed;
    }
  });
  st.verified = static_cast<std::size_t>(std::count(verified.begin(), verified.end(), 1));

  // 4. A place no reference saw gets the query's median cost: no evidence either way.
  std::vector<float> tmp;
  for (std::size_t i = 0; i < n; ++i)
    if (!out[i].unobserved) tmp.push_back(cost[i]);
  const float med = tmp.empty() ? static_cast<float>(chance) : median_of(tmp);
  for (float& v : tmp) v = std::abs(v - med);
  st.cost_median = med;
  st.cost_scale = 1.4826f * median_of(tmp);
  for (std::size_t i = 0; i < n; ++i)
    if (out[i].unobserved) cost[i] = med;

  const auto t_paper = std::chrono::steady_clock::now();
  // 5. The paper's L (with the motion prior when given): it carries the evidence of a
  // moving object matched to itself elsewhere, which the position test discards.
  std::vector<float> paper(n, 0.0f);
  if (options.paper_weight > 0) {
    const std::vector<FeatureScore> l = score(query, references, prior, paper_options);
    for (std::size_t i = 0; i < n; ++i) paper[i] = l[i].likelihood;
  }

  st.ms_paper = ms_since(t_paper);
  // 6. Support: a change is an object, not a point. Each value is pooled with the mean of
  // its nearest neighbours within the support radius; missing neighbours count as the
  // query's median (an isolated feature is trusted less than a cluster).
  const float support = static_cast<float>(options.support_radius * width);
  const PointGrid query_grid(qpts, support);
  std::vector<float> paper_tmp(paper);
  const float paper_med = median_of(paper_tmp);
  cv::parallel_for_(cv::Range(0, static_cast<int>(n)), [&](const cv::Range& rg) {
    std::vector<std::pair<float, int>> near;
    for (int i = rg.start; i < rg.end; ++i) {
      double c = cost[i], l = paper[i];
      if (options.support_neighbours > 0 && options.support_weight > 0) {
        query_grid.nearest(qpts[i], options.support_neighbours, near, i);
        double sc = 0, sl = 0;
        int k = 0;
        for (const auto& [d2, t] : near) {
          if (d2 > support * support) continue;
          sc += cost[t];
          sl += paper[t];
          ++k;
        }
        // Missing neighbours count as the query's median: an isolated feature is trusted
        // less than a cluster. Not for a static camera, whose features repeat at their own
        // place: there an isolated unexplained feature is evidence, not detector noise.
        if (options.support_fill && !static_camera) {
          const int missing = options.support_neighbours - k;
          sc += missing * static_cast<double>(med);
          sl += missing * static_cast<double>(paper_med);
          k = options.support_neighbours;
        }
        if (k > 0) {
          const double w = options.support_weight;
          c = (1 - w) * c + w * sc / k;
          l = (1 - w) * l + w * sl / k;
        }
      }
      out[i].likelihood = static_cast<float>(c + options.paper_weight * l);
    }
  });
  st.ms_total = ms_since(t0);
  if (stats) *stats = st;
  return out;
}

void check_probe_inputs(const cv::Mat& image, const ImageFeatures& query) {
  check_image(image, "add_probe_points: image");
  CHANGEDET_CHECK(query.image_width == image.cols && query.image_height == image.rows,
                  "add_probe_points: the query features are of a " << query.image_width << "x" << query.image_height
                                                                   << " image, the image is " << image.cols << "x"
                                                                   << image.rows);
}

// The probe points of `g` (fitted on the query): where the references expect structure
// the query's own keypoints do not already cover.
std::vector<Keypoint> select_probes(const ImageFeatures& query, const Geometry& g, const VerifiedScorerOptions& options) {
  if (query.empty() || g.refs.empty() || options.max_probes == 0 || !options.probes) return {};
  const float width = static_cast<float>(query.image_width), height = static_cast<float>(query.image_height);
  // Occupied (place, scale) cells: existing keypoints and accepted probes.
  const float cell = std::max(2.0f, static_cast<float>(options.probe_spacing * width));
  std::unordered_set<std::int64_t> occupied;
  const auto key = [&](float x, float y, float log2_scale) {
    const std::int64_t cx = static_cast<std::int64_t>(x / cell), cy = static_cast<std::int64_t>(y / cell);
    const std::int64_t cs = static_cast<std::int64_t>(std::lround(log2_scale)) + 64;  // octaves
    return (cx << 40) ^ (cy << 16) ^ cs;
  };
  for (std::size_t i = 0; i < query.size(); ++i) occupied.insert(key(g.qpts[i].x, g.qpts[i].y, g.qls[i]));
  std::vector<Keypoint> probes;
  std::vector<std::pair<float, int>> near;
  std::vector<float> dx, dy, dl;
  // Only references whose geometry is about as good as the best one's send probes: a wrong
  // or distant reference's displacements would put its features in unrelated places.
  std::size_t best_inliers = 0;
  for (const Reference& ref : g.refs)
    if (ref.model) best_inliers = std::max(best_inliers, ref.inlier_query.size());
  for (const Reference& ref : g.refs) {
    // A static camera's references differ from the query only by what passed through them:
    // their probes would mark every object they held. Few inliers: no geometry to trust.
    if (!ref.model || !ref.use_epipolar || ref.inlier_query.size() < options.probe_inlier_share * best_inliers ||
        static_cast<int>(ref.inlier_query.size()) < options.probe_min_inliers)
      continue;
    // The inliers in reference pixels: query position + shift.
    std::vector<cv::Point2f> at_ref(ref.inlier_query.size());
    for (std::size_t t = 0; t < at_ref.size(); ++t) at_ref[t] = ref.inlier_query[t] + ref.inlier_shift[t];
    const PointGrid grid(at_ref, width / 16);
    for (std::size_t j = 0; j < ref.points.size(); ++j) {
      if (static_cast<int>(probes.size()) >= options.max_probes) break;
      grid.nearest(ref.points[j], options.flow_neighbours, near);
      if (near.empty()) continue;
      dx.clear(), dy.clear(), dl.clear();
      for (const auto& [d2, t] : near) {
        dx.push_back(ref.inlier_shift[t].x);
        dy.push_back(ref.inlier_shift[t].y);
        dl.push_back(ref.inlier_log2_scale[t]);
      }
      const float x = ref.points[j].x - median_of(dx), y = ref.points[j].y - median_of(dy);
      const float ls = ref.log2_scale[j] - median_of(dl);
      const float sigma = std::exp2(ls);
      // The SIFT window reaches about 4 sigma: keep it inside the image.
      const float margin = std::max(4 * sigma, 4.0f);
      if (!(sigma >= 0.8f && sigma <= width / 8) || x < margin || y < margin || x > width - margin ||
          y > height - margin)
        continue;
      if (!occupied.insert(key(x, y, ls)).second) continue;
      Keypoint k;
      k.x = x;
      k.y = y;
      k.scale = sigma;
      probes.push_back(k);
    }
  }
  return probes;
}

// Describes `points` in `image` and appends them to `out`.
void append_described(ImageFeatures& out, const cv::Mat& image, const FeatureExtractor& extractor,
                      const std::vector<Keypoint>& points) {
  if (points.empty()) return;
  const ImageFeatures described = extractor.describe(image, points);
  out.keypoints.insert(out.keypoints.end(), described.keypoints.begin(), described.keypoints.end());
  out.codes.append(described.codes);
  out.check();
}

// The query's features followed by the probe points of `g` (fitted on the query), then
// `extra`: described together, one pass over the image's scale space.
ImageFeatures with_probes(const cv::Mat& image, const ImageFeatures& query, const Geometry& g,
                          const FeatureExtractor& extractor, const VerifiedScorerOptions& options, std::size_t* added,
                          const std::vector<Keypoint>& extra = {}) {
  ImageFeatures out = query;
  std::vector<Keypoint> points = select_probes(query, g, options);
  points.insert(points.end(), extra.begin(), extra.end());
  append_described(out, image, extractor, points);
  if (added) *added = points.size();
  return out;
}

}  // namespace

std::vector<FeatureScore> score_verified(const ImageFeatures& query, const std::vector<const ImageFeatures*>& references,
                                         const MotionAnomalyTest* prior, const ScorerOptions& paper_options,
                                         const VerifiedScorerOptions& options, VerifiedScoreStats* stats) {
  const auto t0 = std::chrono::steady_clock::now();
  options.check();
  query.check();
  CHANGEDET_CHECK(query.empty() || (query.image_width > 0 && query.image_height > 0),
                  "score_verified: the query's image size must be set, got " << query.image_width << "x"
                                                                            << query.image_height);
  Geometry g = fit_geometry(query, references, options, "score_verified");
  return score_with_geometry(query, std::move(g), references, prior, paper_options, options, stats, t0);
}

ImageFeatures add_probe_points(const cv::Mat& image, const ImageFeatures& query,
                               const std::vector<const ImageFeatures*>& references, const FeatureExtractor& extractor,
                               const VerifiedScorerOptions& options, std::size_t* added) {
  options.check();
  query.check();
  check_probe_inputs(image, query);
  if (added) *added = 0;
  if (query.empty() || references.empty() || options.max_probes == 0) return query;
  const Geometry g = fit_geometry(query, references, options, "add_probe_points");
  return with_probes(image, query, g, extractor, options, added);
}

struct VerifiedPlan::Impl {
  Geometry geometry;
  ImageFeatures points;
  std::vector<const ImageFeatures*> references;
  VerifiedScorerOptions options;
  std::size_t probes = 0;
  double ms_geometry = 0, ms_probes = 0, ms = 0;
};

namespace {

// The geometry fitted on the query, then the query's points with the probes and `extra`
// (described in one pass): the first half of detect_verified, and all of prepare_verified.
std::unique_ptr<VerifiedPlan::Impl> make_plan(const cv::Mat& image, const ImageFeatures& query,
                                              const std::vector<const ImageFeatures*>& references,
                                              const FeatureExtractor& extractor, const VerifiedScorerOptions& options,
                                              const std::vector<Keypoint>& extra, const char* what) {
  const auto t0 = std::chrono::steady_clock::now();
  options.check();
  query.check();
  check_probe_inputs(image, query);
  auto p = std::make_unique<VerifiedPlan::Impl>();
  p->options = options;
  p->references = references;
  p->geometry = fit_geometry(query, references, options, what);
  p->ms_geometry = ms_since(t0);
  const auto t1 = std::chrono::steady_clock::now();
  p->points = with_probes(image, query, p->geometry, extractor, options, &p->probes, extra);
  p->ms_probes = ms_since(t1);
  p->ms = ms_since(t0);
  return p;
}

// The second half: `extra` described in a pass of its own (when any), then every score.
VerifiedDetection finish_plan(VerifiedPlan::Impl& p, const cv::Mat& image, const FeatureExtractor& extractor,
                              const MotionAnomalyTest* prior, const ScorerOptions& paper_options,
                              const std::vector<Keypoint>& extra) {
  const auto t1 = std::chrono::steady_clock::now();
  VerifiedDetection out;
  out.points = std::move(p.points);
  append_described(out.points, image, extractor, extra);
  out.probes = p.probes + extra.size();
  const double ms_extra = ms_since(t1);
  // ms_total counts both halves, not the time between them.
  const auto t0 = std::chrono::steady_clock::now() -
                  std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                      std::chrono::duration<double, std::milli>(p.ms + ms_extra));
  out.scores = score_with_geometry(out.points, std::move(p.geometry), p.references, prior, paper_options, p.options,
                                   &out.stats, t0);
  out.stats.ms_geometry = p.ms_geometry;
  out.stats.ms_probes = p.ms_probes + ms_extra;
  return out;
}

}  // namespace

VerifiedDetection detect_verified(const cv::Mat& image, const ImageFeatures& query,
                                  const std::vector<const ImageFeatures*>& references, const FeatureExtractor& extractor,
                                  const MotionAnomalyTest* prior, const ScorerOptions& paper_options,
                                  const VerifiedScorerOptions& options, const std::vector<Keypoint>& extra_points) {
  const auto plan = make_plan(image, query, references, extractor, options, extra_points, "detect_verified");
  return finish_plan(*plan, image, extractor, prior, paper_options, {});
}

VerifiedPlan::VerifiedPlan(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
VerifiedPlan::VerifiedPlan(VerifiedPlan&&) noexcept = default;
VerifiedPlan& VerifiedPlan::operator=(VerifiedPlan&&) noexcept = default;
VerifiedPlan::~VerifiedPlan() = default;
const ImageFeatures& VerifiedPlan::points() const {
  CHANGEDET_CHECK(impl_ != nullptr, "VerifiedPlan: used up by finish_verified");
  return impl_->points;
}
std::size_t VerifiedPlan::probes() const {
  CHANGEDET_CHECK(impl_ != nullptr, "VerifiedPlan: used up by finish_verified");
  return impl_->probes;
}

VerifiedPlan prepare_verified(const cv::Mat& image, const ImageFeatures& query,
                              const std::vector<const ImageFeatures*>& references, const FeatureExtractor& extractor,
                              const VerifiedScorerOptions& options) {
  return VerifiedPlan(make_plan(image, query, references, extractor, options, {}, "prepare_verified"));
}

VerifiedDetection finish_verified(VerifiedPlan plan, const cv::Mat& image, const FeatureExtractor& extractor,
                                  const MotionAnomalyTest* prior, const ScorerOptions& paper_options,
                                  const std::vector<Keypoint>& extra_points) {
  CHANGEDET_CHECK(plan.impl_ != nullptr, "finish_verified: the plan was used up already");
  check_image(image, "finish_verified: image");
  const ImageFeatures& pts = plan.impl_->points;
  CHANGEDET_CHECK(pts.image_width == image.cols && pts.image_height == image.rows,
                  "finish_verified: the plan is of a " << pts.image_width << "x" << pts.image_height
                                                       << " image, the image is " << image.cols << "x" << image.rows);
  return finish_plan(*plan.impl_, image, extractor, prior, paper_options, extra_points);
}

std::vector<ChangeRegion> group_regions(const std::vector<FeatureScore>& scores, cv::Size image_size,
                                        const RegionOptions& options) {
  options.check();
  CHANGEDET_CHECK(image_size.width >= 1 && image_size.height >= 1,
                  "group_regions: image size must be positive, got " << image_size.width << "x" << image_size.height);
  const int image_width = image_size.width;
  std::vector<int> seeds;
  for (std::size_t i = 0; i < scores.size(); ++i) {
    const FeatureScore& s = scores[i];
    CHANGEDET_CHECK(std::isfinite(s.x) && std::isfinite(s.y) && std::isfinite(s.likelihood) && s.scale > 0 &&
                        std::isfinite(s.scale),
                    "group_regions: feature " << i << " at (" << s.x << ", " << s.y << ") is not finite");
    if (s.likelihood >= options.min_score) seeds.push_back(static_cast<int>(i));
  }
  // Single linkage by union-find over the seeds' neighbours.
  std::vector<cv::Point2f> pts;
  float max_scale = 0;
  for (int i : seeds) {
    pts.emplace_back(scores[i].x, scores[i].y);
    max_scale = std::max(max_scale, scores[i].scale);
  }
  const float link = static_cast<float>(options.link * image_width);
  std::vector<int> parent(seeds.size());
  std::iota(parent.begin(), parent.end(), 0);
  const auto find = [&](int a) {
    while (parent[a] != a) a = parent[a] = parent[parent[a]];
    return a;
  };
  const PointGrid grid(pts, link + 2 * max_scale);
  for (std::size_t a = 0; a < seeds.size(); ++a) {
    grid.within(pts[a], link + 2 * max_scale, [&](int b) {
      const float reach = link + scores[seeds[a]].scale + scores[seeds[b]].scale;
      const float dx = pts[a].x - pts[b].x, dy = pts[a].y - pts[b].y;
      if (dx * dx + dy * dy <= reach * reach) parent[find(static_cast<int>(a))] = find(b);
    });
  }
  std::vector<int> region_of(seeds.size(), -1);
  std::vector<ChangeRegion> regions;
  for (std::size_t a = 0; a < seeds.size(); ++a) {
    const int root = find(static_cast<int>(a));
    if (region_of[root] < 0) {
      region_of[root] = static_cast<int>(regions.size());
      regions.emplace_back();
    }
    regions[region_of[root]].members.push_back(seeds[a]);
  }
  for (ChangeRegion& g : regions) {
    float best = -std::numeric_limits<float>::infinity();
    double x0 = 1e30, y0 = 1e30, x1 = -1e30, y1 = -1e30;
    for (int i : g.members) {
      const FeatureScore& s = scores[i];
      best = std::max(best, s.likelihood);
      const double rad = options.box_margin * s.scale;
      x0 = std::min(x0, s.x - rad), y0 = std::min(y0, s.y - rad);
      x1 = std::max(x1, s.x + rad + 1), y1 = std::max(y1, s.y + rad + 1);
    }
    double excess = 0;
    for (int i : g.members) excess += scores[i].likelihood - options.min_score;
    excess -= best - options.min_score;
    g.box = Box(x0, y0, x1, y1).clipped(image_size.width, image_size.height);
    g.features = static_cast<int>(g.members.size());
    g.score = static_cast<float>(best + 0.5 * std::log1p(std::max(0.0, excess)));
  }
  std::sort(regions.begin(), regions.end(), [](const ChangeRegion& a, const ChangeRegion& b) {
    if (a.score != b.score) return a.score > b.score;
    return a.members.front() < b.members.front();
  });
  return regions;
}

}  // namespace changedet::sbow
