// BoLCF localization (SPEC.md §3): a grid of local descriptors per image, a fine
// hierarchical k-means vocabulary (up to 2^20 words, 20-bit codes), and NBNN ranking of
// the map images,
//     D(q, ref) = sum over query features f of  min over ref's words w of ||f - exemplar(w)||,
// smaller = more similar. Exact brute force is the reference; the fast search (an inverted
// file over the query features' nearest words giving lower bounds, then exact re-ranking in
// bound order) reports whether its top-R is proven exact and is measured against the exact
// one (recall of the exact top-R).
//
// Typical use (what the facade does):
//   auto ex = LocalFeatureExtractor::Create(LocalFeatureOptions{});      // built-in default
//   auto vocab = std::make_shared<const Vocabulary>(train_vocabulary(*training_seq, *ex));
//   BolcfIndex index(vocab);
//   index.add(frame, vocab->encode(ex->extract(image).descriptors));
//   auto top = index.query(ex->extract(query).descriptors, QueryOptions{});  // top_r = 10
// or all at once with BolcfLocalizer (build from a Sequence, save/load as map sections).
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include <opencv2/core.hpp>

#include "changedet/core.hpp"

namespace changedet {

// ---------------------------------------------------------------------------------------
// Local features
// ---------------------------------------------------------------------------------------

/// A grid of D-dimensional descriptors of one image: row i of `descriptors` (CV_32F) is the
/// descriptor at `positions[i]` (pixels of the input image).
struct LocalFeatures {
  cv::Mat descriptors;
  std::vector<cv::Point2f> positions;
  cv::Size image_size;

  std::size_t size() const { return positions.size(); }
  int dimension() const { return descriptors.cols; }
};

/// Options of a local feature extractor. `type` picks the extractor:
///   "dense_rootsift" (built-in default, no download): SIFT-like 4x4x8 gradient-orientation
///                    histograms on a grid_cols x grid_rows grid, one 128-D RootSIFT block per
///                    patch scale, concatenated (D = 128 * patch_scales.size());
///   "dnn":           any network OpenCV's dnn module reads (ONNX, Caffe, TensorFlow); the
///                    output blob (1 x C x H x W) of `layer` gives H*W descriptors of C dims.
struct LocalFeatureOptions {
  std::string type = "dense_rootsift";
  // --- dense_rootsift ---
  int grid_cols = 13;   ///< 13 x 13 = 169 positions, as CaffeNet conv5 in the paper
  int grid_rows = 13;
  int image_width = 320;  ///< images are resized to this width first (0 = keep)
  /// Patch side lengths as fractions of the (resized) image width, one 128-D block each.
  std::vector<double> patch_scales = {0.25};
  /// Blocks per patch scale: "rootsift" (128-D gradient histograms), "patchnorm" (64-D:
  /// the patch averaged to 8x8, zero mean, unit length, as SeqSLAM's patch normalisation),
  /// or "both" (192-D).
  std::string descriptor = "rootsift";
  bool root = true;     ///< RootSIFT (L1 normalise + sqrt) after SIFT's clip at 0.2
  bool equalize = false;  ///< CLAHE on the gray image before gradients
  // --- dnn ---
  std::string model;      ///< weights file (.onnx, .caffemodel, .pb)
  std::string config;     ///< .prototxt / .pbtxt when the framework needs one
  std::string framework;  ///< "" = from the file extension
  std::string layer;      ///< output layer name ("" = the network's last output)
  int input_width = 227, input_height = 227;
  cv::Scalar mean = cv::Scalar(104, 117, 123);  ///< subtracted (in input channel order)
  double scale = 1.0;     ///< multiplies pixel values after the mean subtraction
  bool swap_rb = false;   ///< BGR -> RGB before the network
  bool l2_normalize = true;  ///< unit-length descriptors (dnn)

