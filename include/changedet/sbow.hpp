// SBoW change scorer (SPEC.md §4): Harris-Laplace keypoints with SIFT descriptors,
// binary codes by a seeded Gaussian random projection, exact Hamming K-NN among the
// features of the R reference keyframes, and the likelihood of change
//   L(f) = min over f^ in A(f) of d(f, f^) * (1 + M(f, f^)).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>

#include "changedet/core.hpp"

namespace changedet::sbow {

// ---- Harris-Laplace detector ---------------------------------------------------------

/// Parameters of the Harris-Laplace detector (Mikolajczyk & Schmid 2004).
struct HarrisLaplaceOptions {
  double sigma0 = 1.6;             ///< first integration scale sigma_I, pixels
  int scales_per_octave = 3;       ///< integration scales sigma0 * 2^(i / S)
  int octaves = 0;                 ///< 0 = as many as fit (smaller side >= min_octave_size)
  int min_octave_size = 24;        ///< smallest octave side, pixels
  double differentiation_ratio = 0.7;  ///< sigma_D = ratio * sigma_I
  double alpha = 0.05;             ///< Harris measure det(M) - alpha * trace(M)^2
  double harris_threshold = 2e-7;  ///< on the scale-normalised measure, image in [0, 1]
  double laplacian_threshold = 0.02;  ///< on sigma^2 |Lxx + Lyy|, image in [0, 1]
  int max_features = 3000;         ///< strongest kept (0 = all)
  int border = 6;                  ///< pixels of each octave ignored at the border
  void check() const;              ///< throws std::invalid_argument naming the bad field
};

/// Harris-Laplace as a cv::Feature2D: `detect` finds scale-adapted Harris corners whose
/// scale-normalised Laplacian-of-Gaussian attains an extremum over scales; `compute` gives
/// SIFT descriptors (cv::SIFT::compute) of upright keypoints. KeyPoint.size = 2 sigma
/// (the SIFT convention), KeyPoint.octave is packed as SIFT expects.
/// Thread-safe: detect/compute may be called concurrently.
class HarrisLaplace : public cv::Feature2D {
 public:
  explicit HarrisLaplace(const HarrisLaplaceOptions& options = {});
  static cv::Ptr<HarrisLaplace> create(const HarrisLaplaceOptions& options = {});

  using cv::Feature2D::compute;
  using cv::Feature2D::detect;
  void detect(cv::InputArray image, std::vector<cv::KeyPoint>& keypoints,
              cv::InputArray mask = cv::noArray()) override;
  void compute(cv::InputArray image, std::vector<cv::KeyPoint>& keypoints,
               cv::OutputArray descriptors) override;
  void detectAndCompute(cv::InputArray image, cv::InputArray mask, std::vector<cv::KeyPoint>& keypoints,
                        cv::OutputArray descriptors, bool useProvidedKeypoints = false) override;
  int descriptorSize() const override { return 128; }
  int descriptorType() const override { return CV_32F; }
  int defaultNorm() const override { return cv::NORM_L2; }
  cv::String getDefaultName() const override { return "changedet.HarrisLaplace"; }

  const HarrisLaplaceOptions& options() const { return options_; }
  /// An upright keypoint at (x, y) of characteristic scale sigma, with size = 2 sigma and
  /// the octave field packed for cv::SIFT::compute (how `detect` makes its keypoints).
  static cv::KeyPoint keypoint(float x, float y, float sigma, float response = 0);

 private:
  HarrisLaplaceOptions options_;
};

/// Repeatability of two detections of a planar scene related by homography H (1 -> 2), by
/// the protocol of Mikolajczyk et al. (2005): each keypoint is the circle of radius
/// 3 sigma (sigma = size / 2), mapped to the other image by the local affine approximation
/// of H, both normalised so region 1 has radius 30 px; a correspondence is a one-to-one
/// pair (greedy, smallest error first) with overlap error < max_overlap_error.
/// repeatability = correspondences / min(keypoints of 1, keypoints of 2 in the common part).
struct RepeatabilityResult {
  double repeatability = 0;
  int correspondences = 0;
  int common1 = 0;  ///< keypoints of image 1 whose centre maps into image 2
  int common2 = 0;  ///< keypoints of image 2 whose centre maps into image 1
};
RepeatabilityResult repeatability(const std::vector<cv::KeyPoint>& keypoints1,
                                  const std::vector<cv::KeyPoint>& keypoints2, const cv::Matx33d& H,
                                  cv::Size image1, cv::Size image2, double max_overlap_error = 0.4);

// ---- Binary codes ----------------------------------------------------------------------

/// N binary codes of `bits` bits each, packed little-endian into 64-bit words
/// (bit b of a code is bit b % 64 of word b / 64; unused high bits are zero).
class BinaryCodes {
 public:
  BinaryCodes() = default;
  BinaryCodes(int bits, std::size_t count);  ///< all-zero codes

