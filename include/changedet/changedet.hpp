// changedet facade: composes the four components into the paper's pipeline.
//
//   changedet::ChangeDetector det;                       // Options: SPEC.md defaults
//   det.build_map(*changedet::Sequence::Open("route/")); // VO, motion prior, BoLCF, SBoW
//   det.save("route.map");
//   auto map = changedet::ChangeDetector::load("route.map");
//   auto result = map.detect(cv::imread("query.png"));   // every feature's likelihood
//
// Header-only: the components live in the library; this file only wires them.
#pragma once

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdlib>
#include <exception>
#include <mutex>
#include <chrono>
#include <cmath>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <sstream>
#include <string>
#include <type_traits>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/bolcf.hpp"
#include "changedet/core.hpp"
#include "changedet/egomotion.hpp"
#include "changedet/evaluation.hpp"
#include "changedet/motion_prior.hpp"
#include "changedet/sbow.hpp"

namespace changedet {

/// Every parameter of the pipeline, grouped per component (defaults = SPEC.md).
struct ChangeDetectorOptions {
  EgoMotionOptions egomotion;          ///< VO, curvature window L, Tc, keyframe step
  MotionPriorOptions motion_prior;     ///< N, rounds, words, Tm, unit offset
  BolcfOptions bolcf;                  ///< local features + vocabulary (2^20 words max)
  QueryOptions localization;           ///< R = top_r and the fast NBNN search
  sbow::HarrisLaplaceOptions detector; ///< SBoW keypoints
  int bits = 128;                      ///< B, bits per binary SIFT code
  std::uint64_t projection_seed = sbow::RandomProjection::kDefaultSeed;
  sbow::ScorerOptions scorer;          ///< K, motion prior on/off, skip on anomaly keyframes
  bool learn_motion_prior = true;      ///< false: build without a prior (ablation)
  /// Used when the sequence has no calib.txt: fx = fy = focal_guess * image width.
  double focal_guess = 0.8;
  /// build_map with a frame whose image is missing or undecodable: Fail (an IoError naming
  /// the file) or Skip (the map is built from the readable frames; MapBuildStats lists the others).
  UnreadableFrames unreadable_frames = UnreadableFrames::Fail;

  void check() const {
    egomotion.check();
    motion_prior.check();
    bolcf.features.check();
    bolcf.vocabulary.check();
    localization.check();
    detector.check();
    scorer.check();
    CHANGEDET_CHECK(bits >= 16 && bits <= 256, "bits (B) must be in [16, 256], got " << bits);
    CHANGEDET_CHECK(focal_guess > 0 && std::isfinite(focal_guess), "focal_guess must be > 0, got " << focal_guess);
  }

  /// The parameters as JSON (stored in the map, shown by `changedet map info`).
  Json to_json() const {
    Json p = Json::object();
    p["R"] = localization.top_r;
    p["K"] = scorer.k;
    p["B"] = bits;
    p["Tm"] = motion_prior.tm;  // 0 = calibrated when the map was built (map info shows the value)
    p["Tm_false_alarm"] = motion_prior.tm_false_alarm;
    p["motion_all_offsets"] = motion_prior.all_offsets;
    p["Tc"] = egomotion.curvature_threshold_deg;
    p["L"] = egomotion.curvature_window;
    p["N"] = motion_prior.database_size;
    p["rounds"] = motion_prior.rounds;
    p["words"] = motion_prior.words;
    p["vocab"] = bolcf.vocabulary.words;
    p["keyframe_step"] = egomotion.keyframe_step;
    p["keyframe_mode"] = egomotion.keyframe_mode == KeyframeMode::EveryN ? "every_n" : "track_survival";
    p["motion_prior"] = learn_motion_prior && scorer.use_motion_prior;
    p["skip_prior_on_anomaly_keyframes"] = scorer.skip_prior_on_anomaly_keyframes;
    p["projection_seed"] = static_cast<double>(projection_seed);
    p["local_features"] = bolcf.features.to_json();
    return p;
  }
};

/// Sets one parameter by its SPEC.md name from text (what `--set KEY=VALUE` and the YAML
/// reader use): R, K, B, Tm (0 = calibrated), Tm_false_alarm, motion_all_offsets (0/1), Tc, L, N,
/// rounds, words, vocab, keyframe_step, keyframe_mode
/// ("every_n" | "track_survival"), motion_prior (0/1), skip_prior_on_anomaly_keyframes (0/1),
/// projection_seed, bolcf_image_width, unreadable_frames ("fail" | "skip"). Throws
/// std::invalid_argument naming the key or value.
inline void set_option(ChangeDetectorOptions& o, const std::string& key, const std::string& value) {
  const auto number = [&]() {
    char* end = nullptr;
    const double v = std::strtod(value.c_str(), &end);
    CHANGEDET_CHECK(!value.empty() && *end == '\0' && std::isfinite(v),
                    "option '" << key << "': expected a number, got '" << value << "'");
    return v;
  };
  const auto integer = [&]() {
    const double v = number();
    CHANGEDET_CHECK(std::floor(v) == v && std::fabs(v) < 2e9, "option '" << key << "': expected an integer, got '" << value << "'");
    return static_cast<int>(v);
  };
  const auto flag = [&]() {
    const int v = integer();
    CHANGEDET_CHECK(v == 0 || v == 1, "option '" << key << "': expected 0 or 1, got '" << value << "'");
    return v == 1;
  };
  if (key == "R") o.localization.top_r = integer();
  else if (key == "K") o.scorer.k = integer();
  else if (key == "B") o.bits = integer();
  else if (key == "Tm") o.motion_prior.tm = number();
  else if (key == "Tm_false_alarm") o.motion_prior.tm_false_alarm = number();
  else if (key == "motion_all_offsets") o.motion_prior.all_offsets = flag();
  else if (key == "Tc") o.egomotion.curvature_threshold_deg = number();
  else if (key == "L") o.egomotion.curvature_window = integer();
  else if (key == "N") o.motion_prior.database_size = integer();
  else if (key == "rounds") o.motion_prior.rounds = integer();
  else if (key == "words") o.motion_prior.words = integer();
  else if (key == "vocab") o.bolcf.vocabulary.words = integer();
  else if (key == "keyframe_step") o.egomotion.keyframe_step = integer();
  else if (key == "bolcf_image_width") o.bolcf.features.image_width = integer();
  else if (key == "projection_seed") {
    // Digits are read exactly (all 64 bits); other numbers ("1e6") as a double below 2^64
    // (fuzz_options finding: 1e20 was cast to uint64, undefined behaviour).
    if (!value.empty() && value.find_first_not_of("0123456789") == std::string::npos) {
      errno = 0;
      const unsigned long long v = std::strtoull(value.c_str(), nullptr, 10);
      CHANGEDET_CHECK(errno != ERANGE, "option 'projection_seed': " << value << " does not fit 64 bits");
      o.projection_seed = v;
    } else {
      const double v = number();
      CHANGEDET_CHECK(v >= 0 && std::floor(v) == v && v < 18446744073709551616.0,
                      "option 'projection_seed': expected an integer in [0, 2^64), got '" << value << "'");
      o.projection_seed = static_cast<std::uint64_t>(v);
    }
  } else if (key == "unreadable_frames") {
    CHANGEDET_CHECK(value == "fail" || value == "skip",
                    "option 'unreadable_frames': expected fail or skip, got '" << value << "'");
    o.unreadable_frames = value == "skip" ? UnreadableFrames::Skip : UnreadableFrames::Fail;
  } else if (key == "motion_prior") o.learn_motion_prior = o.scorer.use_motion_prior = flag();
  else if (key == "skip_prior_on_anomaly_keyframes") o.scorer.skip_prior_on_anomaly_keyframes = flag();
  else if (key == "keyframe_mode") {
    CHANGEDET_CHECK(value == "every_n" || value == "track_survival",
                    "option 'keyframe_mode': expected every_n or track_survival, got '" << value << "'");
    o.egomotion.keyframe_mode = value == "every_n" ? KeyframeMode::EveryN : KeyframeMode::TrackSurvival;
  } else {
    CHANGEDET_CHECK(false, "unknown option '" << key << "'");
  }
}

/// Reads options from a YAML (or JSON; not XML) file through cv::FileStorage: the keys of
/// set_option, plus a `bolcf` mapping (docs/bolcf.md). Unknown keys are an error (typos
/// must not pass silently); errors are IoError naming the file.
inline ChangeDetectorOptions read_options_file(const std::string& path, ChangeDetectorOptions o = {}) {
  // Checked before OpenCV parses it (core/file_storage.hpp: a size limit, one YAML document).
  const cv::FileStorage fs = open_file_storage(path, "options file");
  const cv::FileNode root = fs.root();
  // A file that is empty or holds no mapping sets nothing; any other top-level node (a list,
  // a lone value) is an error: keys() would assert (fuzz_options finding).
  if (root.empty() || root.isNone()) {
    o.check();
    return o;
  }
  CHANGEDET_IO_CHECK(root.isMap(), path << ": expected a mapping of options (KEY: VALUE), found a "
                                        << (root.isSeq() ? "list" : "single value"));
  try {
    if (!root["bolcf"].empty()) o.bolcf = BolcfOptions::from_config_file(path);
    for (const auto& key : root.keys()) {
      if (key == "bolcf") continue;
      const cv::FileNode n = root[key];
      std::string value;
      if (n.isInt()) {
        value = std::to_string(static_cast<int>(n));
      } else if (n.isReal()) {
        std::ostringstream os;
        os.precision(17);
        os << static_cast<double>(n);
        value = os.str();
      } else if (n.isString()) {
        value = static_cast<std::string>(n);
      } else {
        throw std::invalid_argument("option '" + key + "' must be a number or a string");
      }
      set_option(o, key, value);
    }
    o.check();
  } catch (const std::invalid_argument& e) {
    throw IoError(path + ": " + e.what());
  } catch (const cv::Exception& e) {
    throw IoError(path + ": cannot read options: " + e.what());
  }
  return o;
}

/// What build_map / add_frames did.
struct MapBuildStats {
  std::size_t frames = 0;
  std::size_t keyframes = 0;
  std::size_t anomaly_frames = 0;
  std::size_t odometry_failures = 0;   ///< frames whose VO status is not ok (reported, not fatal)
  std::size_t motion_words = 0;
  int vocabulary_words = 0;
  bool vocabulary_trained_on_map = false;
  bool intrinsics_guessed = false;
  /// Frames left out because their image could not be read (UnreadableFrames::Skip); the
  /// map's frame i is then the i-th readable frame of the sequence.
  std::vector<SkippedFrame> skipped_frames;
  MotionPriorStats motion_prior;
  std::map<std::string, double> ms;    ///< per stage
};

/// Per query: which map frames a query may use (the loop-closure protocol).
struct DetectOptions {
  int exclude_frame = -1;  ///< map frames with |f - exclude_frame| <= exclusion are not used
  int exclusion = 0;
  int top_r = 0;           ///< 0 = options().localization.top_r
  bool use_motion_prior = true;
};

struct DetectionResult {
  std::vector<sbow::FeatureScore> features;   ///< every query feature with its likelihood
  std::vector<QueryResult> localization;      ///< top-R map frames with NBNN distances
  std::vector<int> references;                ///< keyframes used as references
  std::map<std::string, double> ms;           ///< localize, extract, score, total
  sbow::ScoreStats score_stats;
};

/// Per map frame: what the map knows about it.
struct MapFrame {
  int index = 0;
  double timestamp = 0;
  std::string image_path;
  std::optional<Pose> pose;  ///< from the sequence (GT/GPS), when it had poses
  bool keyframe = false;
  bool anomaly = false;
  double curvature_deg = 0;
};

class ChangeDetector {
 public:
  using Progress = std::function<void(const std::string& stage, std::size_t done, std::size_t total)>;

