// Image-difference baselines (QUALITY.md "Baselines"): what a user could pick instead of a
// map of features. Both give a per-pixel change map of the query, read at feature points.
//   flow_difference:   register each reference onto the query by dense optical flow (DIS),
//                      |grey difference| smoothed, minimum over references.
//   median_background: the per-pixel median of a static camera's map frames, |query - it|
//                      smoothed.
#pragma once

#include <cstdint>
#include <optional>
#include <memory>
#include <string>
#include <limits>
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

// ---- A moving camera's registered references (the default scorer) ----------------------

struct RegisteredEvidenceOptions {
  bool enabled = true;             ///< detect: on a moving camera whose reference images can be read
  int references = 3;              ///< at most this many references (best first)
  int working_width = 320;         ///< flow and differences at this width (the query's own when narrower)
  /// OpenCV's DIS flow preset registering each reference: "ultrafast", "fast" or "medium"
  /// (docs/scoring.md measures them).
  std::string flow = "medium";
  double normalise_sigma = 6.0;    ///< local mean and contrast over a Gaussian of this (working pixels)
  double contrast_floor = 4.0;     ///< grey levels added to the local contrast (flat areas stay flat)
  double sigma = 3.0;              ///< smoothing of the normalised difference (working pixels)
  float blob_threshold = 4.0f;     ///< change regions: connected pixels of evidence >= this
  int blob_min_area = 16;          ///< and at least this many of them (pixels at the query's size)
  /// The point detect adds at each blob's peak takes its scale from the connected area of
  /// evidence >= this around the blob (hysteresis: the whole object, not its strongest part;
  /// docs/scoring.md measures it); = blob_threshold: the blob's own area.
  float peak_extent_threshold = 3.0f;
  double weight = 4.0;             ///< bits of score per unit of evidence (facade: score = verified + weight * evidence)
  float max_evidence = 20.0f;      ///< evidence is clipped to [0, this] where it is added to a score
  /// detect: the evidence is used only when the references explain the query this well: the
  /// median over pixels of the normalised difference (the registration residual) at most
  /// this (simulator pairs and loops measured 0.11-0.19 typically, KITTI frames 5+ m from
  /// their references 0.19-0.39, day against night 0.39-0.43: docs/scoring.md).
  double max_residual = 0.25;
  void check() const;
};

/// Change evidence of a query against reference images of its place taken from elsewhere on
/// the route (a moving camera; docs/scoring.md): each reference is registered onto the query
/// by OpenCV's DIS optical flow (preset `flow`) at `working_width`; query and warped reference are
/// each normalised by their local mean and contrast (so a darker, overcast or shadowed
/// traversal of the same place is not a change); |difference| smoothed by `sigma`; the
/// per-pixel minimum over references (a place one reference saw unoccluded is explained);
/// then a robust z over the image: (d - median) / (1.4826 MAD). CV_32F at the query's size.
/// References of another size are resized to the query's. Throws on no references or an
/// unusable image. `residual` (when given) receives the median of the per-pixel minimum
/// normalised difference before the z: how well the references explain the query (0 = exactly).
cv::Mat registered_evidence(const cv::Mat& query, const std::vector<cv::Mat>& references,
                            const RegisteredEvidenceOptions& options = {}, double* residual = nullptr);

/// registered_evidence in parts, so that several threads can register the references of one
/// query (detect registers them beside the query's feature extraction): construct (checks
/// the input as registered_evidence does), then register every reference, by index or by
/// work() from any number of threads at once, then evidence() (the same map and residual
/// as registered_evidence, whatever the threads).
class RegistrationJob {
 public:
  RegistrationJob(const cv::Mat& query, const std::vector<cv::Mat>& references,
                  const RegisteredEvidenceOptions& options = {});
  ~RegistrationJob();
  RegistrationJob(const RegistrationJob&) = delete;
  RegistrationJob& operator=(const RegistrationJob&) = delete;
  /// References to register (at most options.references).
  int references() const;
  /// Registers reference r (each r once; distinct r may run on threads at once). True when
  /// this call completed the set: every reference is registered now, and no other call
  /// returns true.
  bool register_reference(int r);
  /// Registers the references no caller has taken yet, until none is left. True when this
  /// call completed the set (so its caller may make the evidence while others are done).
  bool work();
  /// References no work() call has taken yet (a caller deciding what to do first;
  /// register_reference by index does not count).
  int untaken() const;
  /// The evidence once every reference is registered (throws before).
  cv::Mat evidence(double* residual = nullptr) const;

 private:
  struct State;
  std::unique_ptr<State> state_;
};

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

// ---- A static camera's background model (kept in the map) ------------------------------