  int bits() const { return bits_; }
  int words() const { return words_; }
  std::size_t size() const { return words_ ? data_.size() / words_ : 0; }
  bool empty() const { return data_.empty(); }
  const std::uint64_t* row(std::size_t i) const { return data_.data() + i * words_; }
  std::uint64_t* row(std::size_t i) { return data_.data() + i * words_; }
  const std::vector<std::uint64_t>& data() const { return data_; }
  bool bit(std::size_t i, int b) const { return (row(i)[b >> 6] >> (b & 63)) & 1u; }
  void set_bit(std::size_t i, int b, bool v);
  void append(const BinaryCodes& other);  ///< same bits required

  /// As an N x ceil(bits / 8) CV_8U matrix (byte k holds bits 8k..8k+7, LSB first), the
  /// layout cv::BFMatcher(NORM_HAMMING) reads.
  cv::Mat to_mat() const;
  /// From such a matrix; throws when bits does not fit its columns or padding bits are set.
  static BinaryCodes from_mat(const cv::Mat& packed, int bits);

 private:
  int bits_ = 0;
  int words_ = 0;
  std::vector<std::uint64_t> data_;
};

/// Hamming distance of codes a[i] and b[j] (same bits).
int hamming(const BinaryCodes& a, std::size_t i, const BinaryCodes& b, std::size_t j);

/// A fixed Gaussian random projection 128-D -> B sign bits: bit b of x is
/// [ sum_k P(b, k) x_k > 0 ], P drawn with N(0, 1) entries from `seed`.
class RandomProjection {
 public:
  static constexpr std::uint64_t kDefaultSeed = 20160519;
  explicit RandomProjection(int bits = 128, std::uint64_t seed = kDefaultSeed, int dim = 128);

  int bits() const { return bits_; }
  int dim() const { return dim_; }
  std::uint64_t seed() const { return seed_; }
  const cv::Mat& matrix() const { return P_; }  ///< bits x dim, CV_32F
  /// N x dim CV_32F descriptors -> N codes. Throws on wrong type/columns or NaN.
  BinaryCodes project(const cv::Mat& descriptors) const;

  /// Map section `sbow.projection`.
  std::vector<std::uint8_t> serialize() const;
  static RandomProjection deserialize(const std::uint8_t* data, std::size_t size, const std::string& context);

 private:
  int bits_, dim_;
  std::uint64_t seed_;
  cv::Mat P_;
};

// ---- Hamming K-NN ----------------------------------------------------------------------

/// Neighbours of each query row: index[q * k + j], distance[q * k + j], j-th nearest by
/// (distance, then reference index) ascending. When fewer than k references exist, the
/// missing slots hold index -1 and distance -1.
struct KnnResult {
  int k = 0;
  std::size_t queries = 0;
  std::vector<int> index;
  std::vector<int> distance;
};

/// Exact Hamming K-NN: XOR + hardware popcount over the packed words, then a counting
/// selection on the integer distances (0..bits). Parallel over queries.
KnnResult hamming_knn(const BinaryCodes& queries, const BinaryCodes& references, int k = 10);
/// The plain reference implementation (full sort by (distance, index)); for tests.
KnnResult hamming_knn_brute_force(const BinaryCodes& queries, const BinaryCodes& references, int k = 10);

// ---- Features of one image and the keyframe store --------------------------------------

/// The SBoW features of one image: keypoints and their binary codes.
struct ImageFeatures {
  int frame = -1;         ///< view index in the map sequence (-1 for a query)
  bool anomaly = false;   ///< the keyframe is an anomaly ego-motion frame
  int image_width = 0, image_height = 0;
  std::vector<Keypoint> keypoints;
  BinaryCodes codes;

