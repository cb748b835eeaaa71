// DetectionStream: the online detector (a robot's camera stream, one frame at a time); part
// of the changedet facade (changedet/changedet.hpp includes every part).
//
//   changedet::DetectionStream stream(map);              // map: a loaded ChangeDetector
//   for (...) {
//     changedet::StreamFrame f = stream.push(image, t);  // localization + change scores
//     if (!f.lost) use(f.detection.regions);
//   }
#pragma once

#include <chrono>
#include <cmath>
#include <map>
#include <mutex>
#include <optional>
#include <vector>

#include "changedet/facade/detector.hpp"
#include "changedet/localization.hpp"

namespace changedet {

/// Where a stream frame's change references come from.
enum class StreamReferences {
  /// The frame's own single-frame top-R unless the posterior contradicts its top-1 (holds
  /// less than veto_mass within the filter's confidence_radius of it), else the posterior's:
  /// the filter vetoes single-frame localizations the stream rules out (default).
  Checked,
  Posterior,    ///< always the posterior's keyframes (posterior_references)
  SingleFrame,  ///< always the frame's own top-R, as ChangeDetector::detect
};

inline const char* stream_references_name(StreamReferences r) {
  switch (r) {
    case StreamReferences::Checked: return "checked";
    case StreamReferences::Posterior: return "posterior";
    case StreamReferences::SingleFrame: return "single";
  }
  return "?";
}

/// "checked", "posterior" or "single"; throws std::invalid_argument otherwise.
inline StreamReferences parse_stream_references(const std::string& name) {
  for (StreamReferences r : {StreamReferences::Checked, StreamReferences::Posterior, StreamReferences::SingleFrame})
    if (name == stream_references_name(r)) return r;
  CHANGEDET_CHECK(false, "unknown stream references '" << name << "' (checked, posterior, single)");
  return StreamReferences::Checked;
}

struct StreamOptions {
  MapPositionFilterOptions filter;
  /// Map frames whose NBNN distances the filter sees per frame (the observation).
  int observation_top_k = 50;
  /// The stream's own visual odometry: a standstill moves the belief by nothing; otherwise
  /// the move is the map's speed prior times the time since the last frame.
  bool use_odometry = true;
  /// The stream's camera for its odometry; unset: the map's focal guess on the frame size.
  std::optional<CameraIntrinsics> camera;
  /// Score changes on every frame (false: localization only, ~10x cheaper).
  bool detect_changes = true;
  /// Posterior references: keyframes of posterior weight >= this times the best one's
  /// (0 < value <= 1).
  double min_reference_weight = 0.05;
  StreamReferences references = StreamReferences::Checked;
  /// Checked references: the frame's own top-1 is contradicted when the posterior holds less
  /// than this mass within the filter's confidence_radius of it (0 <= value <= 1).
  double veto_mass = 0.01;
  /// Per-frame detection options (scorer, top_r, exclusion; the exclusion also removes
  /// frames from the filter's belief).
  DetectOptions detect;
  void check() const {
    filter.check();
    CHANGEDET_CHECK(observation_top_k >= 1, "StreamOptions.observation_top_k must be >= 1, got " << observation_top_k);
    CHANGEDET_CHECK(min_reference_weight > 0 && min_reference_weight <= 1,
                    "StreamOptions.min_reference_weight must be in (0, 1], got " << min_reference_weight);
    CHANGEDET_CHECK(!camera || camera->valid(), "StreamOptions.camera is not a valid camera");
    CHANGEDET_CHECK(veto_mass >= 0 && veto_mass <= 1, "StreamOptions.veto_mass must be in [0, 1], got " << veto_mass);
  }
};

/// Per-frame overrides of StreamOptions (e.g. an evaluation's exclusion that moves with the
/// frame, or change scores only on some frames).
struct StreamFrameOptions {
  std::optional<DetectOptions> detect;  ///< unset: StreamOptions::detect
  std::optional<bool> detect_changes;   ///< unset: StreamOptions::detect_changes
};

/// What the online detector says about one frame.
struct StreamFrame {
  std::size_t index = 0;      ///< 0-based position in the stream (since construction or reset)
  double timestamp = 0;       ///< seconds (the given one, or index / map frame rate)
  std::vector<FrameWeight> localization;  ///< the posterior's top map frames, best first
  double confidence = 0;      ///< posterior mass near the best frame, [0, 1]
  bool lost = true;           ///< the posterior is too flat to say where the robot is
  double position = 0;        ///< the best estimate's arc length along the map (map units)
  double advance = 0;         ///< the motion the filter predicted since the previous frame
  OdometryStatus motion = OdometryStatus::FirstFrame;  ///< the stream's VO on this frame
  std::vector<QueryResult> observation;  ///< this frame's own NBNN top (single-frame localization)
  DetectionResult detection;  ///< change scores and regions (empty when detect_changes is off)
  bool references_from_posterior = false;  ///< detection's references came from the posterior
  std::map<std::string, double> ms;  ///< localize, filter, odometry, detect, total
};

/// The online detector over one loaded map: feed it frames in time order; it keeps a
/// posterior over the map position (MapPositionFilter) and scores each frame's changes
/// against references drawn from that posterior. The map (ChangeDetector) must outlive the
/// stream and may serve any number of streams and queries at once; one stream is one
/// robot's camera: push() calls are serialised by a mutex.
class DetectionStream {
 public:
  explicit DetectionStream(const ChangeDetector& map, const StreamOptions& options = {})
      : map_(&checked(map, options)), options_(options), filter_(in_steps(map_positions(map), &step_), options.filter) {
    speed_ = speed_prior(map, &map_frame_interval_);
    for (int k : map.keyframes())
      if (ChangeDetector::allowed_frame(k, options.detect)) keyframes_.push_back(k);
  }