  explicit ChangeDetector(ChangeDetectorOptions options = {}) : options_(std::move(options)) { options_.check(); }

  const ChangeDetectorOptions& options() const { return options_; }
  /// Query-time options (R, K, prior on/off) may change on a loaded map.
  ChangeDetectorOptions& mutable_options() { return options_; }

  /// Builds the whole map from a sequence: ego-motion (tracks, VO, anomaly flags,
  /// keyframes), the motion prior (unless given with set_motion_prior or disabled),
  /// the BoLCF vocabulary (unless given with set_vocabulary: then it is trained on the
  /// map's own frames, and the stats say so) and index, and SBoW features of keyframes.
  MapBuildStats build_map(const Sequence& input, const Progress& progress = nullptr) {
    options_.check();
    MapBuildStats st;
    std::optional<ReadableFrames> readable;
    if (options_.unreadable_frames == UnreadableFrames::Skip) {
      report(progress, "check images", 0, input.size());
      st.skipped_frames = readable.emplace(input).skipped();
    }
    const Sequence& sequence = readable ? static_cast<const Sequence&>(*readable) : input;
    CHANGEDET_CHECK(sequence.size() >= 2, sequence.path() << ": a map needs at least 2 frames, got " << sequence.size()
                                                          << (readable ? " readable" : ""));
    Timer total;
    frames_.clear();
    keyframe_features_.clear();
    reader_.reset();

    // 1. Ego-motion.
    report(progress, "odometry", 0, sequence.size());
    Timer t;
    const cv::Mat first = sequence.load_image(0, cv::IMREAD_GRAYSCALE);
    image_size_ = first.size();
    VisualOdometry vo(camera_for(sequence, first, &st.intrinsics_guessed), options_.egomotion);
    const std::vector<OdometryFrame> odo = vo.run(sequence);
    st.ms["odometry"] = t.lap();
    report(progress, "odometry", sequence.size(), sequence.size());
    odometry_.clear();
    append_frames(sequence, 0, odo, st);

    // 2. Motion prior from the tracks (skipping anomaly ego-motion frames).
    if (options_.learn_motion_prior && !prior_given_) {
      std::vector<bool> anomaly;
      for (const auto& f : frames_) anomaly.push_back(f.anomaly);
      std::vector<Pose> poses;
      if (sequence.has_poses())
        for (const auto& f : frames_) poses.push_back(*f.pose);
      MotionPriorLearner learner(options_.motion_prior);
      learner.add_tracks(vo.tracker().tracks(), anomaly, image_size_.width, poses);
      if (!learner.features().empty()) {
        prior_ = std::make_shared<MotionVocabulary>(learner.learn());
      } else {
        prior_.reset();
      }
      st.motion_prior = learner.stats();
      st.ms["motion_prior"] = t.lap();
    }
    st.motion_words = prior_ ? prior_->size() : 0;

    // 3. BoLCF vocabulary and index.
    report(progress, "localization index", 0, sequence.size());
    BolcfBuildStats bstats;
    localizer_ = std::make_shared<BolcfLocalizer>(
        BolcfLocalizer::build(sequence, options_.bolcf, vocabulary_, &bstats));
    vocabulary_ = localizer_->index().vocabulary_ptr();
    st.vocabulary_words = bstats.words;
    st.vocabulary_trained_on_map = bstats.trained_on_map;
    st.ms["bolcf"] = t.lap();
    report(progress, "localization index", sequence.size(), sequence.size());

    // 4. SBoW features of keyframes.
    projection_ = sbow::RandomProjection(options_.bits, options_.projection_seed);
    extractor_ = std::make_shared<sbow::FeatureExtractor>(projection_, sbow_extractor_options());
    add_keyframe_features(sequence, 0, sequence.size(), progress);
    st.ms["sbow"] = t.lap();
    std::size_t kf_features = 0;
    for (const auto& [frame, f] : keyframe_features_) kf_features += f.size();
    CHANGEDET_RUNTIME(kf_features > 0, sequence.path() << ": no features in any of the " << keyframe_features_.size()
                                                       << " keyframes (blank, black or saturated images?): "
                                                          "such a map cannot explain anything");

    st.frames = frames_.size();
    st.ms["total"] = total.lap();
    return st;
  }

