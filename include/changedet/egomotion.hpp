// Ego-motion component (SPEC.md §1): KLT feature tracks, monocular five-point visual
// odometry, the curvature measure with the anomaly ego-motion filter, and keyframes.
//
//   EgoMotionOptions opt;                       // SPEC.md defaults
//   VisualOdometry vo(seq->intrinsics().value(), opt);
//   std::vector<OdometryFrame> frames = vo.run(*seq);   // or vo.process(image) per frame
//   // frames[i].R, .t: frame i relative to frame i-1 (pose_i = pose_{i-1} * [R|t]),
//   // .status, .curvature_deg, .anomaly, .keyframe; vo.tracker().tracks(): all tracks.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "changedet/core/map_file.hpp"
#include "changedet/core/sequence.hpp"
#include "changedet/core/types.hpp"

namespace changedet {

/// How keyframes are chosen.
enum class KeyframeMode {
  EveryN,        ///< the paper's baseline: frames 0, N, 2N, ...
  TrackSurvival  ///< a new keyframe when the share of the last keyframe's tracks still alive
                 ///< falls below `keyframe_min_survival`, or when the camera turned by more
                 ///< than `keyframe_max_rotation_deg` since it (bounded by min/max gaps)
};

/// Every parameter of the component; defaults are SPEC.md's (L, Tc, keyframe step) or, for
/// the tracker and the estimator, the values measured best on KITTI (docs/egomotion.md).
struct EgoMotionOptions {
  // --- KLT tracker
  int max_corners = 1000;         ///< corners kept alive in total (spread over the grid)
  int grid_cols = 8;              ///< re-detection grid
  int grid_rows = 6;
  double quality_level = 0.01;    ///< goodFeaturesToTrack quality (relative to the best corner)
  double min_distance = 10;       ///< pixels between corners
  int block_size = 3;             ///< goodFeaturesToTrack block size
  double redetect_fraction = 0.5; ///< re-detect in a cell when it holds fewer than this share of its quota
  int lk_window = 15;             ///< Lucas-Kanade window (pixels, odd)
  int lk_levels = 3;              ///< pyramid levels above the full image
  int lk_iterations = 10;         ///< iterations per level
  double lk_epsilon = 0.03;       ///< convergence threshold per level (pixels)
  double fb_max_error = 1.0;      ///< forward-backward check: max distance (pixels)
  int border = 2;                 ///< tracks closer than this to the image edge end
  bool keep_finished_tracks = true;  ///< keep ended tracks (whole history) in tracks()

  // --- five-point visual odometry
  int min_tracks = 30;            ///< fewer correspondences -> status TooFewTracks
  int min_inliers = 20;           ///< fewer five-point inliers -> status EstimationFailed
  double ransac_threshold = 1.0;  ///< epipolar inlier threshold (pixels)
  double ransac_confidence = 0.999;
  int ransac_method = -1;         ///< cv::findEssentialMat method; -1 = cv::USAC_ACCURATE
  double min_parallax = 1.0;      ///< median rotation-compensated flow (px) below which the
                                  ///< translation is unobservable (standstill / pure rotation)
  double min_rotation_deg = 0.2;  ///< below it a parallax-free frame is Standstill, above PureRotation
  double blank_stddev = 2.0;      ///< image grey-level stddev below which a frame is Blank

  // --- scale (VisualOdometry::run on a Sequence)
  bool metric_from_poses = true;  ///< use the sequence's poses (GT/GPS) for step lengths
  double speed = 0;               ///< m/s; > 0 gives metric steps from the frame time stamps

  // --- curvature and the anomaly ego-motion filter
  int curvature_window = 10;      ///< L, frames (even, >= 2)
  double curvature_threshold_deg = 5.0;  ///< Tc

  // --- keyframes
  KeyframeMode keyframe_mode = KeyframeMode::EveryN;
  int keyframe_step = 5;           ///< N for EveryN (SPEC.md: 10; docs/scoring.md: 5 measured better)
  double keyframe_min_survival = 0.3;  ///< TrackSurvival: new keyframe below this share
  double keyframe_max_rotation_deg = 10;  ///< TrackSurvival: new keyframe after this much
                                          ///< rotation since the last one (0 = off)
  int keyframe_min_gap = 2;        ///< TrackSurvival: frames at least between keyframes
  int keyframe_max_gap = 30;       ///< TrackSurvival: frames at most between keyframes
  int keyframe_min_track_age = 3;  ///< TrackSurvival: only tracks seen in >= this many frames
                                   ///< count (new corners churn and would dominate the share)

