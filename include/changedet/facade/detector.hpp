// ChangeDetector: the map and its queries; part of the changedet facade (changedet/changedet.hpp includes every part).
#pragma once

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <future>
#include <mutex>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <thread>
#include <tuple>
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
#include "changedet/image_difference.hpp"
#include "changedet/motion_prior.hpp"
#include "changedet/sbow.hpp"
#include "changedet/facade/background.hpp"
#include "changedet/facade/options.hpp"

namespace changedet {


namespace facade_detail {
/// Counts the detects in flight in this process while it lives: a detect alone() may spread
/// its stages over the cores; with others in flight the cores are busy already.
class InFlightQuery {
 public:
  InFlightQuery() : before_(count().fetch_add(1)) {}
  ~InFlightQuery() { count().fetch_sub(1); }
  InFlightQuery(const InFlightQuery&) = delete;
  InFlightQuery& operator=(const InFlightQuery&) = delete;
  bool alone() const { return before_ == 0; }

 private:
  static std::atomic<int>& count() {
    static std::atomic<int> n{0};
    return n;
  }
  int before_;
};
}  // namespace facade_detail

namespace facade_detail {
/// Runs `work` on a new thread inside a one-stripe cv::parallel_for_, and returns once it has
/// started there. OpenCV runs every parallel_for_ of the process that starts while another is
/// running serially in its caller: so `work` and whatever the calling thread does meanwhile
/// take one core each. (Two threads calling OpenCV's pool at once measured 1.4-4.6x slower
/// per stage than one after another: its workers wait actively for work.) The future
/// holds work's exception.
inline std::future<void> start_single_threaded(std::function<void()> work) {
  auto started = std::make_shared<std::promise<void>>();
  std::future<void> running = started->get_future();
  std::future<void> done = std::async(std::launch::async, [work = std::move(work), started] {
    bool signalled = false;
    try {
      cv::parallel_for_(cv::Range(0, 1), [&](const cv::Range&) {
        started->set_value();
        signalled = true;
        work();
      });
    } catch (...) {
      if (!signalled) started->set_value();
      throw;
    }
  });
  running.wait();
  return done;
}
}  // namespace facade_detail

/// Milliseconds per stage: lap() returns the time since the last lap (or construction).
struct StageTimer {
  std::chrono::steady_clock::time_point t0 = std::chrono::steady_clock::now();
  double lap() {
    const auto now = std::chrono::steady_clock::now();
    const double ms = std::chrono::duration<double, std::milli>(now - t0).count();
    t0 = now;
    return ms;
  }
};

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
  /// The map is one static viewpoint and holds its background model (options.background).
  bool background_model = false;
  /// Scores of the map's own keyframes against their neighbours that calibrate the default
  /// scorer (0: no calibration, see ChangeDetectorOptions::calibration_keyframes).
  std::size_t calibration_samples = 0;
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
  bool use_motion_prior = true;  ///< for the paper scorer
  std::optional<Scorer> scorer;  ///< unset = options().scorer_kind
};

struct DetectionResult {
  std::vector<sbow::FeatureScore> features;   ///< every query feature with its likelihood
  std::vector<QueryResult> localization;      ///< top-R map frames with NBNN distances
  std::vector<int> references;                ///< keyframes used as references
  std::map<std::string, double> ms;           ///< localize, extract, score, total; register (the references registered beside the extraction, concurrent_stages)
  sbow::ScoreStats score_stats;               ///< the paper scorer's counts (when it ran)
  sbow::VerifiedScoreStats verified_stats;    ///< the verified scorer's counts (when it ran)
  /// Change regions grouped from the scored features, best first (query pixels).
  std::vector<sbow::ChangeRegion> regions;
  Scorer scorer = Scorer::Verified;           ///< which scorer made `features`
  cv::Size image_size;                        ///< the query's own size (positions are in it)
  /// Per feature (as `features`): the share of the map's static features scoring at least as
  /// high (sbow::ScoreCalibration): a false-alarm rate, the same meaning on every query.
  /// Empty when the map has no calibration or the scorer is not the default.
  std::vector<float> false_alarm;
  /// Verified scorer on a moving camera: reference images registered onto the query for its
  /// image evidence (0: none could be read from the map's frame paths, or it is off).
  int registered_references = 0;
  /// Their registration residual: the median normalised difference between query and
  /// registered references (-1: none registered). Above
  /// ChangeDetectorOptions::registered.max_residual the image evidence is not used.
  double registration_residual = -1;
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
  /// progress(stage, done, total) is called after every frame of "odometry", every round of
  /// "motion prior", after every frame of "vocabulary features" and node split of "vocabulary" (when
  /// the vocabulary is trained on the map), after every frame of "localization index" and
  /// "keyframe features" (all but odometry from worker threads, one call at a time); an
  /// exception it throws stops the build (the detector is then left with no map) and is
  /// rethrown.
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
    background_.reset();
    calibration_.reset();
    stale_calibration_revision_ = 0;
    reader_.reset();
    // A build that throws (bad input, or a progress callback cancelling it) leaves no map.
    localizer_.reset();
    struct NoMapOnThrow {
      ChangeDetector* d;
      bool done = false;
      ~NoMapOnThrow() {
        if (!done) d->localizer_.reset();
      }
    } no_map_on_throw{this};