  /// Extends a built or loaded map with frames [first, first+count) of `sequence`
  /// (count 0 = to the end) without rebuilding: their VO (continuing the frame indices),
  /// BoLCF codes and keyframe features are added; the motion prior and the vocabulary
  /// are kept. The new frames get map indices size(), size()+1, ...
  MapBuildStats add_frames(const Sequence& sequence, std::size_t first = 0, std::size_t count = 0,
                           const Progress& progress = nullptr) {
    require_map("add_frames");
    CHANGEDET_CHECK(first < sequence.size(), "add_frames: first frame " << first << " is beyond the sequence's "
                                                                          << sequence.size() << " frames");
    const std::size_t n = count == 0 ? sequence.size() - first : std::min(count, sequence.size() - first);
    MapBuildStats st;
    Timer t;
    materialize_keyframes();
    const cv::Mat img0 = sequence.load_image(first, cv::IMREAD_GRAYSCALE);
    CHANGEDET_CHECK(img0.size() == image_size_, "add_frames: image size " << img0.cols << "x" << img0.rows
                                                                           << " differs from the map's "
                                                                           << image_size_.width << "x"
                                                                           << image_size_.height);
    VisualOdometry vo(camera_for(sequence, img0, &st.intrinsics_guessed), options_.egomotion);
    const std::vector<OdometryFrame> odo = vo.run(sequence, first, n);
    const int base = static_cast<int>(frames_.size());
    append_frames(sequence, first, odo, st);
    st.ms["odometry"] = t.lap();
    for (std::size_t k = 0; k < n; ++k) {
      report(progress, "localization index", k, n);
      localizer_->add_image(base + static_cast<int>(k), sequence.load_image(first + k));
    }
    st.ms["bolcf"] = t.lap();
    add_keyframe_features(sequence, first, n, progress, base - static_cast<int>(first));
    st.ms["sbow"] = t.lap();
    st.frames = n;
    st.motion_words = prior_ ? prior_->size() : 0;
    st.vocabulary_words = vocabulary_ ? vocabulary_->size() : 0;
    return st;
  }

  /// Gives a motion prior learned elsewhere (build_map then does not learn one).
  void set_motion_prior(std::shared_ptr<const MotionVocabulary> prior) {
    prior_ = std::move(prior);
    prior_given_ = prior_ != nullptr;
  }
  /// Gives a BoLCF vocabulary trained on an independent image set (recommended).
  void set_vocabulary(std::shared_ptr<const Vocabulary> vocabulary) { vocabulary_ = std::move(vocabulary); }

  bool has_map() const { return localizer_ != nullptr; }
  std::size_t size() const { return frames_.size(); }
  const std::vector<MapFrame>& frames() const { return frames_; }
  const std::vector<OdometryFrame>& odometry() const { return odometry_; }
  std::vector<int> keyframes() const {
    std::vector<int> k;
    for (const auto& f : frames_)
      if (f.keyframe) k.push_back(f.index);
    return k;
  }
  std::shared_ptr<const MotionVocabulary> motion_prior() const { return prior_; }
  const BolcfLocalizer& localizer() const {
    require_map("localizer");
    return *localizer_;
  }
  cv::Size image_size() const { return image_size_; }

  /// Top-R map frames (best first) for an image (gray or BGR uint8). Thread-safe.
  std::vector<QueryResult> localize(const cv::Mat& image, int top_r = 0, const DetectOptions& options = {}) const {
    require_map("localize");
    check_query_image(image);
    check_top_r(top_r, "localize: R");
    check_top_r(options.top_r, "DetectOptions.top_r");
    QueryOptions q = options_.localization;
    if (top_r > 0) q.top_r = top_r;
    else if (options.top_r > 0) q.top_r = options.top_r;
    if (options.exclude_frame >= 0 && options.exclusion > 0) {
      q.exclude_frame = options.exclude_frame;
      q.exclusion = options.exclusion;
    }
    return localizer_->localize(image, q);
  }

  /// Localizes, predicts from the top-R references' keyframes and scores every feature
  /// of the query. Thread-safe.
  DetectionResult detect(const cv::Mat& image, const DetectOptions& options = {}) const {
    require_map("detect");
    check_query_image(image);
    check_query_size(image);
    check_top_r(options.top_r, "DetectOptions.top_r");
    DetectionResult r;
    Timer t;
    r.localization = localize(image, 0, options);
    r.ms["localize"] = t.lap();
    r.references = references_for(r.localization, options);
    const sbow::ImageFeatures query = extractor_->extract(image);
    r.ms["extract"] = t.lap();
    r.features = score_against(query, r.references, options.use_motion_prior, &r.score_stats);
    r.ms["score"] = t.lap();
    r.ms["total"] = r.ms["localize"] + r.ms["extract"] + r.ms["score"];
    return r;
  }

  /// SBoW features of a query image (for scoring it several ways, as the evaluation does);
  /// `sift_descriptors` (optional) receives the float SIFT descriptors, one row per feature.
  sbow::ImageFeatures extract_query(const cv::Mat& image, cv::Mat* sift_descriptors = nullptr) const {
    require_map("extract_query");
    check_query_image(image);
    check_query_size(image);
    return extractor_->extract(image, sift_descriptors);
  }

  /// The map's random projection (B bits, seed) that made its SBoW codes.
  const sbow::RandomProjection& projection() const { return projection_; }

  /// Scores already-extracted query features against given reference keyframes.
  std::vector<sbow::FeatureScore> score_against(const sbow::ImageFeatures& query, const std::vector<int>& references,
                                                bool use_motion_prior, sbow::ScoreStats* stats = nullptr) const {
    require_map("score");
    std::vector<sbow::ImageFeatures> loaded;
    loaded.reserve(references.size());
    for (int f : references) loaded.push_back(keyframe_features(f));
    std::vector<const sbow::ImageFeatures*> refs;
    for (const auto& l : loaded) refs.push_back(&l);
    return score_loaded(query, refs, use_motion_prior, stats);
  }

  /// The same with reference keyframe features already loaded (keyframe_features), so a
  /// caller scoring one query several ways reads each keyframe once.
  std::vector<sbow::FeatureScore> score_loaded(const sbow::ImageFeatures& query,
                                               const std::vector<const sbow::ImageFeatures*>& refs,
                                               bool use_motion_prior, sbow::ScoreStats* stats = nullptr) const {
    require_map("score");
    sbow::ScorerOptions so = options_.scorer;
    so.use_motion_prior = so.use_motion_prior && use_motion_prior && prior_ != nullptr;
    return sbow::score(query, refs, so.use_motion_prior ? prior_.get() : nullptr, so, stats);
  }