  /// The next frame (gray or BGR uint8, any size: scaled to the map's internally) taken at
  /// `timestamp` seconds (unset: one map frame interval after the previous frame). Throws
  /// std::invalid_argument on an empty or unusable image, a timestamp before the previous
  /// one, or a frame whose size differs from the stream's first frame; the stream's state is
  /// then unchanged (the next good frame continues it; reset() starts over).
  StreamFrame push(const cv::Mat& image, std::optional<double> timestamp = std::nullopt,
                   const StreamFrameOptions& frame_options = {}) {
    std::lock_guard<std::mutex> lock(mutex_);
    const DetectOptions& d = frame_options.detect ? *frame_options.detect : options_.detect;
    const bool detect_changes = frame_options.detect_changes.value_or(options_.detect_changes);
    CHANGEDET_CHECK(d.top_r >= 0, "DetectionStream::push: DetectOptions.top_r must be >= 0, got " << d.top_r);
    check_image(image, "DetectionStream::push: frame " + std::to_string(index_), 16);
    CHANGEDET_CHECK(frame_size_.empty() || image.size() == frame_size_,
                    "DetectionStream::push: frame " << index_ << " is " << image.cols << "x" << image.rows
                                                    << ", the stream's frames are " << frame_size_.width << "x"
                                                    << frame_size_.height << " (reset() to start a new stream)");
    const double t = timestamp.value_or(index_ == 0 ? 0.0 : last_time_ + map_frame_interval_);
    CHANGEDET_CHECK(std::isfinite(t), "DetectionStream::push: timestamp of frame " << index_ << " is not finite");
    CHANGEDET_CHECK(index_ == 0 || t >= last_time_, "DetectionStream::push: frame " << index_ << " at " << t
                                                                                  << " s is before the previous one ("
                                                                                  << last_time_ << " s)");
    StreamFrame out;
    out.index = index_;
    out.timestamp = t;
    StageTimer sw;
    const cv::Mat work = map_->to_map_size(image);
    // Observation first (it may throw on a bad image: nothing has changed yet).
    DetectOptions loc = d;
    loc.top_r = 0;
    out.observation = map_->localize(work, options_.observation_top_k, loc);
    out.ms["localize"] = sw.lap();

    // Motion: the stream's own VO says whether it moved; the map's speed says how far.
    out.motion = OdometryStatus::FirstFrame;
    if (options_.use_odometry) {
      if (!vo_) vo_.emplace(camera_for(image), map_->options().egomotion);
      cv::Mat gray;
      if (image.channels() == 1) gray = image;
      else cv::cvtColor(image, gray, image.channels() == 4 ? cv::COLOR_BGRA2GRAY : cv::COLOR_BGR2GRAY);
      out.motion = vo_->process(gray).status;
    }
    out.ms["odometry"] = sw.lap();
    if (index_ > 0) {
      const double dt = t - last_time_;
      double advance = speed_ * dt;
      std::optional<double> sigma;
      if (out.motion == OdometryStatus::Standstill) advance = 0;
      else if (out.motion != OdometryStatus::Ok && out.motion != OdometryStatus::PureRotation && options_.use_odometry)
        sigma = 2 * (options_.filter.motion_noise * advance + options_.filter.motion_noise_floor);  // VO could not tell
      filter_.predict(advance, sigma);
      out.advance = advance * step_;
    }
    std::vector<std::pair<int, double>> obs;
    obs.reserve(out.observation.size());
    for (const auto& q : out.observation) obs.push_back({q.frame, q.distance});
    if (d.exclude_frame >= 0 && d.exclusion > 0)
      filter_.update(obs, [&d](int f) { return ChangeDetector::allowed_frame(f, d); });
    else
      filter_.update(obs);
    const MapPositionEstimate e = filter_.estimate();
    out.localization = e.top;
    out.confidence = e.confidence;
    out.lost = e.lost;
    out.position = e.position * step_;
    out.ms["filter"] = sw.lap();

    if (detect_changes) {
      const std::vector<int> references = choose_references(out.observation, e.best_frame, d, &out.references_from_posterior);
      out.detection = map_->detect_with_references(image, references, d, work);
      out.detection.localization = out.observation;
    }
    out.ms["detect"] = sw.lap();
    out.ms["total"] = out.ms["localize"] + out.ms["odometry"] + out.ms["filter"] + out.ms["detect"];
    frame_size_ = image.size();
    last_time_ = t;
    ++index_;
    return out;
  }