    // Stage 3 (BoLCF) reads every image itself and needs nothing of stages 1-2: with
    // concurrent_stages it runs on a second thread beside them (not on a video, whose frames
    // are read in order). Its reports are queued and given to the callback by this thread:
    // after stages 1-2, and then while it waits for stage 3. So the callback sees the stages
    // one after another as before, always on the calling thread (where Python sees Ctrl-C),
    // never on two threads at once; a stage that fails stops the other at its next report.
    const bool concurrent = options_.concurrent_stages && std::thread::hardware_concurrency() >= 2 &&
                            sequence.kind() != "video";
    struct OtherStageFailed {};
    std::atomic<bool> stage_failed{false};
    std::mutex queued_mutex;
    std::vector<std::tuple<std::string, std::size_t, std::size_t>> queued_reports;
    const Progress main_progress = !concurrent ? progress : Progress([&](const std::string& stage, std::size_t done, std::size_t n) {
      if (stage_failed) throw OtherStageFailed{};
      report(progress, stage, done, n);
    });
    const Progress bolcf_progress = !concurrent ? progress : Progress([&](const std::string& stage, std::size_t done, std::size_t n) {
      if (stage_failed) throw OtherStageFailed{};
      if (!progress) return;
      std::lock_guard<std::mutex> lock(queued_mutex);
      queued_reports.emplace_back(stage, done, n);
    });
    const auto give_queued_reports = [&] {
      std::vector<std::tuple<std::string, std::size_t, std::size_t>> reports;
      {
        std::lock_guard<std::mutex> lock(queued_mutex);
        reports.swap(queued_reports);
      }
      for (const auto& [stage, done, n] : reports) report(progress, stage, done, n);
    };
    BolcfBuildStats bstats;
    std::shared_ptr<BolcfLocalizer> localizer;
    double bolcf_ms = 0;
    const auto build_bolcf = [&] {
      Timer tb;
      try {
        localizer = std::make_shared<BolcfLocalizer>(
            BolcfLocalizer::build(sequence, options_.bolcf, vocabulary_, &bstats, bolcf_progress));
      } catch (...) {
        stage_failed = true;
        throw;
      }
      bolcf_ms = tb.lap();
    };
    std::future<void> bolcf_built;
    if (concurrent) bolcf_built = facade_detail::start_single_threaded(build_bolcf);
    Timer t;
    try {
      // 1. Ego-motion.
      report(main_progress, "odometry", 0, sequence.size());
      const cv::Mat first = sequence.load_image(0, cv::IMREAD_GRAYSCALE);
      image_size_ = first.size();
      VisualOdometry vo(camera_for(sequence, first, &st.intrinsics_guessed), options_.egomotion);
      const std::vector<OdometryFrame> odo = vo.run(
          sequence, 0, 0, [&](std::size_t done, std::size_t n) { report(main_progress, "odometry", done, n); });
      st.ms["odometry"] = t.lap();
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
          prior_ = std::make_shared<MotionVocabulary>(learner.learn(
              [&](std::size_t done, std::size_t n) { report(main_progress, "motion prior", done, n); }));
        } else {
          prior_.reset();
        }
        st.motion_prior = learner.stats();
        st.ms["motion_prior"] = t.lap();
      }
      if (concurrent) {
        while (bolcf_built.wait_for(std::chrono::milliseconds(20)) != std::future_status::ready) give_queued_reports();
        give_queued_reports();
      }
    } catch (const OtherStageFailed&) {
      bolcf_built.get();  // rethrows the BoLCF stage's exception
      throw;
    } catch (...) {
      stage_failed = true;
      if (bolcf_built.valid()) bolcf_built.wait();
      throw;
    }
    st.motion_words = prior_ ? prior_->size() : 0;

    // 3. BoLCF vocabulary and index.
    if (concurrent) bolcf_built.get();
    else build_bolcf();
    localizer_ = std::move(localizer);
    vocabulary_ = localizer_->index().vocabulary_ptr();
    st.vocabulary_words = bstats.words;
    st.vocabulary_trained_on_map = bstats.trained_on_map;
    st.ms["bolcf"] = bolcf_ms;
    t.lap();

    // 4. SBoW features of keyframes.
    projection_ = sbow::RandomProjection(options_.bits, options_.projection_seed);
    extractor_ = std::make_shared<sbow::FeatureExtractor>(projection_, sbow_extractor_options());
    add_keyframe_features(sequence, 0, sequence.size(), progress);
    st.ms["sbow"] = t.lap();
    // 5. A static camera's background model (nothing for a moving one).
    background_.reset();
    if (auto model = facade_detail::background_of(sequence, options_.background))
      background_ = std::make_shared<const imgdiff::BackgroundModel>(std::move(*model));
    st.background_model = background_ != nullptr;
    st.ms["background"] = t.lap();
    // 6. What the default scorer's scores mean on this map: its keyframes scored against their
    // neighbouring keyframes, nearly all static (ScoreCalibration).
    calibration_ = calibrate(sequence, progress);
    st.calibration_samples = calibration_ ? calibration_->samples() : 0;
    st.ms["calibration"] = t.lap();
    std::size_t kf_features = 0;
    for (const auto& [frame, f] : keyframe_features_) kf_features += f.size();
    CHANGEDET_RUNTIME(kf_features > 0, sequence.path() << ": no features in any of the " << keyframe_features_.size()
                                                       << " keyframes (blank, black or saturated images?): "
                                                          "such a map cannot explain anything");

    st.frames = frames_.size();
    st.ms["total"] = total.lap();
    no_map_on_throw.done = true;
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
    const std::vector<OdometryFrame> odo =
        vo.run(sequence, first, n, [&](std::size_t done, std::size_t total) { report(progress, "odometry", done, total); });
    const int base = static_cast<int>(frames_.size());
    append_frames(sequence, first, odo, st);
    st.ms["odometry"] = t.lap();
    for (std::size_t k = 0; k < n; ++k) {
      report(progress, "localization index", k, n);
      localizer_->add_image(base + static_cast<int>(k),
                            sequence.load_image(first + k, localizer_->extractor().decode_flags()));
    }
    st.ms["bolcf"] = t.lap();
    add_keyframe_features(sequence, first, n, progress, base - static_cast<int>(first));
    st.ms["sbow"] = t.lap();
    // New frames of another viewpoint end the map's being one static viewpoint.
    if (background_ &&
        !background_->matches(facade_detail::evenly_spaced_frames(sequence, first, n, 10),
                              options_.background.max_typical_difference))
      background_.reset();
    st.background_model = background_ != nullptr;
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
  /// The static camera's background model, when the map is one static viewpoint (else null).
  std::shared_ptr<const imgdiff::BackgroundModel> background_model() const { return background_; }
  /// The default scorer's revision: what a map's calibration must have been made by.
  /// 1: the verified scorer of changedet 0.1's first maps; 2: chance-corrected costs and a
  /// moving camera's registered reference images (docs/scoring.md).
  static constexpr std::uint32_t kVerifiedScorerRevision = 2;
  /// The revision of a calibration load() left out because another revision of the default
  /// scorer made it (0: none was left out).
  int stale_calibration_revision() const { return stale_calibration_revision_; }
  /// The default scorer's calibration on this map (null for maps built without one, or with a
  /// stale one: stale_calibration_revision).
  std::shared_ptr<const sbow::ScoreCalibration> calibration() const { return calibration_; }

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

  /// Localizes, predicts from the top-R references' keyframes, scores every feature of the
  /// query with the chosen scorer and groups them into change regions. A query of another
  /// size than the map's images is resized to it internally; every position, scale and box
  /// of the result is in the query's own pixels. Thread-safe.
  DetectionResult detect(const cv::Mat& image, const DetectOptions& options = {}) const {
    require_map("detect");
    check_query_image(image);
    check_top_r(options.top_r, "DetectOptions.top_r");
    const cv::Mat work = to_map_size(image);
    std::vector<QueryResult> localization;
    double localize_ms = 0;
    const auto run_localize = [&] {
      Timer t;
      localization = localize(work, 0, options);
      localize_ms = t.lap();
    };
    DetectionResult r;
    facade_detail::InFlightQuery in_flight;
    if (options_.concurrent_stages && in_flight.alone() && std::thread::hardware_concurrency() >= 2) {
      // BoLCF localization and the SBoW extraction need only the image: one on a second
      // thread while this one extracts, each on one core. A moving camera's references are
      // known once localized and their registration needs no query features, so the second
      // thread registers them too (extraction is the longer stage, most at 1024 px).
      const bool register_early = options.scorer.value_or(options_.scorer_kind) == Scorer::Verified && !background_ &&
                                  options_.registered.enabled;
      const auto start = std::chrono::steady_clock::now();
      std::vector<int> references;
      std::promise<std::shared_ptr<imgdiff::RegistrationJob>> job_promise;
      std::future<std::shared_ptr<imgdiff::RegistrationJob>> job_future = job_promise.get_future();
      std::vector<cv::Mat> reference_grey;
      bool early_tried = false;  // the references were read (none may have been readable)
      // Made by whichever thread registers the last reference (RegistrationJob::work says
      // which; the other may have nothing left to do then): the evidence, its gate, its
      // blobs and their peak points. Read by this thread after joining the other.
      std::optional<EarlyEvidence> made;
      const auto make_evidence = [&](const imgdiff::RegistrationJob& j) {
        EarlyEvidence e;
        double residual = 0;
        cv::Mat map = j.evidence(&residual);
        e.evidence = gated_evidence(std::move(map), residual, j.references(), &e.registration);
        if (e.evidence) e.blobs.emplace(evidence_blobs(*e.evidence, work.size()));
        made = std::move(e);
      };
      std::future<void> localized = facade_detail::start_single_threaded([&] {
        bool published = false;
        try {
          run_localize();
          references = references_for(localization, options);
          std::shared_ptr<imgdiff::RegistrationJob> job;
          if (register_early && !references.empty()) {
            reference_grey = reference_images(references);
            if (!reference_grey.empty())
              job = std::make_shared<imgdiff::RegistrationJob>(work, reference_grey, options_.registered);
            early_tried = true;
          }
          job_promise.set_value(job);
          published = true;
          if (job && job->work()) make_evidence(*job);
        } catch (...) {
          if (!published) job_promise.set_value(nullptr);
          throw;
        }
      });
      Timer t;
      std::optional<sbow::ImageFeatures> query;
      try {
        query = extractor_->extract(work);
      } catch (...) {
        localized.wait();
        throw;
      }
      const double extract_ms = t.lap();
      // Then, while the other thread still has at least two references to register (it
      // cannot be done before): the verified scorer's geometry and probe points, which need
      // no image evidence (the references were published with the job); the evidence's blob
      // peaks are described and everything is scored after it. Then (or else at once) this
      // thread registers what the other has not taken yet. With less left to register, the
      // registration is what the scoring waits for and the scorer runs after it as a whole
      // (on both cores, not one: OpenCV runs one parallel loop at a time). The preparation
      // grows with the query's pixels, a registration does not (it works at working_width):
      // at most twice that wide it is shorter than two registrations (640 px: 11.9 ms against
      // ~8 ms a reference; 1024 px: 28 ms against ~9), wider it is not prepared early.
      const std::shared_ptr<imgdiff::RegistrationJob> job = job_future.get();
      const bool prepare_pays = work.cols <= 2 * options_.registered.working_width;
      std::vector<sbow::ImageFeatures> plan_references;
      std::optional<sbow::VerifiedPlan> plan;
      double prepare_ms = 0;
      try {
        if (job && prepare_pays && job->untaken() >= 2) {
          Timer tp;
          for (int f : references) plan_references.push_back(keyframe_features(f));
          std::vector<const sbow::ImageFeatures*> refs;
          for (const auto& l : plan_references) refs.push_back(&l);
          plan.emplace(sbow::prepare_verified(work, *query, refs, *extractor_, options_.verified));
          prepare_ms = tp.lap();
        }
        if (job && job->work()) make_evidence(*job);
      } catch (...) {
        localized.wait();
        throw;
      }
      localized.get();
      // No readable reference image is an answer too (no evidence), not a reason to read
      // them again in the scorer.
      std::optional<EarlyEvidence> early;
      if (early_tried) early.emplace();
      double register_ms = 0;
      if (job) {
        // Each reference was registered by one of the two threads, and the one that
        // registered the last made the evidence.
        CHANGEDET_RUNTIME(made.has_value(), "ChangeDetector::detect: the registration's evidence was not made");
        early = std::move(made);
        early->plan = plan ? &*plan : nullptr;  // used up by the scorer
        if (plan) early->references = &plan_references;
        const double ready_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
        register_ms = std::max(0.0, ready_ms - localize_ms);
      }
      const bool plan_prepared = plan.has_value();
      r = score_query(image, work, std::move(*query), references, options, early ? &*early : nullptr);
      r.ms["extract"] = extract_ms;
      if (job) r.ms["register"] = register_ms;
      if (plan_prepared) r.ms["prepare"] = prepare_ms;
      // Wall time: the stages overlapped.
      r.ms["total"] = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
    } else {
      run_localize();
      r = detect_with_references(image, references_for(localization, options), options, work);
      r.ms["total"] += localize_ms;
    }
    r.localization = std::move(localization);
    r.ms["localize"] = localize_ms;
    return r;
  }

  /// Change scores and regions of a query against given reference keyframes (e.g. from a
  /// stream's posterior, see DetectionStream) instead of the query's own top-R; `work`, when
  /// given, is the image already at the map's size. Result as detect, without localization.
  DetectionResult detect_with_references(const cv::Mat& image, const std::vector<int>& references,
                                         const DetectOptions& options = {}, const cv::Mat& work_image = {}) const {
    require_map("detect");
    check_query_image(image);
    for (int f : references)
      CHANGEDET_CHECK(f >= 0 && f < static_cast<int>(frames_.size()) && frames_[f].keyframe,
                      "detect_with_references: frame " << f << " is not a keyframe of this map");
    Timer t;
    const cv::Mat work = work_image.empty() ? to_map_size(image) : work_image;
    sbow::ImageFeatures query = extractor_->extract(work);
    const double extract_ms = t.lap();
    DetectionResult r = score_query(image, work, std::move(query), references, options);
    r.ms["extract"] = extract_ms;
    r.ms["total"] = extract_ms + r.ms["score"];
    return r;
  }

  /// The verified scorer on a query (`image` at the map's size, `query` its features):
  /// the points it scores (the query's features, then the probe points when
  /// options().verified.probes) and their scores. Every scorer of an evaluation is compared
  /// on these points. On a map with a background model (a static camera) the points also
  /// hold one point at each blob of background evidence, every score adds
  /// options().background.weight x the evidence at its point, and `blobs` (when given)
  /// receives the blobs, from which rank_regions makes the regions; without a model `blobs`
  /// is left empty (nullopt). On a moving camera (no model) the references' images, read from
  /// the map's frame paths, are registered onto the query instead (options().registered,
  /// imgdiff::registered_evidence) with the same use of their evidence, clipped to [0,
  /// max_evidence]; `registered_references` receives how many were used (0: none could be
  /// read, registered.enabled is off, or the registration residual, given to
  /// `registration_residual` (-1: none computed), exceeds registered.max_residual: the
  /// features alone decide). `added_evidence` receives the bits of image evidence added to
  /// each point's score (empty without image evidence).
  sbow::VerifiedDetection verified_detection(const cv::Mat& image, const sbow::ImageFeatures& query,
                                             const std::vector<const sbow::ImageFeatures*>& refs,
                                             bool use_motion_prior = true,
                                             std::optional<std::vector<imgdiff::ChangeBlob>>* blobs = nullptr,
                                             int* registered_references = nullptr,
                                             double* registration_residual = nullptr,
                                             std::vector<float>* added_evidence = nullptr) const {
    require_map("verified_detection");
    Registration reg;
    sbow::VerifiedDetection vd = verified_detection_with(background_.get(), image, query, refs, use_motion_prior, blobs,
                                                         nullptr, &reg, nullptr, added_evidence);
    if (registered_references) *registered_references = reg.references;
    if (registration_residual) *registration_residual = reg.residual;
    return vd;
  }

  /// Scores extracted query features against loaded reference keyframes with `scorer`
  /// (`use_motion_prior` applies to Scorer::Paper, and to the paper term of Verified).
  /// Positions as in `query`. Verified here scores the given points only (no probe points:
  /// see verified_detection).
  std::vector<sbow::FeatureScore> score_features(const sbow::ImageFeatures& query,
                                                 const std::vector<const sbow::ImageFeatures*>& refs, Scorer scorer,
                                                 bool use_motion_prior = true, sbow::ScoreStats* paper_stats = nullptr,
                                                 sbow::VerifiedScoreStats* verified_stats = nullptr) const {
    require_map("score");
    switch (scorer) {
      case Scorer::Verified: {
        sbow::ScorerOptions so = options_.scorer;
        so.use_motion_prior = so.use_motion_prior && use_motion_prior && prior_ != nullptr;
        return sbow::score_verified(query, refs, so.use_motion_prior ? prior_.get() : nullptr, so, options_.verified,
                                    verified_stats);
      }
      case Scorer::Paper: return score_loaded(query, refs, use_motion_prior, paper_stats);
      case Scorer::PaperNoPrior: return score_loaded(query, refs, false, paper_stats);
      case Scorer::Random: {
        std::vector<sbow::FeatureScore> out = score_loaded(query, refs, false, paper_stats);
        for (std::size_t i = 0; i < out.size(); ++i) out[i].likelihood = random_score(out[i], i);
        return out;
      }
    }
    return {};
  }

  /// Change regions of scored features (positions as in `scores`, in an image of the map's
  /// size), best first; none without references (nothing says where a change is). The
  /// verified scorer's scores are grouped as they are, any other scorer's after
  /// standardizing them by the query's own median and MAD, so one threshold serves all. For
  /// the verified scorer each region's best feature then carries the region's score plus
  /// kRegionPeakBonus, so the most likely changes listed first are distinct regions, each
  /// named once, before any second feature of a region (features keep their order; only
  /// likelihoods change).
  /// `blobs` (the verified scorer's on a map with a background model, see
  /// verified_detection) make the verified scorer's regions instead of grouping the points;
  /// a moving camera's (registered references) make regions beside the grouped points, which
  /// are grouped by their scores less `added_evidence` (the image evidence verified_detection
  /// added to each).
  static constexpr float kRegionPeakBonus = 1000.0f;
  /// A moving camera's regions of the two sources are one change when one lies inside the
  /// other by at least kRegionNested of its area, or they overlap by IoU >= kRegionOverlap.
  static constexpr double kRegionNested = 0.5;
  static constexpr double kRegionOverlap = 0.3;
  std::vector<sbow::ChangeRegion> rank_regions(std::vector<sbow::FeatureScore>& scores, Scorer scorer,
                                               bool has_references,
                                               const std::vector<imgdiff::ChangeBlob>* blobs = nullptr,
                                               const std::vector<float>* added_evidence = nullptr) const {
    if (!has_references) return {};
    std::vector<sbow::ChangeRegion> regions;
    if (scorer == Scorer::Verified) {
      if (blobs && background_) {
        regions = facade_detail::blob_regions(*blobs, scores, options_.background.weight);
      } else if (blobs) {
        // A moving camera: the points are grouped by their own evidence (the image's would
        // link a change to the flow's errors around it into one large box), each group then
        // scored by its best member's full score; the blobs of the image evidence find what
        // has few points (a textureless car). One list of changes from both: merge_nested.
        std::vector<sbow::FeatureScore> own = scores;
        if (added_evidence && added_evidence->size() == scores.size())
          for (std::size_t i = 0; i < own.size(); ++i) own[i].likelihood -= (*added_evidence)[i];
        std::vector<sbow::ChangeRegion> grouped = sbow::group_regions(own, image_size_, options_.regions);
        for (auto& g : grouped)
          for (int i : g.members) g.score = std::max(g.score, scores[static_cast<std::size_t>(i)].likelihood);
        regions = facade_detail::merge_nested(facade_detail::blob_regions(*blobs, scores, options_.registered.weight),
                                              grouped, kRegionNested, kRegionOverlap);
      } else {
        regions = sbow::group_regions(scores, image_size_, options_.regions);
      }
      for (const auto& g : regions) {
        if (g.members.empty()) continue;
        int peak = g.members.front();
        for (int i : g.members)
          if (scores[i].likelihood > scores[peak].likelihood) peak = i;
        scores[peak].likelihood = g.score + kRegionPeakBonus;
      }
    } else {
      sbow::RegionOptions o = options_.regions;
      o.min_score = o.min_z;
      regions = sbow::group_regions(standardized(scores), image_size_, o);
    }
    return regions;
  }

  /// The calibrated false-alarm rate of each score (before rank_regions adds its bonus to the
  /// region peaks); empty without a calibration.
  std::vector<float> false_alarms(const std::vector<sbow::FeatureScore>& scores) const {
    std::vector<float> out;
    if (!calibration_) return out;
    out.reserve(scores.size());
    for (const auto& f : scores) out.push_back(calibration_->false_alarm(f.likelihood));
    return out;
  }
  /// Each region's false-alarm rate: its best member's (the lowest rate among them).
  static void set_region_false_alarms(std::vector<sbow::ChangeRegion>& regions, const std::vector<float>& false_alarm) {
    if (false_alarm.empty()) return;
    for (auto& g : regions) {
      g.false_alarm = 1.0f;
      for (int i : g.members) g.false_alarm = std::min(g.false_alarm, false_alarm[static_cast<std::size_t>(i)]);
    }
  }

  /// Scores standardized by their own median and 1.4826 * MAD (at least 1e-6).
  static std::vector<sbow::FeatureScore> standardized(std::vector<sbow::FeatureScore> scores) {
    if (scores.empty()) return scores;
    std::vector<float> v;
    for (const auto& s : scores) v.push_back(s.likelihood);
    const auto median = [](std::vector<float> x) {
      std::nth_element(x.begin(), x.begin() + x.size() / 2, x.end());
      return x[x.size() / 2];
    };
    const float med = median(v);
    for (float& x : v) x = std::abs(x - med);
    const float scale = std::max(1.4826f * median(v), 1e-6f);
    for (auto& s : scores) s.likelihood = (s.likelihood - med) / scale;
    return scores;
  }

  /// The image resized to the map's image size when it differs (the scorer compares query
  /// positions with the keyframes' in map pixels); the same image otherwise.
  cv::Mat to_map_size(const cv::Mat& image) const {
    if (image_size_.empty() || image.size() == image_size_) return image;
    cv::Mat out;
    const bool shrink = image.cols > image_size_.width;
    cv::resize(image, out, image_size_, 0, 0, shrink ? cv::INTER_AREA : cv::INTER_LINEAR);
    return out;
  }

  /// Positions, scales and boxes from map pixels to a query of `query_size` pixels.
  void to_query_pixels(cv::Size query_size, std::vector<sbow::FeatureScore>& features,
                       std::vector<sbow::ChangeRegion>& regions) const {
    if (image_size_.empty() || query_size == image_size_) return;
    const float sx = static_cast<float>(query_size.width) / image_size_.width;
    const float sy = static_cast<float>(query_size.height) / image_size_.height;
    const float ss = std::sqrt(sx * sy);
    for (auto& f : features) {
      f.x *= sx;
      f.y *= sy;
      f.scale *= ss;
    }
    for (auto& g : regions)
      g.box = Box(g.box.x0 * sx, g.box.y0 * sy, g.box.x1 * sx, g.box.y1 * sy).clipped(query_size.width, query_size.height);
  }

  /// SBoW features of a query image (for scoring it several ways, as the evaluation does);
  /// `sift_descriptors` (optional) receives the float SIFT descriptors, one row per feature.
  /// A query of another size is resized to the map's first (to_map_size): positions are
  /// then in map pixels (to_query_pixels maps scores back).
  sbow::ImageFeatures extract_query(const cv::Mat& image, cv::Mat* sift_descriptors = nullptr) const {
    require_map("extract_query");
    check_query_image(image);
    return extractor_->extract(to_map_size(image), sift_descriptors);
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
    std::vector<int> out;
    std::set<int> seen;
    if (keyframes.empty()) return out;
    for (const auto& q : retrieved) {
      const int best = nearest_keyframe(q.frame, keyframes);
      if (seen.insert(best).second) out.push_back(best);
    }
    return out;
  }

  /// The frame of `keyframes` (sorted ascending, not empty) nearest to `frame` by view index,
  /// the earlier one on a tie.
  static int nearest_keyframe(int frame, const std::vector<int>& keyframes) {
    const auto it = std::lower_bound(keyframes.begin(), keyframes.end(), frame);
    if (it == keyframes.end()) return keyframes.back();
    if (it != keyframes.begin() && frame - *(it - 1) <= *it - frame) return *(it - 1);
    return *it;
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

    w.add_section(kFramesSection, frames_bytes(frames_));
    save_odometry(w, odometry_);
    if (prior_) prior_->save(w);
    localizer_->save(w);
    std::vector<sbow::ImageFeatures> kfs;
    for (int f : keyframes()) kfs.push_back(keyframe_features(f));
    sbow::save_keyframes(w, projection_, kfs);
    if (background_) w.add_section(imgdiff::BackgroundModel::kSection, background_->bytes());
    if (calibration_) w.add_section(sbow::ScoreCalibration::kSection, calibration_->bytes());
    w.write(path);
  }

  /// Opens a map; keyframe features stay in the (memory-mapped) file until used.
  /// Query-time options (R, K, prior switches) are taken from `query_options` when given.
  /// A map built with a vocabulary file references it: it is looked up beside the map by
  /// its file name (or give it with the overload below); its content hash must match.
  static ChangeDetector load(const std::string& path, const std::optional<ChangeDetectorOptions>& query_options = {}) {
    return load(path, std::string(), query_options);
  }
  /// The same with the vocabulary file the map references ("" = beside the map; ignored
  /// for a map that holds its own words). Opened shared (open_vocabulary_file).
  static ChangeDetector load(const std::string& path, const std::string& vocabulary_file,
                             const std::optional<ChangeDetectorOptions>& query_options = {}) {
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
    d.frames_ = frames_from_bytes(fv.data, fv.size, path + ": section '" + kFramesSection + "'");
    d.odometry_ = load_odometry(*reader);
    CHANGEDET_IO_CHECK(d.odometry_.size() == d.frames_.size(),
                       path << ": section 'egomotion.odometry' holds " << d.odometry_.size() << " frames, the map "
                            << d.frames_.size());
    if (reader->has_section(MotionVocabulary::kSection)) {
      d.prior_ = std::make_shared<MotionVocabulary>(MotionVocabulary::load(*reader));
      d.prior_given_ = true;
    }
    d.localizer_ = std::make_shared<BolcfLocalizer>(BolcfLocalizer::load(*reader, vocabulary_file));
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
    if (reader->has_section(imgdiff::BackgroundModel::kSection)) {
      const auto bv = reader->view(imgdiff::BackgroundModel::kSection);
      auto model = std::make_shared<const imgdiff::BackgroundModel>(imgdiff::BackgroundModel::Read(
          bv.data, bv.size, path + ": section '" + imgdiff::BackgroundModel::kSection + "'"));
      CHANGEDET_IO_CHECK(model->image_size() == d.image_size_,
                         path << ": the background model is of " << model->image_size().width << "x"
                              << model->image_size().height << " images, the map's are " << d.image_size_.width << "x"
                              << d.image_size_.height);
      d.background_ = std::move(model);
    }
    if (reader->has_section(sbow::ScoreCalibration::kSection)) {
      const auto cv = reader->view(sbow::ScoreCalibration::kSection);
      auto calibration = std::make_shared<const sbow::ScoreCalibration>(sbow::ScoreCalibration::Read(
          cv.data, cv.size, path + ": section '" + sbow::ScoreCalibration::kSection + "'"));
      // A calibration of another revision of the default scorer would misread its scores:
      // the map is used without one (map info says so; rebuilding the map calibrates again).
      if (calibration->scorer_revision() == kVerifiedScorerRevision) d.calibration_ = std::move(calibration);
      else d.stale_calibration_revision_ = static_cast<int>(calibration->scorer_revision());
    }
    d.reader_ = std::move(reader);
    return d;
  }

 private:
  // Image evidence of the default scorer beside the features: a static camera's background
  // model, else (a moving camera) the references' images registered onto the query.
  struct ImageEvidence {
    cv::Mat map;            // CV_32F, the image's size
    float blob_threshold = 0;
    int blob_min_area = 1;
    float peak_extent_threshold = std::numeric_limits<float>::infinity();  // >= blob_threshold: the blobs
    double weight = 0;      // bits per unit of evidence
    float max_evidence = std::numeric_limits<float>::infinity();
  };
  // What image_evidence found out about registering the references (a moving camera).
  struct Registration {
    int references = 0;   // images registered and used (0: none read, off, or residual too high)
    double residual = -1; // median normalised difference (-1: not registered)
  };
  // A moving camera's evidence computed before the query's features are (detect registers
  // the references beside the extraction): what image_evidence would give for those
  // references.
  // An evidence map's blobs (the regions' source) and the points detect adds at their peaks.
  struct EvidenceBlobs {
    std::vector<imgdiff::ChangeBlob> found;
    std::vector<Keypoint> peaks;
  };
  EvidenceBlobs evidence_blobs(const ImageEvidence& ev, cv::Size image) const {
    EvidenceBlobs b;
    b.found = imgdiff::change_blobs(ev.map, ev.blob_threshold, ev.blob_min_area);
    // The peak points' scale comes from the whole object around each blob (its area of
    // evidence >= peak_extent_threshold), the regions from the blobs themselves.
    b.peaks = facade_detail::blob_peak_keypoints(
        ev.peak_extent_threshold < ev.blob_threshold
            ? imgdiff::change_blobs(ev.map, ev.blob_threshold, ev.blob_min_area, ev.peak_extent_threshold)
            : b.found,
        image);
    return b;
  }

  struct EarlyEvidence {
    std::optional<ImageEvidence> evidence;
    Registration registration;
    /// The verified scorer's geometry and probe points, prepared beside the registration
    /// (used up by the scoring; null: the scorer fits them itself).
    sbow::VerifiedPlan* plan = nullptr;
    /// The evidence's blobs and peak points, when already made.
    std::optional<EvidenceBlobs> blobs;
    /// The references' keyframe features, when already loaded (the plan points into them).
    const std::vector<sbow::ImageFeatures>* references = nullptr;
  };

  /// detect's scoring stage: the extracted `query` (of `work`, the image at the map's size)
  /// against the reference keyframes; ms holds "score" (and "localize" 0).
  DetectionResult score_query(const cv::Mat& image, const cv::Mat& work, sbow::ImageFeatures query,
                              const std::vector<int>& references, const DetectOptions& options,
                              const EarlyEvidence* early = nullptr) const {
    DetectionResult r;
    r.image_size = image.size();
    r.scorer = options.scorer.value_or(options_.scorer_kind);
    r.references = references;
    Timer t;
    r.ms["localize"] = 0;
    std::vector<sbow::ImageFeatures> loaded;
    if (!(early && early->references))
      for (int f : r.references) loaded.push_back(keyframe_features(f));
    std::vector<const sbow::ImageFeatures*> refs;
    for (const auto& l : early && early->references ? *early->references : loaded) refs.push_back(&l);
    // The verified scorer also looks where the references expect structure (probe points);
    // the paper's scorers keep SPEC.md's points.
    std::optional<std::vector<imgdiff::ChangeBlob>> blobs;
    std::vector<float> added;  // image evidence in each score
    if (r.scorer == Scorer::Verified) {
      Registration reg;
      sbow::VerifiedDetection vd = verified_detection_with(background_.get(), work, query, refs, options.use_motion_prior,
                                                           &blobs, nullptr, &reg, nullptr, &added, early);
      r.registered_references = reg.references;
      r.registration_residual = reg.residual;
      r.features = std::move(vd.scores);
      r.verified_stats = vd.stats;
    } else {
      r.features = score_features(query, refs, r.scorer, options.use_motion_prior, &r.score_stats, &r.verified_stats);
    }
    if (r.scorer == Scorer::Verified) r.false_alarm = false_alarms(r.features);
    r.regions = rank_regions(r.features, r.scorer, !refs.empty(), blobs ? &*blobs : nullptr, &added);
    set_region_false_alarms(r.regions, r.false_alarm);
    to_query_pixels(image.size(), r.features, r.regions);
    r.ms["score"] = t.lap();
    return r;
  }

  using Timer = StageTimer;

  static void report(const Progress& p, const std::string& stage, std::size_t done, std::size_t total) {
    if (p) p(stage, done, total);
  }

  void require_map(const char* what) const {
    CHANGEDET_RUNTIME(localizer_ != nullptr, "ChangeDetector::" << what << ": no map (call build_map or load first)");
  }

  // Every query: check_image's limits, and at least kMinQuerySide pixels a side.
  static constexpr int kMinQuerySide = 16;
  void check_query_image(const cv::Mat& image) const { check_image(image, "query image", kMinQuerySide); }
  // The random baseline: a uniform score in [0, 1) from the feature's position and index
  // (seeded, so a run is reproducible; independent of thread order).
  static float random_score(const sbow::FeatureScore& f, std::size_t i) {
    std::uint64_t z = 0x9E3779B97F4A7C15ull * (i + 1);
    std::uint32_t bx, by;
    std::memcpy(&bx, &f.x, 4);
    std::memcpy(&by, &f.y, 4);
    z ^= (static_cast<std::uint64_t>(bx) << 32) | by;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    z ^= z >> 31;
    return static_cast<float>((z >> 40) * (1.0 / 16777216.0));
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
  // Section map.frames. Layout 2: u32 2, u32 0xFFFFFFFF (read as layout 1's leading u64 frame
  // count, a count no section can hold), u64 frames, per frame: f64 time stamp, u8 flags
  // (1 pose, 2 keyframe, 4 anomaly), u16 bytes shared with the previous frame's image path,
  // u32 length and bytes of the rest of it, 12 f64 pose (row-major 3x4) when flag 1, f64
  // curvature. Layout 1 (older maps, read): u64 frames, per frame: i32 index, f64 time stamp,
  // u64 length and bytes of the image path, u8 has pose, 12 f64 pose (zeros when none), u8 flags
  // (1 keyframe, 2 anomaly), f64 curvature.
  static constexpr std::uint32_t kFramesLayout = 2;
  static constexpr std::uint32_t kLayoutMark = 0xFFFFFFFFu;

  static std::vector<std::uint8_t> frames_bytes(const std::vector<MapFrame>& frames) {
    ByteWriter b;
    b.put_u32(kFramesLayout);
    b.put_u32(kLayoutMark);
    b.put_u64(frames.size());
    const std::string* previous = nullptr;
    for (const auto& f : frames) {
      b.put_f64(f.timestamp);
      b.put_u8(static_cast<std::uint8_t>((f.pose ? 1 : 0) | (f.keyframe ? 2 : 0) | (f.anomaly ? 4 : 0)));
      std::size_t shared = 0;
      if (previous) {
        const std::size_t most = std::min<std::size_t>({previous->size(), f.image_path.size(), 65535});
        while (shared < most && (*previous)[shared] == f.image_path[shared]) ++shared;
      }
      const std::size_t rest = f.image_path.size() - shared;
      CHANGEDET_CHECK(rest <= 0xFFFFFFFFu, "save: frame " << f.index << "'s image path is " << f.image_path.size()
                                                          << " bytes long");
      b.put_u16(static_cast<std::uint16_t>(shared));
      b.put_u32(static_cast<std::uint32_t>(rest));
      b.put_bytes(f.image_path.data() + shared, rest);
      if (f.pose)
        for (double v : f.pose->to_row_major()) b.put_f64(v);
      b.put_f64(f.curvature_deg);
      previous = &f.image_path;
    }
    return b.take();
  }

  static std::vector<MapFrame> frames_from_bytes(const std::uint8_t* data, std::size_t size, const std::string& context) {
    ByteReader fr(data, size, context);
    std::uint32_t layout = 1;
    if (size >= 8) {
      std::uint32_t mark;
      std::memcpy(&mark, data + 4, 4);  // 0xFFFFFFFF reads the same in either byte order
      if (mark == kLayoutMark) {
        layout = fr.get_u32();
        fr.get_u32();
        CHANGEDET_IO_CHECK(layout == kFramesLayout, context << ": layout " << layout
                                                            << (layout > kFramesLayout ? " (a newer changedet wrote it)" : "")
                                                            << "; this build reads layouts 1 and 2");
      }
    }
    std::vector<MapFrame> frames;
    const auto read_pose = [&](std::size_t i) {
      std::array<double, 12> a{};
      for (double& v : a) v = fr.get_f64();
      for (double v : a) CHANGEDET_IO_CHECK(std::isfinite(v), fr.context() << ": non-finite pose of frame " << i);
      return Pose::from_row_major(a);
    };
    if (layout == 1) {
      const std::size_t n = fr.get_count(4 + 8 + 8 + 1 + 96 + 1 + 8, "frames");
      for (std::size_t i = 0; i < n; ++i) {
        MapFrame f;
        f.index = fr.get_i32();
        f.timestamp = fr.get_f64();
        f.image_path = fr.get_string();
        const bool has_pose = fr.get_u8() != 0;
        if (has_pose) {
          f.pose = read_pose(i);
        } else {
          for (int k = 0; k < 12; ++k) fr.get_f64();
        }
        const std::uint8_t flags = fr.get_u8();
        f.keyframe = flags & 1;
        f.anomaly = flags & 2;
        f.curvature_deg = fr.get_f64();
        CHANGEDET_IO_CHECK(f.index == static_cast<int>(i), fr.context() << ": frame " << i << " has index " << f.index);
        frames.push_back(std::move(f));
      }
    } else {
      const std::size_t n = fr.get_count(8 + 1 + 2 + 4 + 8, "frames");
      frames.reserve(n);
      for (std::size_t i = 0; i < n; ++i) {
        MapFrame f;
        f.index = static_cast<int>(i);
        f.timestamp = fr.get_f64();
        const std::uint8_t flags = fr.get_u8();
        CHANGEDET_IO_CHECK(flags < 8, fr.context() << ": frame " << i << " has flags " << int(flags));
        const std::size_t shared = fr.get_u16();
        CHANGEDET_IO_CHECK(i > 0 ? shared <= frames.back().image_path.size() : shared == 0,
                           fr.context() << ": frame " << i << " shares " << shared << " bytes of the previous image path"
                                        << (i > 0 ? ", which has " + std::to_string(frames.back().image_path.size())
                                                  : std::string(" (there is none)")));
        const std::uint32_t rest = fr.get_u32();
        const std::uint8_t* bytes = fr.get_span(rest);
        if (shared) f.image_path.assign(frames.back().image_path, 0, shared);
        f.image_path.append(reinterpret_cast<const char*>(bytes), rest);
        if (flags & 1) f.pose = read_pose(i);
        f.keyframe = flags & 2;
        f.anomaly = flags & 4;
        f.curvature_deg = fr.get_f64();
        frames.push_back(std::move(f));
      }
    }
    fr.expect_end();
    return frames;
  }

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
    // Keyframes are independent: extract them in parallel. The first exception (of an image
    // read or of progress) skips the remaining keyframes and is rethrown here.
    std::mutex mutex;
    std::exception_ptr error;
    std::atomic<bool> failed{false};
    std::size_t done = 0;
    cv::parallel_for_(cv::Range(0, static_cast<int>(todo.size())), [&](const cv::Range& r) {
      for (int k = r.start; k < r.end && !failed; ++k) {
        try {
          const std::size_t i = todo[k];
          // Decoded in colour, as queries arrive: a JPEG's own luma differs from the gray of its
          // decoded colours by a level or two, which would set keyframes and queries apart.
          sbow::ImageFeatures f = extractor_->extract(sequence.load_image(i));
          // Kept as the map file stores them, so scores do not depend on a save and load.
          sbow::quantize_keypoints(f);
          f.frame = static_cast<int>(i) + offset;
          f.anomaly = frames_[i + offset].anomaly;
          out[k] = std::move(f);
          std::lock_guard<std::mutex> lock(mutex);
          report(progress, "keyframe features", ++done, todo.size());
        } catch (...) {
          std::lock_guard<std::mutex> lock(mutex);
          if (!error) error = std::current_exception();
          failed = true;
        }
      }
    });
    if (error) std::rethrow_exception(error);
    for (auto& f : out) keyframe_features_[f.frame] = std::move(f);
    if (todo.empty()) report(progress, "keyframe features", 0, 0);
  }

  // Before extending a loaded map, pull its keyframe features into memory (save writes all),
  // as the next save stores them (a map of layout 1 is saved quantized).
  void materialize_keyframes() {
    if (!store_) return;
    for (int k : keyframes())
      if (!keyframe_features_.count(k)) {
        sbow::ImageFeatures f = store_->load(k);
        sbow::quantize_keypoints(f);
        keyframe_features_[k] = std::move(f);
      }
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
  std::shared_ptr<const imgdiff::BackgroundModel> background_;
  std::shared_ptr<const sbow::ScoreCalibration> calibration_;
  int stale_calibration_revision_ = 0;

  // The reference keyframes' images as the map's frames name them (grey; at most
  // options_.registered.references, best first); those that cannot be read are left out.
  std::vector<cv::Mat> reference_images(const std::vector<const sbow::ImageFeatures*>& refs) const {
    std::vector<int> frames;
    for (const sbow::ImageFeatures* r : refs) frames.push_back(r->frame);
    return reference_images(frames);
  }
  std::vector<cv::Mat> reference_images(const std::vector<int>& reference_frames) const {
    std::vector<std::string> paths;
    for (int f : reference_frames) {
      if (static_cast<int>(paths.size()) >= options_.registered.references) break;
      if (f < 0 || f >= static_cast<int>(frames_.size())) continue;
      const std::string& path = frames_[static_cast<std::size_t>(f)].image_path;
      if (!path.empty()) paths.push_back(path);
    }
    // Decoded side by side: a JPEG decode is single-threaded.
    std::vector<cv::Mat> decoded(paths.size());
    cv::parallel_for_(cv::Range(0, static_cast<int>(paths.size())), [&](const cv::Range& range) {
      for (int i = range.start; i < range.end; ++i) {
        // Our reader: a missing or damaged file is an exception here, where cv::imread would
        // also print OpenCV's warning on stderr at every query of a moved map.
        try {
          decoded[static_cast<std::size_t>(i)] = read_image_file(paths[static_cast<std::size_t>(i)], cv::IMREAD_GRAYSCALE);
        } catch (const IoError&) {
        } catch (const cv::Exception&) {
        }
      }
    }, static_cast<double>(paths.size()));
    std::vector<cv::Mat> out;
    for (auto& img : decoded)
      if (!img.empty()) out.push_back(std::move(img));
    return out;
  }
  std::optional<ImageEvidence> image_evidence(const imgdiff::BackgroundModel* background, const cv::Mat& image,
                                              const std::vector<const sbow::ImageFeatures*>& refs,
                                              const std::vector<cv::Mat>* given_images,
                                              Registration* registration = nullptr) const {
    if (refs.empty()) return std::nullopt;
    ImageEvidence ev;
    if (background) {
      if (!options_.background.enabled) return std::nullopt;
      ev.map = background->evidence(image, options_.background);
      ev.blob_threshold = options_.background.blob_threshold;
      ev.blob_min_area = options_.background.blob_min_area;
      ev.weight = options_.background.weight;
      return ev;
    }
    // A moving camera: the reference images registered onto the query.
    if (!options_.registered.enabled) return std::nullopt;  // before reading any image
    const std::vector<cv::Mat> read = given_images ? std::vector<cv::Mat>{} : reference_images(refs);
    const std::vector<cv::Mat>& images = given_images ? *given_images : read;
    if (images.empty()) return std::nullopt;
    double residual = 0;
    cv::Mat map = imgdiff::registered_evidence(image, images, options_.registered, &residual);
    const int used = std::min(static_cast<int>(images.size()), options_.registered.references);
    return gated_evidence(std::move(map), residual, used, registration);
  }
  // The registered evidence of `count` references as the scorer uses it, or none when their
  // residual says they do not explain the query.
  std::optional<ImageEvidence> gated_evidence(cv::Mat map, double residual, int count, Registration* registration) const {
    if (registration) registration->residual = residual;
    // References that do not explain the query (too far, another season or time of day):
    // their differences are everywhere, and the features alone decide.
    if (!(residual <= options_.registered.max_residual)) return std::nullopt;
    ImageEvidence ev;
    ev.map = std::move(map);
    ev.blob_threshold = options_.registered.blob_threshold;
    ev.blob_min_area = options_.registered.blob_min_area;
    ev.peak_extent_threshold = options_.registered.peak_extent_threshold;
    ev.weight = options_.registered.weight;
    ev.max_evidence = options_.registered.max_evidence;
    if (registration) registration->references = count;
    return ev;
  }

  // verified_detection with the given background model (null: none); calibrate passes each
  // keyframe the model of the other frames, and on a moving camera its neighbours' images
  // (`given_images`). `point_evidence` (when given) receives the background evidence at each
  // scored point (left empty without a model).
  sbow::VerifiedDetection verified_detection_with(const imgdiff::BackgroundModel* background, const cv::Mat& image,
                                                  const sbow::ImageFeatures& query,
                                                  const std::vector<const sbow::ImageFeatures*>& refs,
                                                  bool use_motion_prior,
                                                  std::optional<std::vector<imgdiff::ChangeBlob>>* blobs,
                                                  std::vector<float>* point_evidence = nullptr,
                                                  Registration* registration = nullptr,
                                                  const std::vector<cv::Mat>* given_images = nullptr,
                                                  std::vector<float>* added_evidence = nullptr,
                                                  const EarlyEvidence* early = nullptr) const {
    sbow::ScorerOptions so = options_.scorer;
    so.use_motion_prior = so.use_motion_prior && use_motion_prior && prior_ != nullptr;
    if (blobs) blobs->reset();
    if (point_evidence) point_evidence->clear();
    if (registration) *registration = Registration{};
    if (added_evidence) added_evidence->clear();
    std::optional<ImageEvidence> computed;
    if (early) {
      if (registration) *registration = early->registration;
    } else {
      computed = image_evidence(background, image, refs, given_images, registration);
    }
    const std::optional<ImageEvidence>& ev = early ? early->evidence : computed;
    const MotionAnomalyTest* prior = so.use_motion_prior ? prior_.get() : nullptr;
    // A prepared plan gives the same detection as detect_verified (sbow tests it).
    const auto verified = [&](const std::vector<Keypoint>& extra) {
      if (early && early->plan) return sbow::finish_verified(std::move(*early->plan), image, *extractor_, prior, so, extra);
      return sbow::detect_verified(image, query, refs, *extractor_, prior, so, options_.verified, extra);
    };
    if (!ev) return verified({});
    EvidenceBlobs eb = early && early->blobs ? *early->blobs : evidence_blobs(*ev, image.size());
    std::vector<imgdiff::ChangeBlob>& found = eb.found;
    const std::vector<Keypoint>& peaks = eb.peaks;
    // Without a plan the peaks are described with the probe points (one pass over the
    // query's scale space).
    sbow::VerifiedDetection vd = verified(peaks);
    std::vector<cv::Point2f> at;
    for (const auto& k : vd.points.keypoints) at.emplace_back(k.x, k.y);
    const std::vector<float> e = imgdiff::sample(ev->map, at);
    if (added_evidence) added_evidence->assign(vd.scores.size(), 0.0f);
    for (std::size_t i = 0; i < vd.scores.size(); ++i) {
      const float add = static_cast<float>(ev->weight * std::clamp(e[i], 0.0f, ev->max_evidence));
      vd.scores[i].likelihood += add;
      if (added_evidence) (*added_evidence)[i] = add;
    }
    if (blobs) *blobs = std::move(found);
    if (point_evidence && background) *point_evidence = e;
    return vd;
  }

  // Up to options_.calibration_keyframes keyframes, evenly spaced, each scored by the default
  // scorer against its calibration_references nearest other keyframes (what a query near it
  // would be compared with); on a static camera with the background model of the other frames,
  // its points on moving objects left out. Null when that gives fewer than 100 scores.
  std::shared_ptr<const sbow::ScoreCalibration> calibrate(const Sequence& sequence, const Progress& progress) const {
    const std::vector<int> kfs = keyframes();
    const std::size_t count = std::min<std::size_t>(kfs.size(), static_cast<std::size_t>(options_.calibration_keyframes));
    if (count == 0 || kfs.size() < 2) return nullptr;
    // On a static camera a keyframe scored with the map's model would be compared with a median
    // it is part of, which a query never is: each keyframe gets the model of the other frames.
    std::vector<std::size_t> model_positions;
    std::vector<cv::Mat> model_frames;
    if (background_) {
      model_positions = facade_detail::evenly_spaced_positions(0, sequence.size(),
                                                               static_cast<std::size_t>(options_.background.frames));
      for (std::size_t p : model_positions) model_frames.push_back(sequence.load_image(p, cv::IMREAD_GRAYSCALE));
    }
    std::vector<float> scores;
    for (std::size_t k = 0; k < count; ++k) {
      report(progress, "calibration", k, count);
      const std::size_t pos = k * kfs.size() / count;
      std::optional<imgdiff::BackgroundModel> held_out;
      if (background_) {
        std::vector<cv::Mat> others;
        for (std::size_t i = 0; i < model_positions.size(); ++i)
          if (model_positions[i] != static_cast<std::size_t>(kfs[pos])) others.push_back(model_frames[i]);
        if (others.size() >= 2 && others.size() < model_frames.size())
          held_out = imgdiff::BackgroundModel::Create(others, options_.background);
      }
      const cv::Mat image = sequence.load_image(static_cast<std::size_t>(kfs[pos]), cv::IMREAD_GRAYSCALE);
      std::vector<std::pair<int, int>> by_distance;  // (distance in keyframes, frame)
      for (std::size_t j = 0; j < kfs.size(); ++j)
        if (j != pos) by_distance.emplace_back(std::abs(static_cast<int>(j) - static_cast<int>(pos)), kfs[j]);
      std::sort(by_distance.begin(), by_distance.end());
      by_distance.resize(
          std::min<std::size_t>(by_distance.size(), static_cast<std::size_t>(options_.calibration_references)));
      std::vector<sbow::ImageFeatures> loaded;
      for (const auto& [dist, f] : by_distance) loaded.push_back(keyframe_features(f));
      std::vector<const sbow::ImageFeatures*> refs;
      for (const auto& l : loaded) refs.push_back(&l);
      // A moving camera's keyframe is compared with its neighbours' images, as a query is.
      std::vector<cv::Mat> neighbour_images;
      if (!background_ && options_.registered.enabled)
        for (const auto& [dist, f] : by_distance) {
          if (static_cast<int>(neighbour_images.size()) >= options_.registered.references) break;
          neighbour_images.push_back(sequence.load_image(static_cast<std::size_t>(f), cv::IMREAD_GRAYSCALE));
        }
      std::vector<float> evidence;
      const sbow::VerifiedDetection vd = verified_detection_with(
          held_out ? &*held_out : background_.get(), image, keyframe_features(kfs[pos]), refs, true, nullptr, &evidence,
          nullptr, background_ ? nullptr : &neighbour_images);
      // On a static camera the points on the frame's own moving objects (evidence at or above
      // the blob threshold) are left out; the rest of a blob's box stays, as a query's points
      // beside an object (its shadow, its blurred edge) count as static against the ground truth.
      for (std::size_t i = 0; i < vd.scores.size(); ++i)
        if (evidence.empty() || evidence[i] < options_.background.blob_threshold) scores.push_back(vd.scores[i].likelihood);
    }
    report(progress, "calibration", count, count);
    if (scores.size() < 100) return nullptr;
    return std::make_shared<const sbow::ScoreCalibration>(
        sbow::ScoreCalibration::FromScores(std::move(scores), kVerifiedScorerRevision));
  }
};

}  // namespace changedet