  /// Throws std::invalid_argument naming the first bad field.
  void check() const;
};

/// What the tracker did on one frame.
struct TrackerFrameStats {
  int frame = 0;
  int tracked = 0;      ///< tracks continued from the previous frame
  int lost = 0;         ///< tracks that ended (LK failure, forward-backward check, border)
  int detected = 0;     ///< new tracks started
  int active = 0;       ///< tracks alive after this frame
  bool blank = false;   ///< texture-less frame (stddev < blank_stddev): all tracks ended
  double ms = 0;        ///< wall time
};

/// Pyramidal Lucas-Kanade tracker of goodFeaturesToTrack corners with a forward-backward
/// check and per-grid-cell re-detection. Tracks keep their whole history.
class KltTracker {
 public:
  explicit KltTracker(const EgoMotionOptions& options = {});

  /// Tracks into the next frame (gray or BGR uint8; all frames of one size).
  TrackerFrameStats process(const cv::Mat& image);
  /// Treats the next frame as a cut: every active track ends (used for blank frames).
  void end_all_tracks();
  void reset();

  /// Frames processed so far; the next frame gets this index.
  int frames() const { return frames_; }
  /// All tracks so far (ended ones too when keep_finished_tracks), ordered by id.
  const std::vector<Track>& tracks() const { return tracks_; }
  /// Indices into tracks() of the tracks seen in the last processed frame.
  const std::vector<std::size_t>& active() const { return active_; }
  /// Ids of the tracks seen in the last processed frame.
  std::vector<std::int64_t> active_ids() const;
  /// Removes and returns the ended tracks (bounds memory on long sequences).
  std::vector<Track> take_finished_tracks();
  const std::vector<TrackerFrameStats>& stats() const { return stats_; }
  const EgoMotionOptions& options() const { return opt_; }

 private:
  void detect(const cv::Mat& gray, TrackerFrameStats& st);

  EgoMotionOptions opt_;
  std::vector<Track> tracks_;
  std::vector<std::size_t> active_;
  std::vector<TrackerFrameStats> stats_;
  std::vector<cv::Mat> prev_pyramid_;
  cv::Size size_;
  int frames_ = 0;
  std::int64_t next_id_ = 0;
};

/// Per-frame outcome of the visual odometry.
enum class OdometryStatus {
  Ok,               ///< five-point pose with enough inliers
  FirstFrame,       ///< no previous frame: identity
  TooFewTracks,     ///< fewer than min_tracks correspondences: identity, t = 0
  Standstill,       ///< no parallax, no rotation: identity, t = 0
  PureRotation,     ///< no parallax but a rotation: R from a rotation-only fit, t = 0
  Blank,            ///< the frame (or the previous one) has no texture: identity, t = 0
  EstimationFailed  ///< five-point failed or too few inliers: R from a rotation-only fit, t = 0
};
/// "ok", "first_frame", "too_few_tracks", "standstill", "pure_rotation", "blank", "estimation_failed".
std::string to_string(OdometryStatus s);
/// Inverse of to_string; throws std::invalid_argument on an unknown name.
OdometryStatus odometry_status_from_string(const std::string& s);

/// One frame of visual odometry. R, t: this frame relative to the previous one, camera to
/// camera as KITTI composes them (pose_i = pose_{i-1} * [R|t]); t is unit length (or zero
/// when unobservable), or metric after scaling. Never NaN.
struct OdometryFrame {
  int index = 0;
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  int inliers = 0;          ///< five-point inliers that passed the cheirality check
  int tracks = 0;           ///< correspondences with the previous frame
  double parallax = 0;      ///< median rotation-compensated flow, pixels
  OdometryStatus status = OdometryStatus::FirstFrame;
  double curvature_deg = 0;
  bool anomaly = false;     ///< anomaly ego-motion (curvature > Tc)
  bool keyframe = false;
  double ms = 0;            ///< tracking + estimation wall time