  std::size_t size() const { return keypoints.size(); }
  bool empty() const { return keypoints.empty(); }
  void check() const;  ///< keypoints and codes agree
};

/// Extractor options: the detector, and B (the projection is passed in).
struct ExtractorOptions {
  HarrisLaplaceOptions detector;
};

/// Image -> Harris-Laplace keypoints -> SIFT -> binary codes.
class FeatureExtractor {
 public:
  explicit FeatureExtractor(RandomProjection projection = RandomProjection(),
                            const ExtractorOptions& options = {});
  /// gray or BGR uint8 image. The float SIFT descriptors are returned when asked.
  ImageFeatures extract(const cv::Mat& image, cv::Mat* sift_descriptors = nullptr) const;
  /// SIFT descriptors and codes of the image at given upright keypoints (x, y, scale = sigma);
  /// image_width/height are set, frame is -1.
  ImageFeatures describe(const cv::Mat& image, const std::vector<Keypoint>& keypoints) const;
  const RandomProjection& projection() const { return projection_; }
  const ExtractorOptions& options() const { return options_; }

 private:
  RandomProjection projection_;
  ExtractorOptions options_;
  cv::Ptr<HarrisLaplace> detector_;
};

/// Layouts of a keyframe's section `sbow.kf.<frame>` (docs/map_format.md#keyframe-features).
enum class KeyframeLayout : std::uint8_t {
  Float32 = 1,  ///< x, y, scale, angle, response as f32: 20 bytes a keypoint, lossless
  Packed = 2,   ///< 8 bytes a keypoint: x, y u16 fixed point, log scale u8, angle u8, response bfloat16
};

/// Rounds the keypoints to what layout Packed stores (positions to 2^-s px with s from the
/// image size, scale to 1/16 octave, angle to 360/255 degrees, response to bfloat16), so the
/// features in memory equal those a saved map gives back. Returns false and leaves `f` as it
/// is when a keypoint lies outside what Packed holds (x or y negative or beyond 65535 * 2^-s,
/// scale outside [2^-2, 2^14), an angle other than -1 outside [0, 360], a non-finite or
/// bfloat16-overflowing response): save_keyframes then stores that keyframe in layout Float32.
/// Idempotent: a second call changes nothing.
bool quantize_keypoints(ImageFeatures& f);

/// Map sections:  `sbow.projection` (B, seed, matrix), `sbow.index` (per keyframe: frame,
/// anomaly flag, image size, feature count, section layout) and one `sbow.kf.<frame>` per
/// keyframe (keypoints + codes), so a keyframe loads without reading the others. With
/// `layout` Packed (default) each keyframe whose keypoints fit is stored quantized
/// (quantize_keypoints), the others in Float32; with Float32 every keyframe is stored as is.
void save_keyframes(MapFileWriter& writer, const RandomProjection& projection,
                    const std::vector<ImageFeatures>& keyframes, KeyframeLayout layout = KeyframeLayout::Packed);

/// Lazy reader of the keyframe store of an open map file (keeps a reference to it).
class KeyframeStore {
 public:
  struct Entry {
    int frame = -1;
    bool anomaly = false;
    int image_width = 0, image_height = 0;
    std::size_t features = 0;
    KeyframeLayout layout = KeyframeLayout::Float32;  ///< of its section (an index of layout 1: Float32)
  };
  explicit KeyframeStore(const MapFileReader& reader);
  const RandomProjection& projection() const { return projection_; }
  const std::vector<Entry>& entries() const { return entries_; }
  bool has(int frame) const;
  /// Reads only section `sbow.kf.<frame>`. Throws IoError on a missing frame or corruption.
  ImageFeatures load(int frame) const;

