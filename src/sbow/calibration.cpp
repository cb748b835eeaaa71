// ScoreCalibration: quantiles of a map's static-feature scores, stored in the map.
#include <algorithm>
#include <cmath>

#include "changedet/core/serialize.hpp"
#include "changedet/sbow.hpp"

namespace changedet::sbow {

namespace {
// Layout 1: samples, quantiles. Layout 2 adds the scorer revision the scores came from.
constexpr std::uint32_t kCalibrationLayout = 2;
constexpr std::size_t kMinSamples = 100;
}  // namespace

ScoreCalibration ScoreCalibration::FromScores(std::vector<float> scores, std::uint32_t scorer_revision) {
  CHANGEDET_CHECK(scores.size() >= kMinSamples,
                  "ScoreCalibration: needs at least " << kMinSamples << " scores, got " << scores.size());
  for (float s : scores) CHANGEDET_CHECK(std::isfinite(s), "ScoreCalibration: a score is not finite (" << s << ")");
  std::sort(scores.begin(), scores.end());
  const std::size_t n = scores.size();
  std::vector<double> levels;
  for (int k = 0; k <= 99; ++k) levels.push_back(k / 100.0);
  for (int k = 991; k <= 999; ++k) levels.push_back(k / 1000.0);
  for (int k = 9991; k <= 9999; ++k) levels.push_back(k / 10000.0);
  ScoreCalibration c;
  c.samples_ = n;
  for (double p : levels) {
    // Only where at least 5 scores lie above the level: the tail's quantiles need support.
    if ((1 - p) * n < 5 && p > 0) continue;
    const double at = p * (n - 1);
    const std::size_t i = static_cast<std::size_t>(at);
    const double f = at - i;
    const double v = i + 1 < n ? (1 - f) * scores[i] + f * scores[i + 1] : scores[i];
    c.quantiles_.emplace_back(static_cast<float>(p), static_cast<float>(v));
  }
  // The maximum closes the table at level 1 - 0.5 / n.
  c.quantiles_.emplace_back(static_cast<float>(1 - 0.5 / n), scores.back());
  c.scorer_revision_ = scorer_revision;
  return c;
}

float ScoreCalibration::false_alarm(float score) const {
  CHANGEDET_CHECK(!quantiles_.empty(), "ScoreCalibration::false_alarm: an empty calibration");
  if (!(score > quantiles_.front().second)) return 1.0f;  // NaN too: no evidence of a change
  if (score >= quantiles_.back().second) return static_cast<float>(0.5 / samples_);
  // The first quantile above the score; linear in level between it and the one before.
  const auto it = std::upper_bound(quantiles_.begin(), quantiles_.end(), score,
                                   [](float s, const std::pair<float, float>& q) { return s < q.second; });
  const auto& hi = *it;
  const auto& lo = *(it - 1);
  const float span = hi.second - lo.second;
  const float t = span > 0 ? (score - lo.second) / span : 1.0f;
  const float level = lo.first + t * (hi.first - lo.first);
  return std::clamp(1.0f - level, static_cast<float>(0.5 / samples_), 1.0f);
}

std::vector<std::uint8_t> ScoreCalibration::bytes() const {
  ByteWriter w;
  w.put_u32(kCalibrationLayout);
  w.put_u32(scorer_revision_);
  w.put_u64(samples_);
  w.put_u64(quantiles_.size());
  for (const auto& [p, v] : quantiles_) {
    w.put_f32(p);
    w.put_f32(v);
  }
  return w.take();
}

ScoreCalibration ScoreCalibration::Read(const std::uint8_t* data, std::size_t size, const std::string& context) {
  ByteReader r(data, size, context);
  const std::uint32_t layout = r.get_u32();
  CHANGEDET_IO_CHECK(layout == 1 || layout == kCalibrationLayout,
                     context << ": calibration layout " << layout
                             << (layout > kCalibrationLayout ? " (a newer changedet wrote it)" : "")
                             << "; this build reads layouts 1 and " << kCalibrationLayout);
  ScoreCalibration c;
  c.scorer_revision_ = layout == 1 ? 1 : r.get_u32();
  c.samples_ = r.get_u64();
  CHANGEDET_IO_CHECK(c.samples_ >= kMinSamples && c.samples_ <= (std::uint64_t(1) << 40),
                     context << ": calibration from " << c.samples_ << " scores (at least " << kMinSamples << ")");
  const std::size_t n = r.get_count(8, "quantiles");
  CHANGEDET_IO_CHECK(n >= 2, context << ": calibration with " << n << " quantiles (at least 2)");
  for (std::size_t i = 0; i < n; ++i) {
    const float p = r.get_f32(), v = r.get_f32();
    CHANGEDET_IO_CHECK(std::isfinite(p) && std::isfinite(v) && p >= 0 && p < 1,
                       context << ": calibration quantile " << i << " (" << p << ", " << v << ") is not usable");
    if (i > 0)
      CHANGEDET_IO_CHECK(p > c.quantiles_.back().first && v >= c.quantiles_.back().second,
                         context << ": calibration quantiles are not increasing at " << i);
    c.quantiles_.emplace_back(p, v);
  }
  r.expect_end();
  return c;
}

}  // namespace changedet::sbow
