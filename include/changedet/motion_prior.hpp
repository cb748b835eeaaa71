// The motion prior (SPEC.md §2): 4-D motion features from feature tracks over a
// unit-length ego-motion, clustered by mutual-nearest-neighbour consistency into a
// vocabulary of motion words, and the query-time test "is this image motion one that
// static scene points never show?".
//
//   MotionPriorLearner learner(options);
//   learner.add_tracks(tracks, anomaly_flags, image_width);      // once per sequence
//   MotionVocabulary vocabulary = learner.learn();               // stats(): what it did
//   bool odd = vocabulary.is_anomalous(xq, yq, xr, yr, width);   // MotionAnomalyTest
//   vocabulary.save(map_writer);                                 // "motion_prior.vocabulary"
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "changedet/core/check.hpp"
#include "changedet/core/map_file.hpp"
#include "changedet/core/types.hpp"

namespace changedet {

/// A 4-D motion (x_start, y_start, x_end, y_end) in pixels: a track's positions at the
/// start and the end of a unit-length ego-motion, or at query time a query feature's
/// position and its matched reference feature's position.
struct MotionFeature {
  float x0 = 0, y0 = 0, x1 = 0, y1 = 0;

  MotionFeature() = default;
  MotionFeature(float a, float b, float c, float d) : x0(a), y0(b), x1(c), y1(d) {}
  /// The same motion run backwards: (x1, y1, x0, y0).
  MotionFeature reversed() const { return {x1, y1, x0, y0}; }
  /// Euclidean distance in the 4-D space.
  double distance(const MotionFeature& o) const;
  bool finite() const;
  bool operator==(const MotionFeature& o) const {
    return x0 == o.x0 && y0 == o.y0 && x1 == o.x1 && y1 == o.y1;
  }
};

/// How the 1-NN searches of the clustering are done.
enum class MotionSearch {
  kKdTree,     ///< FLANN single kd-tree, exact (the default, SPEC.md)
  kBruteForce  ///< exhaustive scan: the reference the kd-tree is checked against
};

/// Parameters of the motion prior; defaults are SPEC.md's.
struct MotionPriorOptions {
  int database_size = 10000;  ///< N: features drawn at random per clustering round
  int rounds = 100;           ///< random databases
  int words = 1000;           ///< motion words kept (the features with the most passes)
  /// Tm: anomaly threshold in pixels of a `reference_width`-wide image. 0 (default) =
  /// calibrated at learning time: the (1 - tm_false_alarm) quantile of the nearest-word
  /// distances of held-out training motions (docs/motion_prior.md: SPEC.md's fixed 10 px
  /// judges ~97 % of correct static matches anomalous). Set 10 for the paper's value.
  double tm = 0.0;
  /// Calibration target: the share of held-out static training motions judged anomalous.
  double tm_false_alarm = 0.05;
  /// Training motions held out of the clustering for the calibration (at most a fifth of
  /// the stored features).
  std::size_t calibration_features = 20000;
  int reference_width = 1024; ///< image width Tm refers to; Tm scales linearly with the width
  /// Unit-length ego-motion as a frame offset: used when no poses are given (SPEC.md: the
  /// keyframe spacing, 10).
  int unit_offset = 10;
  /// Unit length in pose units (metres) when poses are given: the end frame of a motion
  /// feature starting at frame i is the first frame at which the path length from i
  /// reaches it. 0 = automatic: unit_offset times the median per-frame step of the poses.
  double unit_length = 0.0;
  bool use_poses = true;       ///< use poses (when given) for a metric unit length
  bool skip_anomaly = true;    ///< drop features spanning an anomaly ego-motion frame
  bool both_directions = true; ///< store (start, end) and (end, start) for every track piece
  /// Also learn the track pieces shorter than the unit (every end frame up to the unit's
  /// end, and up to the track's end when it stops earlier): a retrieved reference lies
  /// anywhere from 0 to about one unit from the query, not exactly one unit away.
  /// false = SPEC.md's single unit-length piece per start frame.
  bool all_offsets = true;
  int start_stride = 1;        ///< a feature starts at every start_stride-th frame of a track
  /// Features kept by the learner at most (uniform reservoir sample beyond it, seeded),
  /// so a 17,000-frame map does not hold every feature in memory. 0 = unlimited.
  std::size_t max_features = 4000000;
  std::uint64_t seed = 1;      ///< random databases and the reservoir sample
  MotionSearch search = MotionSearch::kKdTree;
  int threads = 0;             ///< clustering threads; 0 = OpenCV's setting