 private:
  const MapFileReader* reader_;
  RandomProjection projection_;
  std::vector<Entry> entries_;
};

// ---- The scorer ------------------------------------------------------------------------

struct ScorerOptions {
  int k = 10;                            ///< Hamming neighbours per query feature (K)
  bool use_motion_prior = true;          ///< apply M when a prior is given
  bool skip_prior_on_anomaly_keyframes = true;  ///< M = 0 against anomaly ego-motion keyframes
  void check() const;
};

/// One query feature's result.
struct FeatureScore {
  float x = 0, y = 0, scale = 0;
  float likelihood = 0;        ///< L(f); higher = more likely changed
  int hamming = -1;            ///< d(f, f^) of the explaining neighbour
  bool anomalous_motion = false;  ///< M(f, f^) of the explaining neighbour
  int reference = -1;          ///< position of its keyframe in the reference list
  int reference_frame = -1;    ///< that keyframe's frame index
  int reference_feature = -1;  ///< the matched feature inside that keyframe
  /// Verified scorer: no reference with a geometric model sees this place (its predicted
  /// position lies outside every such reference image), so nothing speaks for or against a
  /// change there; the feature gets the query's median cost.
  bool unobserved = false;
};

struct ScoreStats {
  std::size_t query_features = 0;
  std::size_t reference_features = 0;
  std::size_t motion_tests = 0;       ///< calls to the motion prior
  std::size_t anomalous_matches = 0;  ///< explaining neighbours with M = 1
  double ms_knn = 0, ms_total = 0;
};

/// Scores every query feature against the R reference keyframes. `prior` may be null
/// (no-prior mode). Reference keyframes must use the query's code length. The motion prior
/// sees positions in pixels of the query's image: a reference from an image of another size
/// (ImageFeatures::image_width/height) has its keypoint positions scaled to it first.
std::vector<FeatureScore> score(const ImageFeatures& query, const std::vector<const ImageFeatures*>& references,
                                const MotionAnomalyTest* prior, const ScorerOptions& options = {},
                                ScoreStats* stats = nullptr);

// ---- The verified scorer (changedet's default) -----------------------------------------

/// Parameters of score_verified. Lengths are fractions of the query image's width, so one
/// setting serves every image size.
struct VerifiedScorerOptions {
  int k = 10;                      ///< global Hamming neighbours searched for tentative matches
  double ratio = 0.85;             ///< tentative match: best in a reference < ratio * second best there
  double max_match_bits = 0.30;    ///< tentative match: Hamming <= this share of B
  int min_inliers = 12;            ///< a reference with fewer geometric inliers is not used
  int ransac_iterations = 300;     ///< at most, for the fundamental matrix
  double reference_inlier_share = 0.3;  ///< references with fewer than this share of the best one's inliers are left out
  double epipolar = 0.004;         ///< inlier / candidate: distance to the epipolar line <= this * width
  int flow_neighbours = 8;         ///< inliers whose displacements predict a feature's position
  double search_radius = 0.02;     ///< candidates within this * width of the predicted position ...
  double max_search_radius = 0.08; ///< ... widened by the neighbours' disagreement, up to this
  double scale_tolerance = 1.0;    ///< candidates within this many octaves of the predicted scale
  double support_radius = 0.05;    ///< neighbours within this * width pool their evidence
  int support_neighbours = 16;     ///< at most this many of them (the nearest)
  double support_weight = 0.7;     ///< value = (1 - w) * own + w * mean of the neighbours'
  double paper_weight = 0.25;      ///< score = pooled cost + this * pooled paper L
  bool support_fill = true;        ///< missing neighbours count as the query's median (else: mean of those found); never for a static camera
  bool probes = true;              ///< detect: add_probe_points before scoring
  int max_probes = 4000;           ///< at most this many probe points per query
  /// A feature's cost is said as the distance of one unrelated candidate that is as likely
  /// as its best of n candidates (docs/scoring.md); never for a static camera.
  bool chance_correction = true;
  double chance_cap = 0.5;         ///< ... at most this quantile of the chance distribution
  double probe_spacing = 0.01;     ///< one point per cell of this * width and octave (query features first)
  double probe_inlier_share = 0.8; ///< probes from references with >= this share of the best one's inliers
  int probe_min_inliers = 30;      ///< ... and at least this many (and a moving camera)
  void check() const;              ///< throws std::invalid_argument naming the bad field
};

/// What score_verified did per query.
struct VerifiedScoreStats {
  std::size_t query_features = 0;
  std::size_t references_used = 0;     ///< references with a geometric model
  std::size_t tentative_matches = 0;   ///< over all references
  std::size_t inliers = 0;             ///< over all references
  std::size_t verified = 0;            ///< features with a candidate at their predicted position
  bool static_camera = false;          ///< no reference moved: costs are the median over references
  double cost_median = 0, cost_scale = 0;  ///< median and 1.4826 * MAD of the observed features' costs
  double ms_geometry = 0;  ///< detect_verified: fitting the references' geometry
  double ms_probes = 0;    ///< detect_verified: placing and describing probe points
  double ms_paper = 0;     ///< the paper's L term
  double ms_total = 0;
};

/// changedet's change score (docs/scoring.md). For every reference: tentative matches (best
/// Hamming neighbour in that reference, ratio test), a fundamental matrix by RANSAC on them,
/// and each query feature's predicted position and scale in the reference from its nearest
/// inliers' displacements. A feature's cost is the smallest Hamming distance to a reference
/// feature at that position (epipolar-consistent, scale within tolerance), the minimum over
/// references; B / 2 (chance) when none is there; the query's median where no reference
/// sees the place (FeatureScore::unobserved). Cost and the paper's L (score(), with `prior`
/// when given) are each pooled with the mean of the nearest neighbours' (a change is an
/// object, not a point); FeatureScore::likelihood = pooled cost + paper_weight * pooled L
/// (bits; higher = more likely changed), FeatureScore::hamming = the cost. References
/// without a model offer their unverified best neighbour. Positions of references of
/// another image size are scaled to the query's first.
std::vector<FeatureScore> score_verified(const ImageFeatures& query, const std::vector<const ImageFeatures*>& references,
                                         const MotionAnomalyTest* prior, const ScorerOptions& paper_options = {},
                                         const VerifiedScorerOptions& options = {},
                                         VerifiedScoreStats* stats = nullptr);

/// Probe points: where the references expect structure. Every keypoint of a reference with
/// a geometric model (fitted as score_verified does) is carried into the query by its nearest
/// inliers' displacements; those that land inside the query image and not on an existing
/// query keypoint (same place and scale) become new query keypoints, described in the query
/// image itself. So an object that hides textured background is seen even where it has no
/// corners of its own, and a static place the detector did not repeat is still compared with
/// the reference's feature at exactly that place. Returns the query's features followed by
/// the probes (`added` receives their count). `extractor` must be the one that made the
/// references (same projection).
ImageFeatures add_probe_points(const cv::Mat& image, const ImageFeatures& query,
                               const std::vector<const ImageFeatures*>& references, const FeatureExtractor& extractor,
                               const VerifiedScorerOptions& options = {}, std::size_t* added = nullptr);

/// What detect_verified returns: the points scored and their scores.
struct VerifiedDetection {
  ImageFeatures points;              ///< the query's features, then its probe points
  std::size_t probes = 0;            ///< probe points (and extra points) appended
  std::vector<FeatureScore> scores;  ///< one per point
  VerifiedScoreStats stats;
};

/// add_probe_points (when options.probes) then score_verified, fitting the references'
/// geometry once on the query's own features (what the facade's detect does).
/// `extra_points` (e.g. the peaks of image evidence) are described with the probes, in one
/// pass over the image, and scored after them (VerifiedDetection::probes counts both).
VerifiedDetection detect_verified(const cv::Mat& image, const ImageFeatures& query,
                                  const std::vector<const ImageFeatures*>& references, const FeatureExtractor& extractor,
                                  const MotionAnomalyTest* prior, const ScorerOptions& paper_options = {},
                                  const VerifiedScorerOptions& options = {},
                                  const std::vector<Keypoint>& extra_points = {});

/// detect_verified in two steps, for a caller whose extra points come later (the facade's
/// detect registers the reference images while this runs): prepare_verified fits the
/// geometry and describes the probe points, which needs no image evidence; finish_verified
/// describes the extra points (a second pass over the image's scale space, only when there
/// are any) and scores. The result equals detect_verified's with the same extra points. The
/// query's and the references' features must stay alive until finish_verified.
class VerifiedPlan {
 public:
  VerifiedPlan(VerifiedPlan&&) noexcept;
  VerifiedPlan& operator=(VerifiedPlan&&) noexcept;
  ~VerifiedPlan();
  /// The query's features, then its probe points.
  const ImageFeatures& points() const;
  /// Probe points appended so far.
  std::size_t probes() const;
  struct Impl;  ///< opaque (src/sbow/verified.cpp)

