// Localization from a camera stream: a discrete Bayes filter (an HMM) over the frames of a
// view-sequence map. Depends on core only: it takes the map's frame positions, the query's
// motion and per-frame place-recognition distances, whoever computes them.
#pragma once

#include <cstddef>
#include <functional>
#include <optional>
#include <utility>
#include <vector>

#include "changedet/core/types.hpp"

namespace changedet {

struct MapPositionFilterOptions {
  /// Observation: the query's NBNN distances to its `observation_top_k` nearest map frames
  /// become log-likelihoods -(d - d_best) / (temperature * spread), spread = the median of
  /// those distances minus the best (the query's own scale, so queries of every image are
  /// comparable); frames not listed get the largest listed distance.
  double observation_temperature = 0.5;
  /// Motion: a move of `advance` map units (arc length along the map) spreads each frame's
  /// mass as a Gaussian of sigma = motion_noise * |advance| + motion_noise_floor units.
  double motion_noise = 0.3;
  double motion_noise_floor = 0.5;
  /// The robot may have been carried anywhere (kidnapped): this share of the predicted mass
  /// is spread uniformly over the map at every step.
  double kidnap_probability = 0.02;
  /// Confidence = posterior mass within confidence_radius units of the best frame; below
  /// lost_confidence the filter reports "lost".
  double confidence_radius = 2.0;
  double lost_confidence = 0.2;
  int output_top = 10;  ///< frames listed per estimate (the posterior's top, best first)
  void check() const;
};

/// One map frame and its posterior weight.
struct FrameWeight {
  int frame = 0;
  double weight = 0;
};

/// What the filter believes after a step.
struct MapPositionEstimate {
  std::vector<FrameWeight> top;  ///< highest posterior first, output_top at most
  int best_frame = -1;
  double position = 0;    ///< posterior mean arc length within confidence_radius of best_frame
  double confidence = 0;  ///< mass within confidence_radius of best_frame, in [0, 1]
  bool lost = true;
  double entropy = 0;     ///< of the posterior, normalised to [0, 1] by log(frames)
};

/// A discrete Bayes filter over the frames of a map. Frames are positioned by arc length
/// along the map in any monotone unit; the options' distances are in that unit. The online
/// detector (DetectionStream) measures it in the map's median frame step, so the defaults
/// mean "frames at the map's typical spacing" whatever the map's speed or frame rate
/// (docs/localization.md has the measurements behind them). Not thread-safe: one filter
/// per stream.
class MapPositionFilter {
 public:
  /// `positions[i]`: frame i's arc length, non-decreasing and finite. Starts uniform.
  explicit MapPositionFilter(std::vector<double> positions, const MapPositionFilterOptions& options = {});

  /// Back to "anywhere on the map" (uniform): after a kidnap the caller knows of, or to start.
  void reset();
  /// Motion update: the robot moved `advance` map units (negative: backwards) with the
  /// options' noise; `sigma` (>= 0) overrides the noise for this step when given.
  void predict(double advance, std::optional<double> sigma = std::nullopt);
  /// Observation update from (frame, NBNN distance) pairs of the query's nearest frames.
  /// `allowed` (optional) removes frames a query may not use (their weight becomes 0).
  /// An empty list leaves the belief unchanged (nothing was observed).
  void update(const std::vector<std::pair<int, double>>& distances,
              const std::function<bool(int)>& allowed = nullptr);
  /// The belief now.
  MapPositionEstimate estimate() const;

  const std::vector<double>& posterior() const { return belief_; }
  const std::vector<double>& positions() const { return positions_; }
  const MapPositionFilterOptions& options() const { return options_; }
  std::size_t size() const { return positions_.size(); }
  /// Steps (predict + update pairs) since the last reset.
  std::size_t steps() const { return steps_; }

  /// Arc length of a camera-to-world path (cumulative distance of the camera centres, 0 first).
  static std::vector<double> arc_length(const std::vector<Pose>& camera_to_world);

 private:
  void normalize();
  std::vector<double> positions_;
  MapPositionFilterOptions options_;
  std::vector<double> belief_, scratch_, weights_;
  std::size_t steps_ = 0;
};

}  // namespace changedet