  /// Throws std::invalid_argument naming the bad field.
  void check() const;
  /// As JSON (stored in maps as section bolcf.extractor) and back.
  Json to_json() const;
  static LocalFeatureOptions from_json(const Json& j);
};

/// A local feature extractor: image -> grid of descriptors.
class LocalFeatureExtractor {
 public:
  virtual ~LocalFeatureExtractor() = default;
  /// The extractor `options.type` names. Throws std::invalid_argument on bad options and
  /// IoError when a dnn model cannot be read.
  static std::unique_ptr<LocalFeatureExtractor> Create(const LocalFeatureOptions& options);

  /// Descriptors of an 8-bit gray, BGR or BGRA image. Thread-safe.
  virtual LocalFeatures extract(const cv::Mat& image) const = 0;
  /// Descriptor length D.
  virtual int dimension() const = 0;
  virtual const LocalFeatureOptions& options() const = 0;
  /// The cheapest cv::IMREAD_* decode of a frame that keeps what extract uses: a colour
  /// JPEG decodes ~6x faster as its luma alone, and a map build decodes every frame.
  virtual int decode_flags() const = 0;
};

/// Built-in dense RootSIFT grid (type "dense_rootsift").
class DenseRootSiftExtractor : public LocalFeatureExtractor {
 public:
  explicit DenseRootSiftExtractor(const LocalFeatureOptions& options);
  LocalFeatures extract(const cv::Mat& image) const override;
  int dimension() const override;
  const LocalFeatureOptions& options() const override { return options_; }
  /// Gray (cv::IMREAD_GRAYSCALE): the grid is computed on the gray image.
  int decode_flags() const override { return 0; }

 private:
  LocalFeatureOptions options_;
};

/// A network read by OpenCV's dnn module (type "dnn"). Queries are serialised by a mutex
/// (cv::dnn::Net is not re-entrant), so one extractor may be shared by threads.
class DnnFeatureExtractor : public LocalFeatureExtractor {
 public:
  explicit DnnFeatureExtractor(const LocalFeatureOptions& options);
  ~DnnFeatureExtractor() override;
  LocalFeatures extract(const cv::Mat& image) const override;
  /// C of the chosen layer (found by a forward pass of a blank image at construction).
  int dimension() const override { return dimension_; }
  const LocalFeatureOptions& options() const override { return options_; }
  /// Colour (cv::IMREAD_COLOR): a network may use the channels.
  int decode_flags() const override { return 0; }
  /// Runs the network on a ready-made N-D input blob and returns the chosen layer's output.
  cv::Mat forward_blob(const cv::Mat& blob) const;
  /// Descriptors from an output blob 1 x C x H x W: H*W rows of C, positions at the cell
  /// centres scaled to an image of `image_size`.
  LocalFeatures features_from_blob(const cv::Mat& out, cv::Size image_size) const;