 private:
  explicit VerifiedPlan(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
  friend VerifiedPlan prepare_verified(const cv::Mat&, const ImageFeatures&, const std::vector<const ImageFeatures*>&,
                                       const FeatureExtractor&, const VerifiedScorerOptions&);
  friend VerifiedDetection finish_verified(VerifiedPlan, const cv::Mat&, const FeatureExtractor&,
                                           const MotionAnomalyTest*, const ScorerOptions&,
                                           const std::vector<Keypoint>&);
};

VerifiedPlan prepare_verified(const cv::Mat& image, const ImageFeatures& query,
                              const std::vector<const ImageFeatures*>& references, const FeatureExtractor& extractor,
                              const VerifiedScorerOptions& options = {});
/// `image` must be the one given to prepare_verified; `plan` is used up.
VerifiedDetection finish_verified(VerifiedPlan plan, const cv::Mat& image, const FeatureExtractor& extractor,
                                  const MotionAnomalyTest* prior, const ScorerOptions& paper_options = {},
                                  const std::vector<Keypoint>& extra_points = {});

// ---- Calibration: what a score means ---------------------------------------------------

/// The null distribution of a scorer's scores on one map: how its static features score. A
/// map's keyframes scored against their neighbouring keyframes are (nearly) all static, so
/// their scores give it for free. false_alarm(s) is the share of static features scoring at
/// least s: a threshold with a known false-alarm rate, the same meaning on every query.
class ScoreCalibration {
 public:
  static constexpr const char* kSection = "sbow.calibration";
  /// From the scores of static features (finite, at least 100). Keeps quantiles: every
  /// percentile, and in the upper tail every 0.1 % and 0.01 % where the sample holds 5 or more.
  /// `scorer_revision` names the scorer that made them (stored; a map's owner drops a
  /// calibration of another revision rather than misread today's scores with it).
  static ScoreCalibration FromScores(std::vector<float> scores, std::uint32_t scorer_revision = 1);
  /// IoError (naming `context`) on corrupt bytes.
  static ScoreCalibration Read(const std::uint8_t* data, std::size_t size, const std::string& context);
  std::vector<std::uint8_t> bytes() const;