  /// Each retrieved frame replaced by its nearest allowed keyframe by view index
  /// (SPEC.md §1); duplicates removed, order kept.
  std::vector<int> references_for(const std::vector<QueryResult>& retrieved, const DetectOptions& options = {}) const {
    std::vector<int> kf;
    for (const auto& f : frames_)
      if (f.keyframe && allowed(f.index, options)) kf.push_back(f.index);
    return nearest_keyframes(retrieved, kf);
  }

  /// Each retrieved frame replaced by its nearest frame of `keyframes` (sorted ascending)
  /// by view index, the earlier one on a tie; duplicates removed, order kept.
  static std::vector<int> nearest_keyframes(const std::vector<QueryResult>& retrieved, const std::vector<int>& keyframes) {
    const std::vector<int>& kf = keyframes;
    std::vector<int> out;
    std::set<int> seen;
    for (const auto& q : retrieved) {
      if (kf.empty()) break;
      const auto it = std::lower_bound(kf.begin(), kf.end(), q.frame);
      int best = it == kf.end() ? kf.back() : *it;
      if (it != kf.begin() && (it == kf.end() || q.frame - *(it - 1) <= *it - q.frame)) best = *(it - 1);
      if (seen.insert(best).second) out.push_back(best);
    }
    return out;
  }

  /// Whether a map frame may be used by a query with these options (outside its exclusion).
  static bool allowed_frame(int frame, const DetectOptions& options) { return allowed(frame, options); }

  /// Features of one keyframe (from memory after a build, lazily from the file after load).
  sbow::ImageFeatures keyframe_features(int frame) const {
    const auto it = keyframe_features_.find(frame);
    if (it != keyframe_features_.end()) return it->second;
    CHANGEDET_CHECK(store_ && store_->has(frame), "frame " << frame << " is not a keyframe of this map");
    return store_->load(frame);
  }

  // ---- persistence -----------------------------------------------------------------
  static constexpr const char* kFramesSection = "map.frames";

  /// Writes the whole map atomically (temp file + fsync + rename).
  void save(const std::string& path) const {
    require_map("save");
    MapFileWriter w;
    Json meta = Json::object();
    meta["changedet_version"] = version();
    meta["frames"] = frames_.size();
    meta["keyframes"] = keyframes().size();
    meta["motion_words"] = prior_ ? prior_->size() : 0;
    meta["motion_tm"] = prior_ ? prior_->tm() : 0.0;  // the threshold in use (calibrated or set)
    meta["vocabulary_words"] = vocabulary_ ? vocabulary_->size() : 0;
    meta["image_width"] = image_size_.width;
    meta["image_height"] = image_size_.height;
    meta["parameters"] = options_.to_json();
    const std::string ms = meta.dump(2);
    w.add_section("meta", std::vector<std::uint8_t>(ms.begin(), ms.end()));

    ByteWriter fb;
    fb.put_u64(frames_.size());
    for (const auto& f : frames_) {
      fb.put_i32(f.index);
      fb.put_f64(f.timestamp);
      fb.put_string(f.image_path);
      fb.put_u8(f.pose ? 1 : 0);
      const auto a = f.pose ? f.pose->to_row_major() : std::array<double, 12>{};
      for (double v : a) fb.put_f64(v);
      fb.put_u8(static_cast<std::uint8_t>((f.keyframe ? 1 : 0) | (f.anomaly ? 2 : 0)));
      fb.put_f64(f.curvature_deg);
    }
    w.add_section(kFramesSection, fb.take());
    save_odometry(w, odometry_);
    if (prior_) prior_->save(w);
    localizer_->save(w);
    std::vector<sbow::ImageFeatures> kfs;
    for (int f : keyframes()) kfs.push_back(keyframe_features(f));
    sbow::save_keyframes(w, projection_, kfs);
    w.write(path);
  }

  /// Opens a map; keyframe features stay in the (memory-mapped) file until used.
  /// Query-time options (R, K, prior switches) are taken from `query_options` when given.
  static ChangeDetector load(const std::string& path, const std::optional<ChangeDetectorOptions>& query_options = {}) {
    auto reader = std::make_shared<MapFileReader>(path);
    ChangeDetector d(query_options.value_or(ChangeDetectorOptions{}));
    const auto mv = reader->view("meta");
    const Json meta = Json::parse(std::string(reinterpret_cast<const char*>(mv.data), mv.size), path + ": section 'meta'");
    try {
      const long long w = meta.at("image_width").as_int(), h = meta.at("image_height").as_int();
      CHANGEDET_CHECK(w >= 1 && h >= 1 && w <= kMaxImageSide && h <= kMaxImageSide,
                      "image size " << w << "x" << h << " outside 1.." << kMaxImageSide);
      d.image_size_ = cv::Size(static_cast<int>(w), static_cast<int>(h));
      if (!query_options) {
        const Json& p = meta.at("parameters");
        d.options_.localization.top_r = static_cast<int>(p.at("R").as_int());
        d.options_.scorer.k = static_cast<int>(p.at("K").as_int());
        d.options_.bits = static_cast<int>(p.at("B").as_int());
        d.options_.motion_prior.tm = p.at("Tm").as_number();
        d.options_.egomotion.curvature_threshold_deg = p.at("Tc").as_number();
        d.options_.egomotion.curvature_window = static_cast<int>(p.at("L").as_int());
        d.options_.egomotion.keyframe_step = static_cast<int>(p.at("keyframe_step").as_int());
        d.options_.scorer.skip_prior_on_anomaly_keyframes = p.at("skip_prior_on_anomaly_keyframes").as_bool();
      }
      d.options_.check();
    } catch (const std::invalid_argument& e) {
      throw IoError(path + ": section 'meta': " + e.what());
    }
    const auto fv = reader->view(kFramesSection);
    ByteReader fr(fv.data, fv.size, path + ": section '" + kFramesSection + "'");
    const std::size_t n = fr.get_count(4 + 8 + 8 + 1 + 96 + 1 + 8, "frames");
    for (std::size_t i = 0; i < n; ++i) {
      MapFrame f;
      f.index = fr.get_i32();
      f.timestamp = fr.get_f64();
      f.image_path = fr.get_string();
      const bool has_pose = fr.get_u8() != 0;
      std::array<double, 12> a{};
      for (double& v : a) v = fr.get_f64();
      if (has_pose) {
        for (double v : a) CHANGEDET_IO_CHECK(std::isfinite(v), fr.context() << ": non-finite pose of frame " << i);
        f.pose = Pose::from_row_major(a);
      }
      const std::uint8_t flags = fr.get_u8();
      f.keyframe = flags & 1;
      f.anomaly = flags & 2;
      f.curvature_deg = fr.get_f64();
      CHANGEDET_IO_CHECK(f.index == static_cast<int>(i), fr.context() << ": frame " << i << " has index " << f.index);
      d.frames_.push_back(std::move(f));
    }
    fr.expect_end();
    d.odometry_ = load_odometry(*reader);
    CHANGEDET_IO_CHECK(d.odometry_.size() == d.frames_.size(),
                       path << ": section 'egomotion.odometry' holds " << d.odometry_.size() << " frames, the map "
                            << d.frames_.size());
    if (reader->has_section(MotionVocabulary::kSection)) {
      d.prior_ = std::make_shared<MotionVocabulary>(MotionVocabulary::load(*reader));
      d.prior_given_ = true;
    }
    d.localizer_ = std::make_shared<BolcfLocalizer>(BolcfLocalizer::load(*reader));
    d.vocabulary_ = d.localizer_->index().vocabulary_ptr();
    for (int f : d.localizer_->index().frames())
      CHANGEDET_IO_CHECK(f >= 0 && static_cast<std::size_t>(f) < d.frames_.size(),
                         path << ": section 'bolcf.index' holds frame " << f << ", the map has " << d.frames_.size()
                              << " frames");
    d.store_ = std::make_shared<sbow::KeyframeStore>(*reader);
    d.projection_ = d.store_->projection();
    d.options_.bits = d.projection_.bits();
    d.options_.projection_seed = d.projection_.seed();
    d.extractor_ = std::make_shared<sbow::FeatureExtractor>(d.projection_, d.sbow_extractor_options());
    for (int k : d.keyframes())
      CHANGEDET_IO_CHECK(d.store_->has(k), path << ": keyframe " << k << " has no stored features");
    d.reader_ = std::move(reader);
    return d;
  }