  /// Forget the stream: the belief goes back to uniform ("anywhere on the map"), the
  /// odometry restarts and the next frame is index 0 (after a known kidnap, or a new run).
  void reset() {
    std::lock_guard<std::mutex> lock(mutex_);
    filter_.reset();
    vo_.reset();
    frame_size_ = cv::Size();
    index_ = 0;
    last_time_ = 0;
  }

  /// The change references the posterior gives now: its mass gathered on the keyframes
  /// allowed by `detect` (each frame's weight to its nearest keyframe, as SPEC.md maps
  /// retrieved frames), the top R (detect.top_r, else the map's) of weight >= min_reference_weight
  /// times the best one's.
  std::vector<int> references(const DetectOptions& detect) const {
    std::lock_guard<std::mutex> lock(mutex_);
    return posterior_references(detect.top_r > 0 ? detect.top_r : map_->options().localization.top_r, detect);
  }

  /// The change references of the last frame pushed, as options().references says (what
  /// push() scores against when it detects changes); needs that frame's observation.
  std::vector<int> references(const StreamFrame& frame, const DetectOptions& detect) const {
    std::lock_guard<std::mutex> lock(mutex_);
    bool from_posterior = false;
    return choose_references(frame.observation, frame.localization.empty() ? -1 : frame.localization.front().frame,
                             detect, &from_posterior);
  }

  /// Frames pushed since construction or the last reset.
  std::size_t frames() const { return index_; }
  const MapPositionFilter& filter() const { return filter_; }
  const StreamOptions& options() const { return options_; }
  /// The map's speed prior: map units (metres with poses) per second.
  double map_speed() const { return speed_ * step_; }
  /// The map's median frame step (map units): the filter's unit of length.
  double map_step() const { return step_; }

  /// Each map frame's arc length: metres along the map's poses when every frame has one,
  /// else along its (metric or unit-step) odometry, else the frame index.
  static std::vector<double> map_positions(const ChangeDetector& map) {
    const auto& frames = map.frames();
    std::vector<Pose> poses;
    for (const auto& f : frames)
      if (f.pose) poses.push_back(*f.pose);
    if (!frames.empty() && poses.size() == frames.size()) return MapPositionFilter::arc_length(poses);
    std::vector<double> s(frames.size(), 0.0);
    const auto& odo = map.odometry();
    const bool have_odometry = odo.size() == frames.size();
    for (std::size_t i = 1; i < s.size(); ++i) s[i] = s[i - 1] + (have_odometry ? odo[i].t.norm() : 1.0);
    if (!s.empty() && s.back() <= 0)  // the odometry never moved: index instead
      for (std::size_t i = 0; i < s.size(); ++i) s[i] = static_cast<double>(i);
    return s;
  }

 private:
  static const ChangeDetector& checked(const ChangeDetector& map, const StreamOptions& options) {
    options.check();
    CHANGEDET_CHECK(map.has_map(), "DetectionStream: the detector has no map (build_map or load first)");
    return map;
  }

  // Positions divided by their median positive step (written to `step`; 1 when none moves).
  static std::vector<double> in_steps(std::vector<double> positions, double* step) {
    std::vector<double> steps;
    for (std::size_t i = 1; i < positions.size(); ++i)
      if (positions[i] > positions[i - 1]) steps.push_back(positions[i] - positions[i - 1]);
    *step = 1.0;
    if (!steps.empty()) {
      std::nth_element(steps.begin(), steps.begin() + steps.size() / 2, steps.end());
      *step = steps[steps.size() / 2];
    }
    for (double& p : positions) p /= *step;
    return positions;
  }