 private:
  struct Impl;
  LocalFeatureOptions options_;
  std::unique_ptr<Impl> impl_;
  int dimension_ = 0;
};

/// Reads an ONNX TensorProto file (.pb, as in the ONNX test data sets) holding a float
/// tensor (raw_data or float_data) into an N-D CV_32F cv::Mat with the tensor's dims.
/// Throws IoError naming the file on anything else.
cv::Mat read_onnx_tensor(const std::string& path);

// ---------------------------------------------------------------------------------------
// Vocabulary
// ---------------------------------------------------------------------------------------

/// How the fast search finds a query feature's nearest words in a vocabulary of more than
/// Vocabulary::kExactNearestWordsBelow words (smaller ones are searched exactly).
enum class WordSearch {
  VocabularyTree,  ///< best-bin-first descent of the vocabulary's own k-means tree
  Flann,           ///< 4 randomized FLANN kd-trees over the exemplars (built on first use)
};

/// How a vocabulary file stores its centroids (section bolcf.vocabulary).
enum class VocabularyEncoding {
  Float32 = 0,  ///< layout 2: float32 per dimension (4 D bytes a word); memory-mapped in place
  Uint8 = 1,    ///< layout 3 (default of vocabulary files): 8 bits per dimension with a per-word
                ///< float32 offset and scale (D + 8 bytes a word), decoded once per process
  Pq16 = 2,     ///< layout 4: product quantization, 16 sub-vectors of 256 centroids (16 bytes a
                ///< word or inner node + a 256 x D float codebook); kept compressed, memory-mapped,
                ///< distances by asymmetric distance computation (ADC) from per-query tables
  Pq32 = 3,     ///< layout 4 with 32 sub-vectors (32 bytes a row)
};  // (the values are the encoding byte of bolcf.vocabulary_ref)
const char* to_string(VocabularyEncoding e);
/// "float32" / "uint8" / "pq16" / "pq32"; std::invalid_argument otherwise.
VocabularyEncoding vocabulary_encoding_from_string(const std::string& s);

/// 64-bit FNV-1a of bytes (continuing from `h`).
std::uint64_t fnv1a64(const void* data, std::size_t size, std::uint64_t h = 0xcbf29ce484222325ull);
/// A hash as 16 hex digits.
std::string hash_hex(std::uint64_t hash);

/// Where a vocabulary came from: the content hash of its file's bolcf.vocabulary section
/// (FNV-1a 64), the file and its size. hash == 0: not opened from a vocabulary file.
struct VocabularyFileRef {
  std::uint64_t hash = 0;
  std::string path;
  std::uint64_t bytes = 0;
  /// The hash as 16 hex digits.
  std::string hash_hex() const { return changedet::hash_hex(hash); }
};

/// Hierarchical k-means (SPEC: up to 2^20 words, 20-bit codes).
struct VocabularyOptions {
  int words = 1 << 20;     ///< maximum number of words (leaves), 2..2^20
  int branching = 32;      ///< children per node
  int iterations = 10;     ///< k-means iterations per node
  int max_node_samples = 20000;  ///< k-means runs on at most this many points per node
  /// train_vocabulary(Sequence) uses frames evenly spread so that at most this many
  /// descriptors are collected.
  std::size_t max_train_descriptors = 2000000;
  std::uint64_t seed = 1;
  void check() const;
};

struct VocabularyStats {
  std::size_t descriptors = 0;  ///< training descriptors
  int words = 0;                ///< leaves made
  int depth = 0;                ///< tree levels
  int nodes = 0;
  double mean_quantization_error = 0;  ///< mean ||f - exemplar(word(f))|| over training set
  double ms = 0;
};

/// A vocabulary tree whose leaves are the words; a word's exemplar f̄(w) is the mean of
/// its training descriptors. Immutable after training/loading; all queries thread-safe.
/// A product-quantized one (read from a pq16 / pq32 file) keeps every row as codes: its
/// exemplars are what the codes stand for, and every distance the library computes to a
/// word or inner node is the ADC distance to that (the exact distance up to rounding).
class Vocabulary {
 public:
  static constexpr int kMaxWords = 1 << 20;
  static constexpr int kCodeBits = 20;
  /// nearest_words() is exact (brute force) for vocabularies up to this size.
  static constexpr int kExactNearestWordsBelow = 2048;

  Vocabulary();
  ~Vocabulary();
  Vocabulary(Vocabulary&&) noexcept;
  Vocabulary& operator=(Vocabulary&&) noexcept;

  /// Trains on N x D CV_32F descriptors (N >= 2, finite values). progress(words, at most),
  /// when given, is called after every node split (from worker threads, one call at a time);
  /// an exception it throws stops the training and is rethrown.
  static Vocabulary train(const cv::Mat& descriptors, const VocabularyOptions& options = {},
                          VocabularyStats* stats = nullptr,
                          const std::function<void(std::size_t, std::size_t)>& progress = {});