struct BackgroundModelOptions {
  bool enabled = true;               ///< build_map makes one when the map is one static viewpoint
  int frames = 60;                   ///< map frames it is made from, evenly spaced
  /// One static viewpoint: the frames' typical_difference from their median is at most this
  /// (grey levels; static cameras measured 0-2.6, moving ones 12-30: docs/scoring.md).
  double max_typical_difference = 6.0;
  int max_side = 640;                ///< stored at most this many pixels on its longer side
  double noise_floor = 3.0;          ///< grey levels added to each pixel's spread
  double sigma = 2.0;                ///< Gaussian smoothing of the normalised difference, map pixels
  float blob_threshold = 4.0f;       ///< change regions: connected pixels of evidence >= this
  int blob_min_area = 16;            ///< and at least this many of them (pixels at the query's size)
  double weight = 8.0;               ///< bits of score per unit of evidence (facade: score = verified + weight * evidence)
  /// Cast shadows are not changes: a pixel darker than the background by a ratio in
  /// [shadow_min_ratio, shadow_max_ratio] whose neighbourhood keeps the background's texture
  /// (local correlation >= shadow_correlation, or both flat) keeps shadow_weight of its
  /// evidence. shadow_weight 1 turns this off.
  double shadow_min_ratio = 0.35, shadow_max_ratio = 0.9, shadow_correlation = 0.6, shadow_weight = 0.25;
  void check() const;
};

/// What a static camera's map frames show at each pixel: the per-pixel median and the
/// per-pixel spread (1.4826 x the median absolute deviation), so a query pixel's change
/// evidence is its difference from the median in units of that pixel's own variation (a
/// swaying tree or a busy road needs a larger difference than a wall). One model per map.
class BackgroundModel {
 public:
  static constexpr const char* kSection = "image_difference.background";
  /// A model from the frames (grey or BGR uint8, one size, at least 2), or nothing when they
  /// are not one static viewpoint (typical_difference > options.max_typical_difference);
  /// `difference` receives the test's value.
  static std::optional<BackgroundModel> Create(const std::vector<cv::Mat>& frames,
                                               const BackgroundModelOptions& options = {},
                                               double* difference = nullptr);
  /// Reads a model written by bytes(); IoError (naming `context`) on a corrupt one.
  static BackgroundModel Read(const std::uint8_t* data, std::size_t size, const std::string& context);
  std::vector<std::uint8_t> bytes() const;

  cv::Size image_size() const { return image_size_; }  ///< the frames' size (the map's)
  const cv::Mat& median() const { return median_; }    ///< CV_8U, at most max_side
  const cv::Mat& spread() const { return spread_; }    ///< CV_32F grey levels, same size
  int frames() const { return frames_; }

  /// Whether frames still show this viewpoint (typical_difference within the bound).
  bool matches(const std::vector<cv::Mat>& frames, double max_typical_difference) const;

  /// Change evidence of a query (any size; grey or BGR uint8), CV_32F at the query's size:
  /// |q - median - offset| / (spread + noise_floor), smoothed by sigma, where offset is the
  /// median of q - median over the image (a global brightness change is not a change).
  cv::Mat evidence(const cv::Mat& query, const BackgroundModelOptions& options = {}) const;

 private:
  cv::Size image_size_;
  cv::Mat median_, spread_;
  int frames_ = 0;
};

/// A connected area of a change-evidence map at or above a threshold.
struct ChangeBlob {
  Box box;            ///< pixels of the map, x1/y1 exclusive
  cv::Point2f peak;   ///< where the evidence is highest
  float peak_value = 0;
  int area = 0;       ///< pixels
};
/// The 8-connected blobs of `evidence` (CV_32F) >= threshold with at least min_area pixels,
/// highest peak first. With `extent_threshold` (<= threshold) a blob is instead a connected
/// area >= extent_threshold that reaches threshold somewhere (hysteresis: the whole object
/// around its strongest evidence); NaN (the default) = threshold.
std::vector<ChangeBlob> change_blobs(const cv::Mat& evidence, float threshold, int min_area,
                                     float extent_threshold = std::numeric_limits<float>::quiet_NaN());

/// How much frames differ from their median where most of them agree: the mean over the
/// frames of the median over pixels of |frame - median| (grey levels). Objects passing a
/// static camera cover a minority of the pixels and leave it near 0; a moving camera's
/// frames differ nearly everywhere. Frames and median: grey uint8 of one size.
double typical_difference(const std::vector<cv::Mat>& frames, const cv::Mat& median);

/// Values of a CV_32F map at points (bilinear; points outside are clamped to the border).
std::vector<float> sample(const cv::Mat& map, const std::vector<cv::Point2f>& points);

}  // namespace changedet::imgdiff
