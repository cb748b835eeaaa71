#include "changedet/localization.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include "changedet/core/check.hpp"

namespace changedet {

void MapPositionFilterOptions::check() const {
  const auto finite_positive = [](double v) { return std::isfinite(v) && v > 0; };
  CHANGEDET_CHECK(finite_positive(observation_temperature),
                  "MapPositionFilterOptions.observation_temperature must be finite and > 0, got " << observation_temperature);
  CHANGEDET_CHECK(std::isfinite(motion_noise) && motion_noise >= 0,
                  "MapPositionFilterOptions.motion_noise must be finite and >= 0, got " << motion_noise);
  CHANGEDET_CHECK(finite_positive(motion_noise_floor),
                  "MapPositionFilterOptions.motion_noise_floor must be finite and > 0, got " << motion_noise_floor);
  CHANGEDET_CHECK(kidnap_probability >= 0 && kidnap_probability < 1,
                  "MapPositionFilterOptions.kidnap_probability must be in [0, 1), got " << kidnap_probability);
  CHANGEDET_CHECK(std::isfinite(confidence_radius) && confidence_radius >= 0,
                  "MapPositionFilterOptions.confidence_radius must be finite and >= 0, got " << confidence_radius);
  CHANGEDET_CHECK(lost_confidence >= 0 && lost_confidence <= 1,
                  "MapPositionFilterOptions.lost_confidence must be in [0, 1], got " << lost_confidence);
  CHANGEDET_CHECK(output_top >= 1, "MapPositionFilterOptions.output_top must be >= 1, got " << output_top);
}

MapPositionFilter::MapPositionFilter(std::vector<double> positions, const MapPositionFilterOptions& options)
    : positions_(std::move(positions)), options_(options) {
  options_.check();
  CHANGEDET_CHECK(!positions_.empty(), "MapPositionFilter: the map has no frames");
  for (std::size_t i = 0; i < positions_.size(); ++i) {
    CHANGEDET_CHECK(std::isfinite(positions_[i]), "MapPositionFilter: position of frame " << i << " is not finite");
    CHANGEDET_CHECK(i == 0 || positions_[i] >= positions_[i - 1],
                    "MapPositionFilter: positions must not decrease (frame " << i << ": " << positions_[i]
                                                                              << " after " << positions_[i - 1] << ")");
  }
  reset();
}

void MapPositionFilter::reset() {
  belief_.assign(positions_.size(), 1.0 / static_cast<double>(positions_.size()));
  steps_ = 0;
}

void MapPositionFilter::normalize() {
  const double sum = std::accumulate(belief_.begin(), belief_.end(), 0.0);
  if (!(sum > 0) || !std::isfinite(sum)) {  // nothing left anywhere: start again
    std::fill(belief_.begin(), belief_.end(), 1.0 / static_cast<double>(belief_.size()));
    return;
  }
  for (double& b : belief_) b /= sum;
}

void MapPositionFilter::predict(double advance, std::optional<double> sigma) {
  CHANGEDET_CHECK(std::isfinite(advance), "MapPositionFilter::predict: advance is not finite");
  CHANGEDET_CHECK(!sigma || (std::isfinite(*sigma) && *sigma >= 0),
                  "MapPositionFilter::predict: sigma must be finite and >= 0");
  const double s = sigma ? *sigma : options_.motion_noise * std::abs(advance) + options_.motion_noise_floor;
  const std::size_t n = positions_.size();
  scratch_.assign(n, 0.0);
  const double peak = *std::max_element(belief_.begin(), belief_.end());
  const double reach = 4 * s;
  // Frames holding less than 1e-6 of the peak are not moved one by one: their mass joins the
  // uniform kidnap term (where it would end up within a few steps anyway), so a step costs
  // O(frames near the mode x band) plus one pass, not O(frames x band).
  double faint = 0;
  // Sources in position order move their targets' window monotonically: two cursors instead
  // of binary searches; each source's weights are computed once into `weights`.
  std::size_t lo = 0, hi = 0;
  std::vector<double>& weights = weights_;
  for (std::size_t i = 0; i < n; ++i) {
    const double b = belief_[i];
    if (b < peak * 1e-6) {
      faint += b;
      continue;
    }
    const double centre = positions_[i] + advance;
    while (lo < n && positions_[lo] < centre - reach) ++lo;
    if (hi < lo) hi = lo;
    while (hi < n && positions_[hi] <= centre + reach) ++hi;
    if (s == 0 || lo == hi) {
      // No frame within reach (or an exact move): the nearest frame to the target takes it.
      auto it = std::lower_bound(positions_.begin(), positions_.end(), centre);
      std::size_t j = it == positions_.end() ? n - 1 : static_cast<std::size_t>(it - positions_.begin());
      if (it != positions_.end() && j > 0 && centre - positions_[j - 1] < positions_[j] - centre) --j;
      scratch_[j] += b;
      continue;
    }
    weights.resize(hi - lo);
    double total = 0;
    for (std::size_t j = lo; j < hi; ++j) {
      const double z = (positions_[j] - centre) / s;
      total += weights[j - lo] = std::exp(-0.5 * z * z);
    }
    const double scale = b / total;
    for (std::size_t j = lo; j < hi; ++j) scratch_[j] += scale * weights[j - lo];
  }
  const double uniform = (options_.kidnap_probability + (1 - options_.kidnap_probability) * faint) / static_cast<double>(n);
  for (std::size_t j = 0; j < n; ++j) belief_[j] = (1 - options_.kidnap_probability) * scratch_[j] + uniform;
  normalize();
}

void MapPositionFilter::update(const std::vector<std::pair<int, double>>& distances,
                               const std::function<bool(int)>& allowed) {
  const int n = static_cast<int>(positions_.size());
  // Check everything before touching the belief: a bad observation leaves it as it was.
  for (const auto& [frame, d] : distances) {
    CHANGEDET_CHECK(frame >= 0 && frame < n, "MapPositionFilter::update: frame " << frame << " is not in the map (0.."
                                                                                  << n - 1 << ")");
    CHANGEDET_CHECK(std::isfinite(d), "MapPositionFilter::update: distance of frame " << frame << " is not finite");
  }
  ++steps_;
  if (distances.empty()) return;
  std::vector<double> d;
  d.reserve(distances.size());
  for (const auto& fd : distances) d.push_back(fd.second);
  const double best = *std::min_element(d.begin(), d.end());
  const double worst = *std::max_element(d.begin(), d.end());
  std::nth_element(d.begin(), d.begin() + d.size() / 2, d.end());
  double spread = d[d.size() / 2] - best;
  if (!(spread > 0)) spread = std::max(worst - best, std::max(std::abs(best), 1.0) * 1e-9);
  const double tau = options_.observation_temperature * spread;
  // Likelihood per frame relative to the best listed one (whose is 1): unlisted frames as far
  // as the farthest listed one, one shared factor; a frame listed twice keeps its smaller
  // distance. Every belief holds at least the kidnap floor after predict(), and the factors
  // are >= exp(-(worst - best) / tau), so products stay far above double's underflow.
  const double unlisted = std::exp(-(worst - best) / tau);
  scratch_.assign(n, unlisted);
  for (const auto& fd : distances) scratch_[fd.first] = 0;
  for (const auto& [frame, dist] : distances) scratch_[frame] = std::max(scratch_[frame], std::exp(-(dist - best) / tau));
  double mass = 0;
  for (int j = 0; j < n; ++j) {
    belief_[j] = (allowed && !allowed(j)) ? 0.0 : belief_[j] * scratch_[j];
    mass += belief_[j];
  }
  if (!(mass > 0)) {
    // The belief lay only on frames this query may not use: start from uniform over the rest.
    for (int j = 0; j < n; ++j) belief_[j] = (allowed && !allowed(j)) ? 0.0 : scratch_[j];
  }
  normalize();
}

MapPositionEstimate MapPositionFilter::estimate() const {
  MapPositionEstimate e;
  const std::size_t n = belief_.size();
  const std::size_t best = static_cast<std::size_t>(std::max_element(belief_.begin(), belief_.end()) - belief_.begin());
  e.best_frame = static_cast<int>(best);
  const double r = options_.confidence_radius;
  auto lo = std::lower_bound(positions_.begin(), positions_.end(), positions_[best] - r);
  auto hi = std::upper_bound(positions_.begin(), positions_.end(), positions_[best] + r);
  double mass = 0, moment = 0;
  for (auto it = lo; it != hi; ++it) {
    const double b = belief_[static_cast<std::size_t>(it - positions_.begin())];
    mass += b;
    moment += b * *it;
  }
  e.confidence = std::min(1.0, mass);
  e.position = mass > 0 ? moment / mass : positions_[best];
  e.lost = e.confidence < options_.lost_confidence;
  double h = 0;
  for (double b : belief_)
    if (b > 0) h -= b * std::log(b);
  e.entropy = n > 1 ? std::clamp(h / std::log(static_cast<double>(n)), 0.0, 1.0) : 0.0;
  std::vector<std::size_t> order(n);
  std::iota(order.begin(), order.end(), std::size_t{0});
  const std::size_t k = std::min<std::size_t>(n, static_cast<std::size_t>(options_.output_top));
  std::partial_sort(order.begin(), order.begin() + k, order.end(), [&](std::size_t a, std::size_t b) {
    return belief_[a] > belief_[b] || (belief_[a] == belief_[b] && a < b);
  });
  for (std::size_t i = 0; i < k; ++i) e.top.push_back({static_cast<int>(order[i]), belief_[order[i]]});
  return e;
}

std::vector<double> MapPositionFilter::arc_length(const std::vector<Pose>& camera_to_world) {
  std::vector<double> s(camera_to_world.size(), 0.0);
  for (std::size_t i = 1; i < camera_to_world.size(); ++i) {
    const double step = (camera_to_world[i].t - camera_to_world[i - 1].t).norm();
    CHANGEDET_CHECK(std::isfinite(step), "MapPositionFilter::arc_length: pose " << i << " is not finite");
    s[i] = s[i - 1] + step;
  }
  return s;
}

}  // namespace changedet