  int size() const;       ///< number of words W
  int dimension() const;  ///< D
  bool empty() const { return size() == 0; }
  /// Word exemplars, W x D CV_32F (row w = f̄(w)). A product-quantized vocabulary decodes
  /// them on the first call (W x D x 4 bytes, kept; the library's own searches never call
  /// it, except for WordSearch::Flann's trees).
  const cv::Mat& exemplars() const;
  /// Product quantization (pq16 / pq32): the number M of sub-vectors a row is cut into
  /// (sub-vector s: dimensions [floor(s D / M), floor((s+1) D / M))), 0 for float rows.
  int pq_subvectors() const;
  /// The M one-byte codes of word w (a view of the mapped file). std::invalid_argument
  /// without product quantization.
  const std::uint8_t* pq_codes(std::uint32_t w) const;
  /// ADC tables of N x D queries: N x (M * 256) CV_32F, entry (i, 256 s + c) the squared
  /// distance of query i's sub-vector s to centroid c of sub-space s.
  cv::Mat pq_tables(const cv::Mat& queries) const;
  /// Squared distance of the query whose table row is `table` to word w: the sum of M
  /// table entries, = ‖q − f̄(w)‖² up to rounding.
  float pq_distance_sqr(const float* table, std::uint32_t w) const;
  /// Lower bounds for exact NBNN: an orthonormal basis of the exemplars' kBoundDims
  /// principal axes (basis, kBoundDims x D) and every exemplar projected on it (projected,
  /// W x kBoundDims). Since ‖basis (a − b)‖ ≤ ‖a − b‖, a projected distance bounds the full one
  /// from below, so the exact distance skips most full-length comparisons without changing
  /// its result. Computed on first use (thread-safe); empty when D < 2 kBoundDims and for
  /// product-quantized vocabularies (their ADC distances cost M table look-ups already).
  struct BoundProjection {
    cv::Mat basis;
    cv::Mat projected;
  };
  static constexpr int kBoundDims = 16;
  const BoundProjection& bound_projection() const;
  /// The word of one descriptor (tree descent), and of each row of an N x D matrix.
  std::uint32_t encode(const float* descriptor) const;
  std::vector<std::uint32_t> encode(const cv::Mat& descriptors) const;
  /// The k nearest words of each query row: exact for up to kExactNearestWordsBelow words,
  /// else approximate (4 FLANN kd-trees over the exemplars, built on first use; `checks`
  /// leaves visited). Output n x k, Euclidean distances,
  /// ascending. Thread-safe.
  void nearest_words(const cv::Mat& queries, int k, int checks, std::vector<std::uint32_t>& words,
                     std::vector<float>& distances) const;
  /// The same with a choice of the approximate search: WordSearch::Flann as above, or
  /// WordSearch::VocabularyTree, a best-bin-first search of the vocabulary tree that
  /// examines at least `checks` words (parallel over the query rows). Returned distances
  /// are exact for the words returned; which words are found is approximate.
  void nearest_words(const cv::Mat& queries, int k, int checks, std::vector<std::uint32_t>& words,
                     std::vector<float>& distances, WordSearch method) const;