  /// Throws std::invalid_argument naming the first bad field.
  void check() const;
};

/// What learning did.
struct MotionPriorStats {
  // Collection (add_tracks / add_features).
  std::size_t tracks = 0;                     ///< tracks given
  std::size_t features_seen = 0;              ///< 4-D features formed (both directions counted)
  std::size_t features_skipped_anomaly = 0;   ///< dropped for spanning an anomaly ego-motion frame
  std::size_t features_skipped_invalid = 0;   ///< non-finite points, or no end frame within the track
  std::size_t features_stored = 0;            ///< held for clustering (after the reservoir cap)
  double unit_length = 0;                     ///< metric unit of the last add_tracks with poses (0: frame offset)
  // Clustering (learn).
  std::size_t database_size = 0;              ///< N actually used (all features when fewer than N)
  int rounds = 0;                             ///< rounds actually run (1 when every round is the same)
  std::size_t words = 0;                      ///< motion words output
  /// pass_histogram[p] = number of stored features that passed p consistency checks,
  /// p = 0..options.rounds (counts scaled to options.rounds when a single round stood for all).
  std::vector<std::size_t> pass_histogram;
  int min_word_passes = 0;                    ///< passes of the weakest word kept
  double mutual_share = 0;                    ///< passes / queries over all rounds
  // Threshold (learn).
  double tm = 0;                              ///< Tm of the vocabulary, pixels of a reference_width-wide image
  bool tm_calibrated = false;                 ///< true: tm came from held-out motions (options.tm == 0)
  std::size_t calibration_features = 0;       ///< held-out motions used for it
  /// Held-out motions' nearest-word distance quantiles (reference-width pixels):
  /// 50, 90, 95 and 99 %.
  double calibration_q50 = 0, calibration_q90 = 0, calibration_q95 = 0, calibration_q99 = 0;
  double collect_ms = 0, cluster_ms = 0;
};

/// The motion vocabulary: motion words with a FLANN kd-tree over them. Immutable after
/// construction, cheap to copy (the index is shared), and thread-safe for queries.
class MotionVocabulary : public MotionAnomalyTest {
 public:
  static constexpr const char* kSection = "motion_prior.vocabulary";

  /// An empty vocabulary (size() == 0): every motion is anomalous.
  MotionVocabulary();
  /// Bounds of Tm (pixels of a reference_width-wide image): threshold_px stays a finite,
  /// positive number for every image width.
  static constexpr double kMinTm = 1e-6;
  static constexpr double kMaxTm = 1e6;
  /// Words in pixels of an image `image_width` columns wide; `tm` in pixels of a
  /// `reference_width`-wide image. Throws std::invalid_argument on non-finite words or
  /// bad widths/threshold.
  MotionVocabulary(std::vector<MotionFeature> words, int image_width, double tm = 10.0,
                   int reference_width = 1024);

  std::size_t size() const { return words_.size(); }
  bool empty() const { return words_.empty(); }
  const std::vector<MotionFeature>& words() const { return words_; }
  int image_width() const { return image_width_; }
  double tm() const { return tm_; }
  int reference_width() const { return reference_width_; }
  /// Tm in pixels of an image `image_width` columns wide: tm * image_width / reference_width.
  double threshold_px(int image_width) const;

  /// Distance from q (pixels of an `image_width`-wide image) to the nearest word, in
  /// pixels of that image; +infinity for an empty vocabulary. `word` gets its index (-1 if none).
  double nearest_distance(const MotionFeature& q, int image_width, int* word = nullptr) const;
  /// The same for many motions at once (parallel).
  std::vector<double> nearest_distances(const std::vector<MotionFeature>& q, int image_width) const;
  /// nearest_distance(q) > threshold_px(image_width).
  bool is_anomalous(const MotionFeature& q, int image_width) const;
  bool is_anomalous(float xq, float yq, float xr, float yr, int image_width) const override;