 private:
  struct Timer {
    std::chrono::steady_clock::time_point t0 = std::chrono::steady_clock::now();
    double lap() {
      const auto now = std::chrono::steady_clock::now();
      const double ms = std::chrono::duration<double, std::milli>(now - t0).count();
      t0 = now;
      return ms;
    }
  };

  static void report(const Progress& p, const std::string& stage, std::size_t done, std::size_t total) {
    if (p) p(stage, done, total);
  }

  void require_map(const char* what) const {
    CHANGEDET_RUNTIME(localizer_ != nullptr, "ChangeDetector::" << what << ": no map (call build_map or load first)");
  }

  // Every query: check_image's limits, and at least kMinQuerySide pixels a side.
  static constexpr int kMinQuerySide = 16;
  void check_query_image(const cv::Mat& image) const { check_image(image, "query image", kMinQuerySide); }
  // The scorer compares query positions with the map's keyframe positions (the motion
  // prior's 4-D motions), so a query must have the map's image size.
  void check_query_size(const cv::Mat& image) const {
    CHANGEDET_CHECK(image_size_.empty() || image.size() == image_size_,
                    "query image " << image.cols << "x" << image.rows << " differs from the map's "
                                   << image_size_.width << "x" << image_size_.height
                                   << " images (resize it: the motion prior compares positions in map pixels)");
  }
  static void check_top_r(int top_r, const char* what) {
    CHANGEDET_CHECK(top_r >= 0, what << " must be >= 1, or 0 for the map's R; got " << top_r);
  }

  static bool allowed(int frame, const DetectOptions& o) {
    return !(o.exclude_frame >= 0 && o.exclusion > 0 && std::abs(frame - o.exclude_frame) <= o.exclusion);
  }

  // The sequence's camera, or the documented guess (fx = fy = focal_guess * width).
  CameraIntrinsics camera_for(const Sequence& sequence, const cv::Mat& image, bool* guessed) const {
    if (sequence.intrinsics() && sequence.intrinsics()->valid()) return *sequence.intrinsics();
    *guessed = true;
    const double f = options_.focal_guess * image.cols;
    return CameraIntrinsics(f, f, (image.cols - 1) / 2.0, (image.rows - 1) / 2.0, image.cols, image.rows);
  }

  // Appends frames [first, first + odo.size()) of `sequence` with their odometry as the
  // next map frames (indices continue from size()).
  void append_frames(const Sequence& sequence, std::size_t first, const std::vector<OdometryFrame>& odo,
                     MapBuildStats& st) {
    for (std::size_t k = 0; k < odo.size(); ++k) {
      const Frame& f = sequence.frame(first + k);
      MapFrame m;
      m.index = static_cast<int>(frames_.size());
      m.timestamp = f.timestamp;
      m.image_path = f.image_path;
      m.pose = f.pose;
      m.keyframe = odo[k].keyframe;
      m.anomaly = odo[k].anomaly;
      m.curvature_deg = odo[k].curvature_deg;
      OdometryFrame o = odo[k];
      o.index = m.index;
      odometry_.push_back(o);
      frames_.push_back(std::move(m));
      if (odo[k].keyframe) ++st.keyframes;
      if (odo[k].anomaly) ++st.anomaly_frames;
      if (odo[k].status != OdometryStatus::Ok && odo[k].status != OdometryStatus::FirstFrame) ++st.odometry_failures;
    }
  }

  sbow::ExtractorOptions sbow_extractor_options() const {
    sbow::ExtractorOptions e;
    e.detector = options_.detector;
    return e;
  }

  // Extracts keyframe features of frames [first, first+n) of `sequence`; map index = i + offset.
  void add_keyframe_features(const Sequence& sequence, std::size_t first, std::size_t n, const Progress& progress,
                             int offset = 0) {
    std::vector<std::size_t> todo;
    for (std::size_t i = first; i < first + n; ++i)
      if (frames_[i + offset].keyframe) todo.push_back(i);
    std::vector<sbow::ImageFeatures> out(todo.size());
    // Keyframes are independent: extract them in parallel.
    cv::parallel_for_(cv::Range(0, static_cast<int>(todo.size())), [&](const cv::Range& r) {
      for (int k = r.start; k < r.end; ++k) {
        const std::size_t i = todo[k];
        sbow::ImageFeatures f = extractor_->extract(sequence.load_image(i));
        f.frame = static_cast<int>(i) + offset;
        f.anomaly = frames_[i + offset].anomaly;
        out[k] = std::move(f);
      }
    });
    for (auto& f : out) keyframe_features_[f.frame] = std::move(f);
    report(progress, "keyframe features", todo.size(), todo.size());
  }

  // Before extending a loaded map, pull its keyframe features into memory (save writes all).
  void materialize_keyframes() {
    if (!store_) return;
    for (int k : keyframes())
      if (!keyframe_features_.count(k)) keyframe_features_[k] = store_->load(k);
  }