  /// Serialised bytes (section "bolcf.vocabulary") and back; errors name `context`.
  /// to_bytes(): float32, lossless (layout 2; layout 1 for a tree read from layout 1, whose
  /// nodes are not breadth-first); to_bytes(Uint8): layout 3, 8-bit centroids;
  /// to_bytes(Pq16 / Pq32): layout 4, product quantization (a codebook trained by k-means in
  /// each sub-space on up to 65,536 of the rows, deterministic; a vocabulary read from the
  /// same encoding writes its own codebook and codes back unchanged). Layouts 3 and 4 need a
  /// tree trained or read from layouts 2-4. from_bytes reads layouts 1-4; with `backing`
  /// (what owns `data`, e.g. the memory-mapped file) a float32 layout-2 section and the
  /// codes of a layout-4 one are used in place instead of copied.
  std::vector<std::uint8_t> to_bytes() const;
  std::vector<std::uint8_t> to_bytes(VocabularyEncoding encoding) const;
  static Vocabulary from_bytes(const std::uint8_t* data, std::size_t size, const std::string& context,
                               std::shared_ptr<const void> backing = nullptr);
  /// How it was stored where it was read from (Float32 for a trained one).
  VocabularyEncoding encoding() const;
  /// The vocabulary file it was opened from (hash 0 when trained or read from a map).
  const VocabularyFileRef& file() const;
  /// Sets file() (load_vocabulary_file / open_vocabulary_file do).
  void set_file(VocabularyFileRef ref);
  void save(MapFileWriter& map) const;
  static Vocabulary load(const MapFileReader& map);
  /// A stand-alone vocabulary file (a map container holding bolcf.vocabulary).
  void save_file(const std::string& path) const;
  static Vocabulary load_file(const std::string& path);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// progress(stage, done, total) of the BoLCF builds (stages below); called from worker threads,
/// one call at a time; an exception it throws stops the work and is rethrown.
using BolcfProgress = std::function<void(const std::string& stage, std::size_t done, std::size_t total)>;

/// Extracts the features of every frame of `seq` (in parallel) and trains a vocabulary.
/// progress: "vocabulary features" after every frame, "vocabulary" after every node split.
Vocabulary train_vocabulary(const Sequence& seq, const LocalFeatureExtractor& extractor,
                            const VocabularyOptions& options = {}, VocabularyStats* stats = nullptr,
                            const BolcfProgress& progress = {});
/// The same over several sequences (the descriptor budget shared by their lengths).
Vocabulary train_vocabulary(const std::vector<const Sequence*>& sequences, const LocalFeatureExtractor& extractor,
                            const VocabularyOptions& options = {}, VocabularyStats* stats = nullptr,
                            const BolcfProgress& progress = {});

// ---------------------------------------------------------------------------------------
// NBNN index
// ---------------------------------------------------------------------------------------

struct QueryOptions {
  int top_r = 10;            ///< SPEC R
  bool exact = false;        ///< brute-force NBNN over every allowed map image
  // fast search
  int knn_words = 48;        ///< nearest words looked up per query feature (docs/bolcf.md, "Fewer words")
  /// How those nearest words are found (vocabularies above 2,048 words; smaller: exact).
  WordSearch word_search = WordSearch::VocabularyTree;
  int tree_checks = 192;     ///< VocabularyTree: words examined per nearest-word search
  int flann_checks = 512;    ///< Flann: leaves checked per nearest-word search
  int max_rerank = 50;       ///< exact re-rankings at most (in bound order; at least top_r)
  // exclusion: frames f with |f - exclude_frame| <= exclusion are left out (SPEC: 400)
  int exclude_frame = -1;    ///< < 0: no exclusion
  int exclusion = 0;
  /// Optional extra mask: a frame is searched only when allowed(frame) is true.
  std::function<bool(int frame)> allowed;
  void check() const;
};

struct QueryResult {
  int frame = 0;
  double distance = 0;  ///< NBNN distance D(q, ref), exact
};

struct QueryStats {
  bool exact = false;        ///< brute force was used
  /// Fast search: it stopped because the next candidate's lower bound exceeded the R-th
  /// exact distance, which proves the top-R exact when the nearest words found are the
  /// true ones (FLANN is approximate, so recall is still measured, not assumed).
  bool bound_stop = false;
  std::size_t searched = 0;  ///< allowed map images
  std::size_t reranked = 0;  ///< exact distances computed
  double ms = 0;
};

/// The map's images as word codes, with an inverted file. add() is not thread-safe;
/// const queries are (many threads may query one index).
class BolcfIndex {
 public:
  explicit BolcfIndex(std::shared_ptr<const Vocabulary> vocabulary);

  /// Adds a map image by its word codes (duplicates are dropped; at least one code, each
  /// < vocabulary size). Frames must be unique.
  void add(int frame, const std::vector<std::uint32_t>& codes);
  /// Encodes N x D descriptors with the vocabulary and adds them.
  void add_descriptors(int frame, const cv::Mat& descriptors);

  /// The top-R map images for N x D query descriptors, best first.
  std::vector<QueryResult> query(const cv::Mat& descriptors, const QueryOptions& options = {},
                                 QueryStats* stats = nullptr) const;
  /// Shorthand: fast query with a frame mask.
  std::vector<QueryResult> query(const cv::Mat& descriptors, int top_r,
                                 const std::function<bool(int frame)>& allowed) const;
  /// Exact NBNN distance of the query to one stored frame.
  double distance(const cv::Mat& descriptors, int frame) const;

  std::size_t size() const { return frames_.size(); }
  const std::vector<int>& frames() const { return frames_; }
  /// Word codes of the i-th added image (sorted, unique).
  const std::vector<std::uint32_t>& codes(std::size_t i) const { return codes_.at(i); }
  const Vocabulary& vocabulary() const { return *vocab_; }
  std::shared_ptr<const Vocabulary> vocabulary_ptr() const { return vocab_; }
  /// Bytes an image takes on average in section bolcf.index (frame, count, Rice-coded codes).
  double bytes_per_image() const;