  /// The map-file section's bytes, and back. from_bytes throws IoError naming `context`.
  std::vector<std::uint8_t> to_bytes() const;
  static MotionVocabulary from_bytes(const std::uint8_t* data, std::size_t size, const std::string& context);
  /// Adds the section "motion_prior.vocabulary" to a map being written.
  void save(MapFileWriter& map) const;
  /// Reads the section; IoError when it is missing or corrupt (names file and section).
  static MotionVocabulary load(const MapFileReader& map);

 private:
  struct Index;
  std::vector<MotionFeature> words_;
  int image_width_ = 1024;
  double tm_ = 10.0;
  int reference_width_ = 1024;
  std::shared_ptr<const Index> index_;
};

/// Mutual-nearest-neighbour consistency clustering (SPEC.md §2) on given features:
/// `rounds` random databases of `database_size` features, each feature's 1-NN among the
/// other N−1, a pass when it is also its neighbour's 1-NN. Returns the indices (into
/// `features`) of the `words` features with the most passes, most passes first (ties in a
/// seeded random order). With fewer features than N, the database is all of them (every
/// round would be the same, so one is run and its passes count for all rounds) and the
/// words kept shrink in proportion, ceil(words * M / N); features that never passed are
/// never words. `passes` (optional) gets every feature's pass count. progress(rounds done,
/// rounds), when given, is called after every round (from the worker threads, the calling
/// thread among them, one call at a time); an exception it throws stops the clustering and is
/// rethrown.
std::vector<std::size_t> cluster_motion_features(const std::vector<MotionFeature>& features,
                                                 const MotionPriorOptions& options,
                                                 MotionPriorStats* stats = nullptr,
                                                 std::vector<int>* passes = nullptr,
                                                 const std::function<void(std::size_t, std::size_t)>& progress = {});

/// Collects motion features from tracks, then learns the vocabulary.
class MotionPriorLearner {
 public:
  explicit MotionPriorLearner(MotionPriorOptions options = {});

  const MotionPriorOptions& options() const { return options_; }

  /// Adds the motion features of one sequence's tracks. `anomaly[f]` flags frame f as an
  /// anomaly ego-motion frame (empty = none; otherwise it must cover every frame the tracks
  /// reach). `poses[f]` (optional, camera-to-world) gives a metric unit length. Features
  /// are stored in pixels of the first sequence's width; later sequences of another width
  /// are rescaled to it.
  void add_tracks(const std::vector<Track>& tracks, const std::vector<bool>& anomaly, int image_width,
                  const std::vector<Pose>& poses = {});
  /// Adds ready-made 4-D features (pixels of an `image_width`-wide image), as they are:
  /// no reversal, no anomaly filter.
  void add_features(const std::vector<MotionFeature>& features, int image_width);

  /// Features held for clustering, in pixels of image_width().
  const std::vector<MotionFeature>& features() const { return features_; }
  int image_width() const { return image_width_; }
  /// Clusters the stored features and returns the vocabulary (throws std::runtime_error
  /// when no feature was collected). With options.tm == 0 a seeded sample of the features
  /// (calibration_features, at most a fifth) is held out of the clustering and sets Tm;
  /// with fewer than 50 features there is nothing to hold out and Tm falls back to 10
  /// (stats().tm_calibrated = false). progress: as for cluster_motion_features.
  MotionVocabulary learn(const std::function<void(std::size_t, std::size_t)>& progress = {});
  const MotionPriorStats& stats() const { return stats_; }
  void clear();

  /// For every frame i < frame_count, the frame at which the unit-length ego-motion
  /// starting at i ends (-1 when the sequence ends first), as add_tracks uses it:
  /// i + unit_offset without poses; with poses (and use_poses), the first frame whose path
  /// length from i reaches the unit length.
  std::vector<int> unit_end_frames(int frame_count, const std::vector<Pose>& poses = {}) const;

 private:
  void store(const MotionFeature& f);
  MotionPriorOptions options_;
  MotionPriorStats stats_;
  std::vector<MotionFeature> features_;
  int image_width_ = 0;
  std::uint64_t reservoir_seen_ = 0;
  std::uint64_t rng_state_ = 0;
};

}  // namespace changedet