  ChangeDetectorOptions options_;
  cv::Size image_size_;
  std::vector<MapFrame> frames_;
  std::vector<OdometryFrame> odometry_;
  std::shared_ptr<const MotionVocabulary> prior_;
  bool prior_given_ = false;
  std::shared_ptr<const Vocabulary> vocabulary_;
  std::shared_ptr<BolcfLocalizer> localizer_;
  sbow::RandomProjection projection_;
  std::shared_ptr<sbow::FeatureExtractor> extractor_;
  std::map<int, sbow::ImageFeatures> keyframe_features_;
  std::shared_ptr<MapFileReader> reader_;
  std::shared_ptr<sbow::KeyframeStore> store_;
};

// ---- the paper's evaluation protocol ---------------------------------------------------

/// Per-stage timings ({stage: ms}) as a JSON object.
inline Json timings_json(const std::map<std::string, double>& ms) {
  Json j = Json::object();
  for (const auto& [k, v] : ms) j[k] = v;
  return j;
}

struct EvaluationOptions {
  double radius_m = 10;       ///< a retrieved frame within this distance of the query is correct
  int max_tasks = 0;          ///< 0 = all
  std::vector<int> sweep_r;   ///< also report IAIR for these R (references = first R retrieved)
  /// Also report IAIR with and without the motion prior for these B (16..256 bits), on the
  /// same tasks, localization results and references (K, R, Tm unchanged). The map keeps
  /// codes at its own B only (no float descriptors), so the references' SBoW features are
  /// re-extracted from the map's images once and every B projects the same SIFT descriptors
  /// (queries' too) with a Gaussian matrix drawn from the map's projection seed.
  std::vector<int> sweep_bits;
  /// Also report the motion-prior effect for these keyframe steps: each retrieved frame is
  /// replaced by its nearest frame whose index is a multiple of the step (outside the task's
  /// exclusion) instead of the map's keyframe. Frames that are not keyframes of the map get
  /// their SBoW features extracted from the map's images on demand (once, only those used).
  std::vector<int> sweep_keyframe_step;
  /// Where the map's frame images are for these two sweeps (anything Sequence::Open reads,
  /// holding the map's frames in order); "" = the dataset folder.
  std::string map_sequence;
  eval::RankOptions rank;
};

struct TaskOutcome {
  int query_frame = 0;
  std::string query;
  std::vector<int> retrieved;      ///< top-R frames
  std::vector<int> references;     ///< keyframes used
  double iair_with_prior = 0, iair_without_prior = 0;
  double top1_error_m = 0;
  bool top1_correct = false;
  std::size_t features = 0;
};

/// One row of EvaluationOptions::sweep_bits.
struct BitsSweepRow {
  int bits = 0;
  double iair = 0, iair_without_motion_prior = 0;
  eval::PriorEffect prior_effect;
};

/// One row of EvaluationOptions::sweep_keyframe_step.
struct KeyframeStepRow {
  int step = 0;
  eval::PriorEffect prior_effect;
  double iair = 0, iair_without_motion_prior = 0;
  double references_per_task = 0;  ///< mean distinct references after the replacement
};

struct EvaluationReport {
  int tasks = 0;
  int boxes = 0;
  int boxes_dropped = 0;          ///< boxes outside the image after clipping
  double iair = 0, iair_without_motion_prior = 0;
  eval::PriorEffect prior_effect;
  eval::LocalizationStats localization;
  std::map<std::string, double> ms_per_query;  ///< mean per stage
  std::vector<std::pair<int, double>> iair_vs_r;  ///< (R, IAIR with prior)
  std::vector<BitsSweepRow> iair_vs_bits;
  std::vector<KeyframeStepRow> prior_effect_vs_keyframe_step;
  std::size_t sweep_frames_extracted = 0;  ///< map frames whose SBoW features the sweeps extracted
  double sweep_ms = 0;                     ///< wall time of the B and keyframe-step sweeps
  std::vector<TaskOutcome> per_task;

