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
  const RandomProjection& projection() const { return projection_; }
  const ExtractorOptions& options() const { return options_; }

 private:
  RandomProjection projection_;
  ExtractorOptions options_;
  cv::Ptr<HarrisLaplace> detector_;
};

/// Map sections:  `sbow.projection` (B, seed, matrix), `sbow.index` (per keyframe: frame,
/// anomaly flag, image size, feature count) and one `sbow.kf.<frame>` per keyframe
/// (keypoints + codes), so a keyframe loads without reading the others.
void save_keyframes(MapFileWriter& writer, const RandomProjection& projection,
                    const std::vector<ImageFeatures>& keyframes);

/// Lazy reader of the keyframe store of an open map file (keeps a reference to it).
class KeyframeStore {
 public:
  struct Entry {
    int frame = -1;
    bool anomaly = false;
    int image_width = 0, image_height = 0;
    std::size_t features = 0;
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

// ---- Overlay ---------------------------------------------------------------------------

struct OverlayOptions {
  double alpha = 0.55;          ///< heatmap opacity
  double footprint = 2.0;       ///< splat sigma = footprint * feature scale
  double clip_quantile = 0.98;  ///< L at this quantile -> hot, at 1 - it -> cold
};

/// Heatmap of L (Gaussian splats, max-combined, JET colours) blended on the image, with the
/// GT boxes in white and the top features as circles. Returns a BGR uint8 image.
cv::Mat render_overlay(const cv::Mat& image, const std::vector<FeatureScore>& scores,
                       const std::vector<Box>& gt_boxes = {}, const OverlayOptions& options = {});
/// render_overlay written as a PNG atomically.
void write_overlay_png(const std::string& path, const cv::Mat& image, const std::vector<FeatureScore>& scores,
                       const std::vector<Box>& gt_boxes = {}, const OverlayOptions& options = {});

}  // namespace changedet::sbow