  /// Share of static features scoring >= score, in [0.5 / samples, 1]; linear between the
  /// stored quantiles; above the highest, 0.5 / samples (less than one in the sample).
  float false_alarm(float score) const;
  std::size_t samples() const { return samples_; }
  /// The revision of the scorer whose scores made it (1 for calibrations of layout 1).
  std::uint32_t scorer_revision() const { return scorer_revision_; }
  /// (level, score) pairs: level = share of the sample scoring below score; increasing.
  const std::vector<std::pair<float, float>>& quantiles() const { return quantiles_; }

 private:
  std::vector<std::pair<float, float>> quantiles_;
  std::size_t samples_ = 0;
  std::uint32_t scorer_revision_ = 1;
};

// ---- Change regions --------------------------------------------------------------------

/// A change region: scored features grouped by proximity.
struct ChangeRegion {
  Box box;                   ///< query pixels, x1/y1 exclusive
  float score = 0;           ///< the region's change score (as FeatureScore::likelihood)
  /// false_alarm of its best member's score on a calibrated map (ScoreCalibration); -1 when
  /// the map has no calibration or the scorer is not the default.
  float false_alarm = -1;
  int features = 0;          ///< member count
  std::vector<int> members;  ///< indices into the scored features
};

struct RegionOptions {
  float min_score = 50;      ///< features scoring at least this seed and join regions (verified scorer's bits)
  float min_z = 2.5f;        ///< the same for other scorers, on their per-query robust z
  double link = 0.04;        ///< members link within this * width (plus both features' scales)
  double box_margin = 1.5;   ///< the box reaches this many feature scales beyond each member
  void check() const;
};

/// Groups features scoring >= min_score into regions (single linkage), box = members'
/// extent, score = best member's score raised by the evidence of the others
/// (max + log(1 + sum of the others' excess over min_score) / 2), best first.
/// Boxes are clipped to the image.
std::vector<ChangeRegion> group_regions(const std::vector<FeatureScore>& scores, cv::Size image_size,
                                        const RegionOptions& options = {});

// ---- Overlay ---------------------------------------------------------------------------

struct OverlayOptions {
  double alpha = 0.55;          ///< heatmap opacity
  double footprint = 2.0;       ///< splat sigma = footprint * feature scale
  double clip_quantile = 0.98;  ///< L at this quantile -> hot, at 1 - it -> cold
  int regions = 5;              ///< change regions drawn (best first)
};

/// Heatmap of L (Gaussian splats, max-combined, JET colours) blended on the image, with the
/// GT boxes in white, the top features as circles and the change regions (at most
/// `OverlayOptions::regions`, best first) as numbered magenta boxes. Returns a BGR uint8 image.
cv::Mat render_overlay(const cv::Mat& image, const std::vector<FeatureScore>& scores,
                       const std::vector<Box>& gt_boxes = {}, const OverlayOptions& options = {},
                       const std::vector<ChangeRegion>& regions = {});
/// render_overlay written as a PNG atomically.
void write_overlay_png(const std::string& path, const cv::Mat& image, const std::vector<FeatureScore>& scores,
                       const std::vector<Box>& gt_boxes = {}, const OverlayOptions& options = {},
                       const std::vector<ChangeRegion>& regions = {});

}  // namespace changedet::sbow