  Json to_json() const {
    Json j = Json::object();
    j["tasks"] = tasks;
    j["boxes"] = boxes;
    j["boxes_dropped"] = boxes_dropped;
    j["iair"] = iair;
    j["iair_without_motion_prior"] = iair_without_motion_prior;
    j["motion_prior_better_share"] = prior_effect.better_share;
    Json pe = Json::object();
    pe["better"] = prior_effect.better;
    pe["worse"] = prior_effect.worse;
    pe["equal"] = prior_effect.equal;
    j["motion_prior_effect"] = pe;
    Json loc = Json::object();
    loc["top1"] = localization.top1;
    loc["top2"] = localization.top2;
    loc["top5"] = localization.top5;
    loc["top10"] = localization.top10;
    loc["median_top1_error_m"] = localization.median_top1_error_m;
    j["localization"] = loc;
    j["ms_per_query"] = timings_json(ms_per_query);
    Json sweep = Json::array();
    for (const auto& [r, v] : iair_vs_r) {
      Json o = Json::object();
      o["R"] = r;
      o["iair"] = v;
      sweep.push_back(o);
    }
    j["iair_vs_r"] = sweep;
    Json bits = Json::array();
    for (const auto& row : iair_vs_bits) {
      Json o = Json::object();
      o["B"] = row.bits;
      o["iair"] = row.iair;
      o["iair_without_motion_prior"] = row.iair_without_motion_prior;
      o["motion_prior_better_share"] = row.prior_effect.better_share;
      bits.push_back(o);
    }
    j["iair_vs_bits"] = bits;
    Json steps = Json::array();
    for (const auto& row : prior_effect_vs_keyframe_step) {
      Json o = Json::object();
      o["step"] = row.step;
      o["better_share"] = row.prior_effect.better_share;
      o["better"] = row.prior_effect.better;
      o["worse"] = row.prior_effect.worse;
      o["equal"] = row.prior_effect.equal;
      o["iair"] = row.iair;
      o["iair_without_motion_prior"] = row.iair_without_motion_prior;
      o["references_per_task"] = row.references_per_task;
      steps.push_back(o);
    }
    j["prior_effect_vs_keyframe_step"] = steps;
    Json sw = Json::object();
    sw["frames_extracted"] = sweep_frames_extracted;
    sw["ms"] = sweep_ms;
    j["sweep_features"] = sw;
    Json pt = Json::array();
    for (const auto& t : per_task) {
      Json o = Json::object();
      o["query"] = t.query;
      o["query_frame"] = t.query_frame;
      o["retrieved"] = t.retrieved;
      o["references"] = t.references;
      o["iair"] = t.iair_with_prior;
      o["iair_without_motion_prior"] = t.iair_without_prior;
      o["top1_correct"] = t.top1_correct;
      o["top1_error_m"] = t.top1_error_m;
      o["features"] = t.features;
      pt.push_back(o);
    }
    j["per_task"] = pt;
    return j;
  }
};

namespace eval_detail {

// Runs fn(i) for i in [0, n) with cv::parallel_for_; the first exception is rethrown.
template <class Fn>
void parallel_for_each_index(std::size_t n, Fn&& fn) {
  std::mutex mutex;
  std::exception_ptr error;
  cv::parallel_for_(cv::Range(0, static_cast<int>(n)), [&](const cv::Range& range) {
    for (int i = range.start; i < range.end; ++i) {
      try {
        fn(static_cast<std::size_t>(i));
      } catch (...) {
        std::lock_guard<std::mutex> lock(mutex);
        if (!error) error = std::current_exception();
      }
    }
  });
  if (error) std::rethrow_exception(error);
}

inline std::vector<eval::ScoredFeature> to_scored(const std::vector<sbow::FeatureScore>& s) {
  std::vector<eval::ScoredFeature> out;
  out.reserve(s.size());
  for (const auto& f : s) out.push_back({f.x, f.y, f.likelihood});
  return out;
}

}  // namespace eval_detail

/// Runs every task of `tasks` against a built map whose frames are the dataset's
/// map sequence: each query is localized with the task's exclusion (no map rebuild:
/// the index is masked), scored with and without the motion prior, and ranked by the
/// merged protocol of SPEC.md. Query paths are relative to `dataset_dir`.
inline EvaluationReport evaluate_tasks(const ChangeDetector& detector, const eval::TaskSet& tasks,
                                       const std::string& dataset_dir, const EvaluationOptions& options = {},
                                       const ChangeDetector::Progress& progress = nullptr) {
  CHANGEDET_CHECK(detector.has_map(), "evaluate_tasks: the detector has no map");
  CHANGEDET_CHECK(options.radius_m > 0, "evaluate_tasks: radius must be > 0, got " << options.radius_m);
  for (int b : options.sweep_bits)
    CHANGEDET_CHECK(b >= 16 && b <= 256, "evaluate_tasks: sweep B must be in [16, 256], got " << b);
  for (int s : options.sweep_keyframe_step)
    CHANGEDET_CHECK(s >= 1, "evaluate_tasks: sweep keyframe step must be >= 1, got " << s);
  EvaluationReport rep;
  std::size_t n = tasks.tasks.size();
  if (options.max_tasks > 0) n = std::min<std::size_t>(n, static_cast<std::size_t>(options.max_tasks));
  for (std::size_t t = 0; t < n; ++t)
    CHANGEDET_CHECK(static_cast<std::size_t>(tasks.tasks[t].query_frame) < detector.size(),
                    "evaluate_tasks: task " << t << " has query_frame " << tasks.tasks[t].query_frame << ", beyond the map's "
                                            << detector.size() << " frames (tasks of another dataset?)");
  std::vector<std::optional<Pose>> map_poses;
  for (const auto& f : detector.frames()) map_poses.push_back(f.pose);

  const bool sweep_b = !options.sweep_bits.empty();
  const bool sweep_step = !options.sweep_keyframe_step.empty();
  std::vector<sbow::RandomProjection> projections;
  for (int b : options.sweep_bits) projections.emplace_back(b, detector.projection().seed());

  std::vector<std::vector<eval::ScoredFeature>> with(n), without(n);
  std::vector<std::vector<Box>> boxes(n);
  std::vector<std::vector<int>> ranked(n);
  std::vector<std::vector<QueryResult>> tops(n);
  std::vector<TaskOutcome> outcomes(n);
  std::vector<std::map<std::string, double>> ms(n);
  std::vector<std::vector<std::vector<eval::ScoredFeature>>> by_r(options.sweep_r.size(), std::vector<std::vector<eval::ScoredFeature>>(n));
  // Kept for the B and keyframe-step sweeps: each query's features and its codes per B.
  std::vector<sbow::ImageFeatures> queries(sweep_b || sweep_step ? n : 0);
  std::vector<std::vector<sbow::BinaryCodes>> query_codes(sweep_b ? n : 0);
  std::vector<int> dropped(n, 0);
  const int top_r = detector.options().localization.top_r;
  int max_r = top_r;
  for (int r : options.sweep_r) {
    CHANGEDET_CHECK(r >= 1, "evaluate_tasks: sweep R must be >= 1, got " << r);
    max_r = std::max(max_r, r);
  }
  const auto detect_options = [&](const eval::Task& task) {
    DetectOptions d;
    d.exclude_frame = tasks.exclusion > 0 ? task.query_frame : -1;
    d.exclusion = tasks.exclusion;
    d.top_r = max_r;
    return d;
  };
  std::atomic<std::size_t> done{0};
  std::mutex progress_mutex;
  eval_detail::parallel_for_each_index(n, [&](std::size_t ti) {
    const eval::Task& task = tasks.tasks[ti];
    const std::string qpath = dataset_dir + "/" + task.query;
    cv::Mat img;
    try {
      img = read_image_file(qpath, cv::IMREAD_COLOR);
    } catch (const IoError& e) {
      throw IoError(std::string(e.what()) + " (the query image of task " + std::to_string(ti) + ")");
    }
    boxes[ti] = task.changes;
    dropped[ti] = eval::clip_boxes(boxes[ti], img.cols, img.rows);
    const DetectOptions d = detect_options(task);
    auto t0 = std::chrono::steady_clock::now();
    const auto loc = detector.localize(img, max_r, d);
    auto t1 = std::chrono::steady_clock::now();
    cv::Mat sift;
    sbow::ImageFeatures q = detector.extract_query(img, sweep_b ? &sift : nullptr);
    auto t2 = std::chrono::steady_clock::now();
    std::vector<QueryResult> top(loc.begin(), loc.begin() + std::min<std::size_t>(loc.size(), top_r));
    const std::vector<int> refs = detector.references_for(top, d);
    // Each reference keyframe is read once for all the ways this query is scored.
    std::map<int, sbow::ImageFeatures> cache;
    const auto loaded = [&](const std::vector<int>& frames) {
      std::vector<const sbow::ImageFeatures*> out;
      for (int f : frames) {
        auto it = cache.find(f);
        if (it == cache.end()) it = cache.emplace(f, detector.keyframe_features(f)).first;
        out.push_back(&it->second);
      }
      return out;
    };
    const auto ref_features = loaded(refs);
    const auto s_with = detector.score_loaded(q, ref_features, true);
    auto t3 = std::chrono::steady_clock::now();
    const auto s_without = detector.score_loaded(q, ref_features, false);
    with[ti] = eval_detail::to_scored(s_with);
    without[ti] = eval_detail::to_scored(s_without);
    for (std::size_t k = 0; k < options.sweep_r.size(); ++k) {
      std::vector<QueryResult> sub(loc.begin(), loc.begin() + std::min<std::size_t>(loc.size(), options.sweep_r[k]));
      by_r[k][ti] = eval_detail::to_scored(detector.score_loaded(q, loaded(detector.references_for(sub, d)), true));
    }
    for (const auto& l : top) ranked[ti].push_back(l.frame);
    TaskOutcome& o = outcomes[ti];
    o.query = task.query;
    o.query_frame = task.query_frame;
    o.retrieved = ranked[ti];
    o.references = refs;
    o.features = q.size();
    ms[ti]["localize"] = std::chrono::duration<double, std::milli>(t1 - t0).count();
    ms[ti]["extract"] = std::chrono::duration<double, std::milli>(t2 - t1).count();
    ms[ti]["score"] = std::chrono::duration<double, std::milli>(t3 - t2).count();
    tops[ti] = std::move(top);
    if (sweep_b)
      for (const auto& p : projections) query_codes[ti].push_back(sift.empty() ? sbow::BinaryCodes(p.bits(), 0) : p.project(sift));
    if (sweep_b || sweep_step) queries[ti] = std::move(q);
    const std::size_t k = ++done;
    if (progress) {
      std::lock_guard<std::mutex> lock(progress_mutex);
      progress("evaluate", k, n);
    }
  });

  const auto merged = eval::merged_rank_iair(with, boxes, options.rank);
  const auto merged_without = eval::merged_rank_iair(without, boxes, options.rank);
  rep.tasks = static_cast<int>(n);
  rep.boxes = merged.boxes;
  for (int d : dropped) rep.boxes_dropped += d;
  rep.iair = merged.iair;
  rep.iair_without_motion_prior = merged_without.iair;
  rep.prior_effect = eval::prior_effect(with, without, boxes);
  for (std::size_t k = 0; k < options.sweep_r.size(); ++k)
    rep.iair_vs_r.emplace_back(options.sweep_r[k], eval::merged_rank_iair(by_r[k], boxes, options.rank).iair);

  // ---- sweeps over B and over the keyframe step (same tasks, same localization) ----
  if (sweep_b || sweep_step) {
    const auto ts = std::chrono::steady_clock::now();
    const std::vector<MapFrame>& frames = detector.frames();
    // References per keyframe step: the retrieved frames' nearest multiples of the step.
    const std::vector<int>& steps = options.sweep_keyframe_step;
    std::vector<std::vector<std::vector<int>>> step_refs(steps.size(), std::vector<std::vector<int>>(n));
    for (std::size_t s = 0; s < steps.size(); ++s) {
      for (std::size_t t = 0; t < n; ++t) {
        const DetectOptions d = detect_options(tasks.tasks[t]);
        std::vector<int> candidates;
        for (int f = 0; f < static_cast<int>(frames.size()); f += steps[s])
          if (ChangeDetector::allowed_frame(f, d)) candidates.push_back(f);
        step_refs[s][t] = ChangeDetector::nearest_keyframes(tops[t], candidates);
      }
    }
    // Frames to extract from the images: every reference of the B sweep (codes at every B
    // come from the same SIFT descriptors), and the step sweep's non-keyframes.
    std::set<int> need_b, need_map_b, stored;
    if (sweep_b)
      for (const auto& o : outcomes) need_b.insert(o.references.begin(), o.references.end());
    for (const auto& per_task : step_refs)
      for (const auto& refs : per_task)
        for (int f : refs) (frames[f].keyframe ? stored : need_map_b).insert(f);
    std::set<int> need(need_b);
    need.insert(need_map_b.begin(), need_map_b.end());
    struct Extracted {
      sbow::ImageFeatures features;       // at the map's B
      std::vector<sbow::BinaryCodes> codes;  // per swept B (when used by the B sweep)
    };
    const std::vector<int> todo(need.begin(), need.end());
    std::vector<Extracted> extracted(todo.size());
    if (!todo.empty()) {
      const std::string seq_path = options.map_sequence.empty() ? dataset_dir : options.map_sequence;
      const auto seq = Sequence::Open(seq_path);
      CHANGEDET_RUNTIME(seq->size() == frames.size(),
                        "evaluate_tasks: the B / keyframe-step sweeps read the map's images from "
                            << seq_path << ", which holds " << seq->size() << " frames; the map has "
                            << frames.size());
      std::atomic<std::size_t> extracted_count{0};
      const auto extract_one = [&](std::size_t i) {
        const int f = todo[i];
        const cv::Mat img = seq->load_image(static_cast<std::size_t>(f));
        CHANGEDET_RUNTIME(img.size() == detector.image_size(),
                          seq->frame(f).image_path << ": frame " << f << " is " << img.cols << "x" << img.rows
                                                   << ", the map's frames are " << detector.image_size().width
                                                   << "x" << detector.image_size().height);
        cv::Mat sift;
        Extracted& e = extracted[i];
        e.features = detector.extract_query(img, need_b.count(f) ? &sift : nullptr);
        e.features.frame = f;
        e.features.anomaly = frames[f].anomaly;
        if (need_b.count(f))
          for (const auto& p : projections) e.codes.push_back(sift.empty() ? sbow::BinaryCodes(p.bits(), 0) : p.project(sift));
        const std::size_t k = ++extracted_count;
        if (progress) {
          std::lock_guard<std::mutex> lock(progress_mutex);
          progress("sweep features", k, todo.size());
        }
      };
      if (seq->kind() == "video") {
        for (std::size_t i = 0; i < todo.size(); ++i) extract_one(i);
      } else {
        eval_detail::parallel_for_each_index(todo.size(), extract_one);
      }
    }
    std::map<int, const Extracted*> by_frame;
    for (std::size_t i = 0; i < todo.size(); ++i) by_frame[todo[i]] = &extracted[i];

    // Scores every task with and without the prior against the given features.
    using FeatureSet = std::map<int, sbow::ImageFeatures>;
    const auto score_all = [&](const std::function<const sbow::ImageFeatures&(std::size_t)>& query_of,
                               const std::function<const sbow::ImageFeatures*(int)>& ref_of,
                               const std::function<const std::vector<int>&(std::size_t)>& refs_of) {
      std::vector<std::vector<eval::ScoredFeature>> w(n), wo(n);
      eval_detail::parallel_for_each_index(n, [&](std::size_t t) {
        std::vector<const sbow::ImageFeatures*> refs;
        for (int f : refs_of(t)) refs.push_back(ref_of(f));
        w[t] = eval_detail::to_scored(detector.score_loaded(query_of(t), refs, true));
        wo[t] = eval_detail::to_scored(detector.score_loaded(query_of(t), refs, false));
      });
      return std::make_pair(std::move(w), std::move(wo));
    };

    for (std::size_t k = 0; k < projections.size(); ++k) {
      FeatureSet refs_b;
      for (int f : need_b) {
        const Extracted& e = *by_frame.at(f);
        sbow::ImageFeatures x;
        x.frame = f;
        x.anomaly = e.features.anomaly;
        x.image_width = e.features.image_width;
        x.image_height = e.features.image_height;
        x.keypoints = e.features.keypoints;
        x.codes = e.codes[k];
        refs_b.emplace(f, std::move(x));
      }
      std::vector<sbow::ImageFeatures> q_b(n);
      for (std::size_t t = 0; t < n; ++t) {
        q_b[t].image_width = queries[t].image_width;
        q_b[t].image_height = queries[t].image_height;
        q_b[t].keypoints = queries[t].keypoints;
        q_b[t].codes = query_codes[t][k];
      }
      const auto [w, wo] = score_all([&](std::size_t t) -> const sbow::ImageFeatures& { return q_b[t]; },
                                     [&](int f) { return &refs_b.at(f); },
                                     [&](std::size_t t) -> const std::vector<int>& { return outcomes[t].references; });
      BitsSweepRow row;
      row.bits = projections[k].bits();
      row.iair = eval::merged_rank_iair(w, boxes, options.rank).iair;
      row.iair_without_motion_prior = eval::merged_rank_iair(wo, boxes, options.rank).iair;
      row.prior_effect = eval::prior_effect(w, wo, boxes);
      rep.iair_vs_bits.push_back(row);
    }

    if (sweep_step) {
      FeatureSet stored_features;  // keyframes of the map: their stored features
      for (int f : stored) stored_features.emplace(f, detector.keyframe_features(f));
      const auto ref_of = [&](int f) -> const sbow::ImageFeatures* {
        const auto it = stored_features.find(f);
        return it != stored_features.end() ? &it->second : &by_frame.at(f)->features;
      };
      for (std::size_t s = 0; s < steps.size(); ++s) {
        const auto [w, wo] = score_all([&](std::size_t t) -> const sbow::ImageFeatures& { return queries[t]; }, ref_of,
                                       [&](std::size_t t) -> const std::vector<int>& { return step_refs[s][t]; });
        KeyframeStepRow row;
        row.step = steps[s];
        row.iair = eval::merged_rank_iair(w, boxes, options.rank).iair;
        row.iair_without_motion_prior = eval::merged_rank_iair(wo, boxes, options.rank).iair;
        row.prior_effect = eval::prior_effect(w, wo, boxes);
        for (const auto& refs : step_refs[s]) row.references_per_task += double(refs.size()) / std::max<std::size_t>(1, n);
        rep.prior_effect_vs_keyframe_step.push_back(row);
      }
    }
    rep.sweep_frames_extracted = todo.size();
    rep.sweep_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - ts).count();
  }

  const int exclusion = tasks.exclusion;
  rep.localization = eval::localization_stats(
      ranked,
      [&](std::size_t t, int f) { return eval::is_correct_localization(tasks.tasks[t], f, map_poses, exclusion, options.radius_m); },
      [&](std::size_t t, int f) { return eval::localization_error_m(tasks.tasks[t], f, map_poses); });
  for (std::size_t t = 0; t < n; ++t) {
    outcomes[t].iair_with_prior = eval::task_iair(with[t], boxes[t], options.rank);
    outcomes[t].iair_without_prior = eval::task_iair(without[t], boxes[t], options.rank);
    outcomes[t].top1_error_m = rep.localization.top1_error_m[t];
    outcomes[t].top1_correct =
        !ranked[t].empty() && eval::is_correct_localization(tasks.tasks[t], ranked[t][0], map_poses, exclusion, options.radius_m);
    for (const auto& [k, v] : ms[t]) rep.ms_per_query[k] += v / std::max<std::size_t>(1, n);
  }
  rep.per_task = std::move(outcomes);
  return rep;
}

}  // namespace changedet