  // Map steps per second: one step per median time between map frames (`interval`; 1 s
  // when the map has no increasing time stamps, as sequence folders count frames).
  static double speed_prior(const ChangeDetector& map, double* interval) {
    const auto& frames = map.frames();
    std::vector<double> dts;
    for (std::size_t i = 1; i < frames.size(); ++i) {
      const double dt = frames[i].timestamp - frames[i - 1].timestamp;
      if (dt > 0 && std::isfinite(dt)) dts.push_back(dt);
    }
    *interval = 1.0;
    if (!dts.empty() && dts.size() * 2 >= frames.size()) {
      std::nth_element(dts.begin(), dts.begin() + dts.size() / 2, dts.end());
      *interval = dts[dts.size() / 2];
    }
    return 1.0 / *interval;
  }

  // options().references applied to a frame's observation and the posterior's best frame.
  std::vector<int> choose_references(const std::vector<QueryResult>& observation, int best_frame,
                                     const DetectOptions& d, bool* from_posterior) const {
    const int r = d.top_r > 0 ? d.top_r : map_->options().localization.top_r;
    bool single = options_.references == StreamReferences::SingleFrame;
    if (options_.references == StreamReferences::Checked && !observation.empty() && best_frame >= 0) {
      // Contradicted: the posterior holds almost nothing near the frame's own top-1.
      const std::vector<double>& pos = filter_.positions();
      const double at = pos[observation.front().frame], r0 = options_.filter.confidence_radius;
      double mass = 0;
      for (auto it = std::lower_bound(pos.begin(), pos.end(), at - r0); it != pos.end() && *it <= at + r0; ++it)
        mass += filter_.posterior()[static_cast<std::size_t>(it - pos.begin())];
      single = mass >= options_.veto_mass;
    }
    *from_posterior = !single;
    if (!single) return posterior_references(r, d);
    std::vector<QueryResult> top(observation.begin(), observation.begin() + std::min<std::size_t>(r, observation.size()));
    return map_->references_for(top, d);
  }

  std::vector<int> posterior_references(int r, const DetectOptions& d) const {
    const std::vector<double>& belief = filter_.posterior();
    const bool same = d.exclude_frame == options_.detect.exclude_frame && d.exclusion == options_.detect.exclusion;
    std::vector<int> allowed_keyframes;
    if (!same)
      for (int k : map_->keyframes())
        if (ChangeDetector::allowed_frame(k, d)) allowed_keyframes.push_back(k);
    const std::vector<int>& keyframes = same ? keyframes_ : allowed_keyframes;
    if (keyframes.empty()) return {};
    const double peak = *std::max_element(belief.begin(), belief.end());
    std::map<int, double> mass;
    for (std::size_t j = 0; j < belief.size(); ++j) {
      if (belief[j] < peak * 1e-4) continue;
      mass[ChangeDetector::nearest_keyframe(static_cast<int>(j), keyframes)] += belief[j];
    }
    std::vector<std::pair<double, int>> ranked;
    for (const auto& [k, w] : mass) ranked.push_back({w, k});
    std::sort(ranked.begin(), ranked.end(), [](const auto& a, const auto& b) {
      return a.first > b.first || (a.first == b.first && a.second < b.second);
    });
    std::vector<int> out;
    for (const auto& [w, k] : ranked) {
      if (static_cast<int>(out.size()) >= r || w < options_.min_reference_weight * ranked.front().first) break;
      out.push_back(k);
    }
    return out;
  }

  CameraIntrinsics camera_for(const cv::Mat& image) const {
    if (options_.camera) return *options_.camera;
    const double f = map_->options().focal_guess * image.cols;
    return CameraIntrinsics(f, f, (image.cols - 1) / 2.0, (image.rows - 1) / 2.0, image.cols, image.rows);
  }

  const ChangeDetector* map_;
  StreamOptions options_;
  double step_ = 1;  // the map's median frame step, set while filter_ is made (declared before it)
  MapPositionFilter filter_;
  std::vector<int> keyframes_;  // allowed by options.detect, ascending
  std::optional<VisualOdometry> vo_;
  double speed_ = 1, map_frame_interval_ = 1;
  cv::Size frame_size_;
  std::size_t index_ = 0;
  double last_time_ = 0;
  mutable std::mutex mutex_;
};

}  // namespace changedet