  /// Section "bolcf.index" (layout 2: per image the frame as a varint delta, the code count,
  /// and the sorted codes' gaps Rice-coded with a per-image parameter, ~10-12 bits a code;
  /// layout 1, 20 bits a code, is still read). The vocabulary is separate.
  std::vector<std::uint8_t> to_bytes() const;
  static BolcfIndex from_bytes(const std::uint8_t* data, std::size_t size, const std::string& context,
                               std::shared_ptr<const Vocabulary> vocabulary);
  void save(MapFileWriter& map) const;
  static BolcfIndex load(const MapFileReader& map, std::shared_ptr<const Vocabulary> vocabulary);

  /// Share of `reference` frames (first top_r of it) found in `result`: recall of the
  /// exact top-R.
  static double recall(const std::vector<QueryResult>& reference, const std::vector<QueryResult>& result);

 private:
  // q: N x D query descriptors; qp: their projection on the vocabulary's bound basis
  // (N x kBoundDims, or empty: no lower bounds).
  // tables: their ADC tables (product-quantized vocabularies, else empty).
  double exact_distance(const cv::Mat& q, const cv::Mat& qp, const cv::Mat& tables, std::size_t entry,
                        double stop_above) const;
  cv::Mat project_for_bounds(const cv::Mat& q) const;
  cv::Mat tables_for(const cv::Mat& q) const;
  std::shared_ptr<const Vocabulary> vocab_;
  std::vector<int> frames_;
  std::vector<std::vector<std::uint32_t>> codes_;
  std::vector<std::vector<std::uint32_t>> postings_;  // word -> entries
  std::unordered_map<int, std::size_t> entry_of_;     // frame -> entry
};

// ---------------------------------------------------------------------------------------
// Localizer: extractor + vocabulary + index, as map sections bolcf.*
// ---------------------------------------------------------------------------------------

struct BolcfOptions {
  LocalFeatureOptions features;
  VocabularyOptions vocabulary;
  /// Reads a YAML/JSON config (cv::FileStorage) with a `bolcf` mapping whose keys are the
  /// option names above (e.g. bolcf: {grid_cols: 13, words: 65536, type: dnn, model: …}).
  /// Unknown keys raise std::invalid_argument naming them.
  static BolcfOptions from_config_file(const std::string& path);
  Json to_json() const;
};

struct BolcfBuildStats {
  std::size_t frames = 0;
  int words = 0;
  bool trained_on_map = false;   ///< no vocabulary was given: trained on the map's frames
  VocabularyStats vocabulary;
  double bytes_per_image = 0;
  double extract_ms = 0;         ///< total extraction time
  std::string note;              ///< what was decided (trained on the map, features of the vocabulary file)
};

class BolcfLocalizer {
 public:
  BolcfLocalizer(std::unique_ptr<LocalFeatureExtractor> extractor, std::shared_ptr<const Vocabulary> vocabulary);

  /// Builds the localization part of a map from every frame of `seq` (frame ids are the
  /// frame indices). Without a vocabulary, one is trained on the sequence's own frames
  /// (stats->trained_on_map). A given vocabulary must match the extractor's dimension.
  /// progress: train_vocabulary's stages (when it trains one), then "localization index"
  /// after every indexed frame (see BolcfProgress).
  static BolcfLocalizer build(const Sequence& seq, const BolcfOptions& options,
                              std::shared_ptr<const Vocabulary> vocabulary = nullptr,
                              BolcfBuildStats* stats = nullptr, const BolcfProgress& progress = {});

  void add_image(int frame, const cv::Mat& image);
  std::vector<QueryResult> localize(const cv::Mat& image, const QueryOptions& options = {},
                                    QueryStats* stats = nullptr) const;

  const LocalFeatureExtractor& extractor() const { return *extractor_; }
  const Vocabulary& vocabulary() const { return index_.vocabulary(); }
  const BolcfIndex& index() const { return index_; }
  BolcfIndex& index() { return index_; }