  bool valid() const { return status == OdometryStatus::Ok; }
  Pose relative() const { return Pose(R, t); }
};

/// Robust relative pose of two views from pixel correspondences (prev -> cur): the
/// degeneracy tests and the five-point estimator of VisualOdometry, usable on its own.
/// `blank` marks a texture-less image pair. Fills everything but index/curvature/keyframe.
OdometryFrame estimate_relative_motion(const std::vector<cv::Point2f>& prev, const std::vector<cv::Point2f>& cur,
                                       const CameraIntrinsics& camera, const EgoMotionOptions& options = {});

/// Camera-to-world poses from chained relative motions, the first at `origin`.
std::vector<Pose> chain_poses(const std::vector<OdometryFrame>& frames, const Pose& origin = Pose());
/// Relative motions of consecutive poses (frame 0 gets identity): the GT counterpart of
/// VisualOdometry's R, t.
std::vector<Pose> relative_motions(const std::vector<Pose>& poses);
/// Rescales each frame's unit translation to `step_lengths[i]` (metres from frame i-1 to i).
void apply_scale(std::vector<OdometryFrame>& frames, const std::vector<double>& step_lengths);
/// Step lengths |c_i - c_{i-1}| of camera-to-world poses (0 for the first).
std::vector<double> step_lengths(const std::vector<Pose>& poses);

/// Curvature (SPEC.md §1) at every viewpoint of a camera-to-world path: for frame i the
/// spread (max - min, degrees) of the ground-plane headings atan2(dx, dz) (x-z plane of the
/// KITTI world frame, y down) of the chords from viewpoint i+j to i+j+L/2, j in [0, L/2-1].
/// Near the end the window is shifted back to fit; chords shorter than 1e-9 of the path
/// scale (standstill) are skipped; fewer than two usable chords give 0.
std::vector<double> curvature(const std::vector<Pose>& poses, int window = 10);
/// The same for camera centres given directly.
std::vector<double> curvature(const std::vector<Eigen::Vector3d>& centers, int window = 10);

/// Per-frame anomaly ego-motion flags: curvature > Tc.
struct AnomalyEgoMotionResult {
  std::vector<double> curvature_deg;
  std::vector<bool> anomaly;
  int flagged() const;
  double flagged_share() const;
};

class AnomalyEgoMotionFilter {
 public:
  explicit AnomalyEgoMotionFilter(const EgoMotionOptions& options = {});
  AnomalyEgoMotionResult evaluate(const std::vector<Pose>& poses) const;
  /// Chains the frames' relative motions, evaluates and writes curvature_deg/anomaly back.
  AnomalyEgoMotionResult apply(std::vector<OdometryFrame>& frames) const;
  int window() const { return window_; }
  double threshold_deg() const { return threshold_; }

 private:
  int window_;
  double threshold_;
};

/// Online keyframe choice (EveryN or TrackSurvival, see KeyframeMode).
class KeyframeSelector {
 public:
  explicit KeyframeSelector(const EgoMotionOptions& options = {});
  /// Next frame with the ids of the established tracks seen in it (VisualOdometry and
  /// select() pass the tracks seen in >= keyframe_min_track_age frames); true when it becomes
  /// a keyframe. Frames must come in order; the first frame is always a keyframe.
  /// `relative_rotation`: the frame's rotation relative to the previous frame (OdometryFrame::R),
  /// accumulated since the last keyframe for the rotation trigger.
  bool add_frame(int frame, const std::vector<std::int64_t>& visible_track_ids,
                 const Eigen::Matrix3d& relative_rotation = Eigen::Matrix3d::Identity());
  /// Keyframe flags of frames [0, n) from a tracker's tracks (resets the selector); with
  /// `frames` (the VO results of those frames) the rotation trigger is used too.
  std::vector<bool> select(const std::vector<Track>& tracks, int n_frames,
                           const std::vector<OdometryFrame>& frames = {});
  const std::vector<int>& keyframes() const { return keyframes_; }
  void reset();

 private:
  EgoMotionOptions opt_;
  std::vector<int> keyframes_;
  std::vector<std::int64_t> kf_ids_;  // sorted
  Eigen::Matrix3d rotation_ = Eigen::Matrix3d::Identity();  // since the last keyframe
  int last_frame_ = -1;
};

/// Monocular visual odometry: KLT tracks between adjacent frames, five-point relative pose.
class VisualOdometry {
 public:
  VisualOdometry(const CameraIntrinsics& camera, const EgoMotionOptions& options = {});

  /// Next frame. Bad frames are reported by status, never thrown (wrong size/type throws).
  OdometryFrame process(const cv::Mat& image);
  /// A whole sequence (from frame `first`, at most `count` frames; 0 = all): process every
  /// frame, then metric scale (poses or speed, see options), curvature, anomaly flags and
  /// keyframes. Images are loaded gray. progress(done, total), when given, is called from the
  /// calling thread after every frame; an exception it throws stops the run.
  std::vector<OdometryFrame> run(const Sequence& sequence, std::size_t first = 0, std::size_t count = 0,
                                 const std::function<void(std::size_t, std::size_t)>& progress = {});

  const std::vector<OdometryFrame>& frames() const { return frames_; }
  const KltTracker& tracker() const { return tracker_; }
  KltTracker& tracker() { return tracker_; }
  const CameraIntrinsics& camera() const { return camera_; }
  const EgoMotionOptions& options() const { return opt_; }
  void reset();

 private:
  CameraIntrinsics camera_;
  EgoMotionOptions opt_;
  KltTracker tracker_;
  KeyframeSelector keyframes_;
  std::vector<OdometryFrame> frames_;
  bool prev_blank_ = false;
};

/// Map-file section "egomotion.odometry": the per-frame results.
void save_odometry(MapFileWriter& writer, const std::vector<OdometryFrame>& frames);
/// Throws IoError naming the file and section when absent or corrupt.
std::vector<OdometryFrame> load_odometry(const MapFileReader& reader);

}  // namespace changedet