  /// Sections bolcf.extractor (JSON), bolcf.index, and either bolcf.vocabulary_ref (when the
  /// vocabulary was opened from a vocabulary file: its hash and file name, not its words)
  /// or bolcf.vocabulary (the words, e.g. a vocabulary trained on the map).
  void save(MapFileWriter& map) const;
  /// A map holding a vocabulary reference needs the file: `vocabulary_file` when given,
  /// else the stored file name beside the map (see resolve_map_vocabulary). A map holding
  /// its words ignores `vocabulary_file`.
  static BolcfLocalizer load(const MapFileReader& map, const std::string& vocabulary_file = "");

 private:
  std::unique_ptr<LocalFeatureExtractor> extractor_;
  BolcfIndex index_;
};

/// A vocabulary file (`changedet vocab train`): sections bolcf.vocabulary and
/// bolcf.extractor (the features it was trained on), written atomically. Returns the
/// content hash maps will reference it by (VocabularyFileRef::hash).
std::uint64_t save_vocabulary_file(const std::string& path, const Vocabulary& vocabulary,
                                   const LocalFeatureOptions& features,
                                   VocabularyEncoding encoding = VocabularyEncoding::Uint8);
/// Loads a vocabulary file (a private copy; file() set); `features` (optional) receives
/// its extractor options.
Vocabulary load_vocabulary_file(const std::string& path, LocalFeatureOptions* features = nullptr);
/// The same, shared: a process-wide cache keyed by the file (device, inode, size, mtime)
/// and by content hash (weak pointers), so every map of one vocabulary in a process uses
/// one copy, and a float32 file (or the codes of a pq one) is memory-mapped once and used in
/// place. Thread-safe.
std::shared_ptr<const Vocabulary> open_vocabulary_file(const std::string& path, LocalFeatureOptions* features = nullptr);
/// Hash, path and size of a vocabulary file without decoding it (checks its CRCs).
VocabularyFileRef vocabulary_file_ref(const std::string& path);

/// A map's reference to its vocabulary file (section bolcf.vocabulary_ref).
struct MapVocabularyRef {
  std::uint64_t hash = 0;
  std::string file_name;  ///< the vocabulary file's name when the map was built (a hint)
  std::uint64_t bytes = 0;  ///< its size then
  int words = 0;
  int dimension = 0;
  VocabularyEncoding encoding = VocabularyEncoding::Uint8;
  static constexpr const char* kSection = "bolcf.vocabulary_ref";
  std::vector<std::uint8_t> to_bytes() const;
  static MapVocabularyRef from_bytes(const std::uint8_t* data, std::size_t size, const std::string& context);
  /// The reference of `map`, if it holds one.
  static bool read(const MapFileReader& map, MapVocabularyRef& ref);
};

/// The file a map's vocabulary reference resolves to: `vocabulary_file` when given, else
/// the stored file name in the map's folder. IoError naming the map, the file and the hash
/// when it is not found.
std::string find_map_vocabulary(const MapFileReader& map, const MapVocabularyRef& ref,
                                const std::string& vocabulary_file);
/// The vocabulary of a map: its own words (bolcf.vocabulary), or the referenced file
/// (found as find_map_vocabulary says, opened shared, its hash checked: a mismatch is an
/// IoError naming both files and both hashes).
std::shared_ptr<const Vocabulary> load_map_vocabulary(const MapFileReader& map, const std::string& vocabulary_file = "");

/// The localization part of `changedet map build`: builds a BolcfLocalizer over `seq`
/// and adds its sections (bolcf.extractor, bolcf.vocabulary or bolcf.vocabulary_ref, bolcf.index) to `map`.
/// With a vocabulary file, its extractor options replace options.features (the words only
/// make sense for those features); without one, a vocabulary is trained on the sequence's
/// own frames. stats.note says which happened.
BolcfBuildStats build_bolcf_map(const Sequence& seq, const BolcfOptions& options, const std::string& vocabulary_file,
                                MapFileWriter& map);

}  // namespace changedet
