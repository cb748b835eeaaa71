// The paper's evaluation protocol over a built map; part of the changedet facade (changedet/changedet.hpp includes every part).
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
#include "changedet/facade/detector.hpp"
#include "changedet/image_difference.hpp"

namespace changedet {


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
  /// Where the map's frame images are for these two sweeps and the image baselines of
  /// `scorers` (anything Sequence::Open reads,
  /// holding the map's frames in order); "" = the dataset folder.
  std::string map_sequence;
  SequenceOptions map_sequence_options;  ///< how map_sequence is opened (a ROS bag's topics)
  eval::RankOptions rank;
  /// Scorers compared on the same localization and the same feature points, reported in
  /// EvaluationReport::scorers: "verified" (= "default"), "paper", "paper_noprior",
  /// "random", "flow_difference", "median_background" (docs/scoring.md). The detector's own
  /// scorer (options().scorer_kind) is always evaluated and is the report's top-level one.
  std::vector<std::string> scorers;
  imgdiff::DifferenceOptions difference;  ///< smoothing of the image-difference baselines
  /// median_background needs a map of one static viewpoint (imgdiff::is_static_viewpoint)
  /// from up to this many evenly spaced map frames.
  int background_frames = 60;
  /// Where each task's change references come from: unset, the task's own single-frame
  /// top-R (SPEC.md); set, this function of (task index, query image, the task's detect
  /// options), e.g. a DetectionStream's posterior after the task's preceding frames
  /// (evaluate_stream). Called from several threads at once.
  std::function<std::vector<int>(std::size_t, const cv::Mat&, const DetectOptions&)> references;
};

/// One scorer's figures in EvaluationReport::scorers (QUALITY.md's measures).
struct ScorerRow {
  std::string name;
  bool available = true;   ///< false: not computable here (`note` says why)
  std::string note;
  double iair = 0, iair_ideal = 0, median_box_rank = 0, auc = 0;
  eval::RegionMetrics regions30, regions50;  ///< region AP etc. at IoU 0.3 and 0.5
  double ms = 0;           ///< mean scoring time per query (the image baselines: with reading and flow)
  Json to_json() const {
    Json o = Json::object();
    o["name"] = name;
    o["available"] = available;
    if (!note.empty()) o["note"] = note;
    const auto num = [](double v) { return std::isfinite(v) ? Json(v) : Json(); };
    o["iair"] = num(iair);
    o["iair_ideal"] = num(iair_ideal);
    o["iair_over_ideal"] = num(iair_ideal > 0 ? iair / iair_ideal : NAN);
    o["median_box_rank"] = num(median_box_rank);
    o["auc"] = num(auc);
    o["ap30"] = num(regions30.ap);
    o["ap50"] = num(regions50.ap);
    o["best_f1"] = num(regions30.best_f1);
    o["best_f1_threshold"] = num(regions30.best_f1_threshold);
    o["regions"] = regions30.regions;
    o["ms"] = num(ms);
    return o;
  }
};

struct TaskOutcome {
  int query_frame = 0;
  std::string query;
  std::vector<int> retrieved;      ///< top-R frames
  std::vector<int> references;     ///< keyframes used
  double iair_with_prior = 0, iair_without_prior = 0;  ///< the paper scorer's
  double iair = 0;                 ///< the selected scorer's, this task ranked alone
  std::size_t regions = 0;         ///< the selected scorer's regions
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

/// How the default scorer's calibrated false-alarm rate holds on a dataset: at a threshold
/// alpha, the share of features outside every GT box (static) with false_alarm <= alpha
/// (ideally about alpha) and the share of GT boxes holding such a feature.
struct CalibrationRow {
  double alpha = 0;
  double static_rate = 0;
  double box_recall = 0;
  Json to_json() const {
    Json o = Json::object();
    const auto num = [](double v) { return std::isfinite(v) ? Json(v) : Json(); };
    o["alpha"] = alpha;
    o["static_rate"] = num(static_rate);
    o["box_recall"] = num(box_recall);
    return o;
  }
};

struct EvaluationReport {
  int tasks = 0;
  int boxes = 0;
  int boxes_dropped = 0;          ///< boxes outside the image after clipping
  std::string scorer;             ///< the selected scorer (the detector's), whose figures follow
  double iair = 0;                ///< the selected scorer's merged-rank IAIR
  double iair_ideal = 0;          ///< n / H_n for the n boxes
  double auc = 0, ap30 = 0, ap50 = 0, median_box_rank = 0;  ///< the selected scorer's
  double iair_paper = 0;          ///< the paper scorer with the motion prior (the sweeps' scorer), SPEC.md's points
  double probe_points_per_query = 0;  ///< points added to each query's features for `scorers` (mean)
  double iair_without_motion_prior = 0;  ///< the paper scorer without it
  std::vector<ScorerRow> scorers;        ///< the selected scorer first, then EvaluationOptions::scorers
  /// The default scorer's false-alarm rates at alpha 0.1, 0.01, 0.001 (empty when the map has
  /// no calibration).
  std::vector<CalibrationRow> calibration;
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
    const auto num = [](double v) { return std::isfinite(v) ? Json(v) : Json(); };
    j["scorer"] = scorer;
    j["iair"] = num(iair);
    j["iair_ideal"] = num(iair_ideal);
    j["auc"] = num(auc);
    j["ap30"] = num(ap30);
    j["ap50"] = num(ap50);
    j["median_box_rank"] = num(median_box_rank);
    j["iair_paper"] = num(iair_paper);
    j["iair_without_motion_prior"] = num(iair_without_motion_prior);
    Json sc = Json::array();
    for (const auto& row : scorers) sc.push_back(row.to_json());
    j["scorers"] = sc;
    Json cal = Json::array();
    for (const auto& row : calibration) cal.push_back(row.to_json());
    j["calibration"] = cal;
    j["probe_points_per_query"] = probe_points_per_query;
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
      o["iair"] = num(t.iair);
      o["iair_paper"] = num(t.iair_with_prior);
      o["iair_without_motion_prior"] = num(t.iair_without_prior);
      o["regions"] = t.regions;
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

// Runs fn(i) for i in [0, n) with cv::parallel_for_; after the first exception the remaining
// indices are skipped and it is rethrown (so a throwing progress callback stops the work).
template <class Fn>
void parallel_for_each_index(std::size_t n, Fn&& fn) {
  std::mutex mutex;
  std::exception_ptr error;
  std::atomic<bool> failed{false};
  cv::parallel_for_(cv::Range(0, static_cast<int>(n)), [&](const cv::Range& range) {
    for (int i = range.start; i < range.end && !failed; ++i) {
      try {
        fn(static_cast<std::size_t>(i));
      } catch (...) {
        std::lock_guard<std::mutex> lock(mutex);
        if (!error) error = std::current_exception();
        failed = true;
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

inline std::vector<eval::ScoredRegion> to_scored(const std::vector<sbow::ChangeRegion>& r) {
  std::vector<eval::ScoredRegion> out;
  out.reserve(r.size());
  for (const auto& g : r) out.push_back({g.box, g.score, g.features});
  return out;
}

// What evaluate_tasks computes per scorer and task.
struct ScorerRun {
  std::string name;
  std::optional<Scorer> feature_scorer;  // unset: an image-difference baseline
  bool available = true;
  std::string note;
  std::vector<std::vector<eval::ScoredFeature>> features;
  std::vector<std::vector<eval::ScoredRegion>> regions;
  std::vector<double> ms;
};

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
  std::vector<cv::Size> query_sizes(n);
  std::vector<std::size_t> probe_counts(n, 0);
  // The default scorer's calibrated false-alarm rates, per task and point (query pixels).
  std::vector<std::vector<eval::ScoredFeature>> false_alarms(n);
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
  // The scorers to compare: the detector's own first, then the requested ones, once each.
  std::vector<eval_detail::ScorerRun> runs;
  {
    std::vector<std::string> names{scorer_name(detector.options().scorer_kind)};
    for (const std::string& name : options.scorers) {
      const std::string canonical = name == "default" ? scorer_name(Scorer::Verified) : name;
      CHANGEDET_CHECK(is_evaluation_scorer(canonical), "evaluate_tasks: unknown scorer '" << name << "'");
      if (std::find(names.begin(), names.end(), canonical) == names.end()) names.push_back(canonical);
    }
    for (const std::string& name : names) {
      eval_detail::ScorerRun run;
      run.name = name;
      if (name != "flow_difference" && name != "median_background") run.feature_scorer = parse_scorer(name);
      run.features.resize(n);
      run.regions.resize(n);
      run.ms.assign(n, 0.0);
      runs.push_back(std::move(run));
    }
  }
  options.difference.check();
  CHANGEDET_CHECK(options.background_frames >= 1, "evaluate_tasks: background_frames must be >= 1, got "
                                                       << options.background_frames);
  // The image baselines read the map's frames.
  const bool need_images = std::any_of(runs.begin(), runs.end(), [](const auto& r) { return !r.feature_scorer; });
  std::unique_ptr<Sequence> map_images;
  cv::Mat background;
  if (need_images) {
    const std::string seq_path = options.map_sequence.empty() ? dataset_dir : options.map_sequence;
    map_images = Sequence::Open(seq_path, options.map_sequence.empty() ? SequenceOptions{} : options.map_sequence_options);
    CHANGEDET_RUNTIME(map_images->size() == detector.size(),
                      "evaluate_tasks: the image baselines read the map's images from "
                          << seq_path << ", which holds " << map_images->size() << " frames; the map has "
                          << detector.size());
    CHANGEDET_RUNTIME(map_images->kind() != "video",
                      "evaluate_tasks: the image baselines need the map's frames as images, not a video (" << seq_path
                                                                                                           << ")");
    for (auto& run : runs) {
      if (run.name != "median_background") continue;
      std::vector<cv::Mat> frames;
      const std::size_t count = std::min<std::size_t>(detector.size(), options.background_frames);
      for (std::size_t k = 0; k < count; ++k)
        frames.push_back(imgdiff::to_grey(map_images->load_image(k * detector.size() / count), "map frame"));
      background = imgdiff::median_background(frames);
      double mean_difference = 0;
      if (!imgdiff::is_static_viewpoint(frames, background, 12.0, &mean_difference)) {
        run.available = false;
        std::ostringstream os;
        os.precision(3);
        os << "the map is not one static viewpoint (mean |frame - median| " << mean_difference << " grey levels > 12)";
        run.note = os.str();
      }
    }
  }
  std::atomic<std::size_t> done{0};
  std::mutex progress_mutex;
  const eval::TaskQueryReader query_reader(dataset_dir);
  eval_detail::parallel_for_each_index(n, [&](std::size_t ti) {
    const eval::Task& task = tasks.tasks[ti];
    cv::Mat img;
    try {
      img = query_reader.read(task, cv::IMREAD_COLOR);
    } catch (const IoError& e) {
      throw IoError(std::string(e.what()) + " (the query image of task " + std::to_string(ti) + ")");
    }
    query_sizes[ti] = img.size();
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
    const std::vector<int> refs = options.references ? options.references(ti, img, d) : detector.references_for(top, d);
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
    // Scores are in map pixels (a query of another size was resized); boxes in the query's.
    std::vector<sbow::ChangeRegion> no_regions;
    const auto in_query_pixels = [&](std::vector<sbow::FeatureScore> sc) {
      detector.to_query_pixels(img.size(), sc, no_regions);
      return eval_detail::to_scored(sc);
    };
    const auto s_with = detector.score_loaded(q, ref_features, true);
    auto t3 = std::chrono::steady_clock::now();
    const auto s_without = detector.score_loaded(q, ref_features, false);
    with[ti] = in_query_pixels(s_with);
    without[ti] = in_query_pixels(s_without);
    for (std::size_t k = 0; k < options.sweep_r.size(); ++k) {
      std::vector<QueryResult> sub(loc.begin(), loc.begin() + std::min<std::size_t>(loc.size(), options.sweep_r[k]));
      by_r[k][ti] = in_query_pixels(detector.score_loaded(q, loaded(detector.references_for(sub, d)), true));
    }
    // Every compared scorer on the same localization, references and points: the query's
    // features and the probe points of the verified scorer.
    const auto tv = std::chrono::steady_clock::now();
    const cv::Mat work = detector.to_map_size(img);
    std::optional<std::vector<imgdiff::ChangeBlob>> blobs;
    std::vector<float> added_evidence;
    sbow::VerifiedDetection verified =
        detector.verified_detection(work, q, ref_features, true, &blobs, nullptr, nullptr, &added_evidence);
    const double verified_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - tv).count();
    const sbow::ImageFeatures& points = verified.points;
    probe_counts[ti] = verified.probes;
    for (auto& run : runs) {
      if (!run.available) continue;
      const auto ts = std::chrono::steady_clock::now();
      std::vector<sbow::FeatureScore> sc;
      Scorer grouping = Scorer::Paper;  // anything but Verified: standardized before grouping
      double extra_ms = 0;
      if (run.feature_scorer == Scorer::Verified) {
        sc = verified.scores;
        grouping = Scorer::Verified;
        extra_ms = verified_ms;
        const std::vector<float> fa = detector.false_alarms(sc);
        if (!fa.empty()) {
          std::vector<sbow::FeatureScore> at = sc;
          for (std::size_t i = 0; i < at.size(); ++i) at[i].likelihood = fa[i];
          false_alarms[ti] = in_query_pixels(at);
        }
      } else if (run.feature_scorer) {
        sc = detector.score_features(points, ref_features, *run.feature_scorer);
        grouping = *run.feature_scorer;
      } else {
        cv::Mat diff;
        if (run.name == "flow_difference") {
          std::vector<cv::Mat> ref_images;
          for (std::size_t r = 0; r < refs.size() && r < 3; ++r)
            ref_images.push_back(map_images->load_image(static_cast<std::size_t>(refs[r])));
          if (!ref_images.empty()) diff = imgdiff::flow_difference(work, ref_images, options.difference);
        } else {
          diff = imgdiff::background_difference(work, background, options.difference);
        }
        std::vector<cv::Point2f> pts;
        for (const auto& k : points.keypoints) pts.emplace_back(k.x, k.y);
        const std::vector<float> v = diff.empty() ? std::vector<float>(pts.size(), 0.f) : imgdiff::sample(diff, pts);
        sc.resize(points.size());
        for (std::size_t i = 0; i < points.size(); ++i) {
          sc[i].x = points.keypoints[i].x;
          sc[i].y = points.keypoints[i].y;
          sc[i].scale = points.keypoints[i].scale;
          sc[i].likelihood = v[i];
        }
      }
      std::vector<sbow::ChangeRegion> regions = detector.rank_regions(
          sc, grouping, !ref_features.empty(), grouping == Scorer::Verified && blobs ? &*blobs : nullptr,
          grouping == Scorer::Verified ? &added_evidence : nullptr);
      detector.to_query_pixels(img.size(), sc, regions);
      run.features[ti] = eval_detail::to_scored(sc);
      run.regions[ti] = eval_detail::to_scored(regions);
      run.ms[ti] = extra_ms + std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - ts).count();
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
  rep.iair_paper = merged.iair;
  rep.iair_without_motion_prior = merged_without.iair;
  rep.iair_ideal = eval::ideal_iair(merged.boxes);
  for (std::size_t t = 0; t < n; ++t) rep.probe_points_per_query += double(probe_counts[t]) / std::max<std::size_t>(1, n);
  for (const auto& run : runs) {
    ScorerRow row;
    row.name = run.name;
    row.available = run.available;
    row.note = run.note;
    row.iair_ideal = rep.iair_ideal;
    if (run.available) {
      const auto ranks = eval::merged_rank_iair(run.features, boxes, options.rank);
      row.iair = ranks.iair;
      row.median_box_rank = eval::median_box_rank(ranks);
      row.auc = eval::feature_auc(run.features, boxes);
      row.regions30 = eval::region_metrics(run.regions, boxes, 0.3);
      row.regions50 = eval::region_metrics(run.regions, boxes, 0.5);
      for (double v : run.ms) row.ms += v / std::max<std::size_t>(1, n);
    } else {
      row.iair = row.median_box_rank = row.auc = NAN;
      row.regions30.ap = row.regions50.ap = row.regions30.best_f1 = row.regions30.best_f1_threshold = NAN;
    }
    rep.scorers.push_back(row);
  }
  if (std::any_of(false_alarms.begin(), false_alarms.end(), [](const auto& v) { return !v.empty(); })) {
    for (double alpha : {0.1, 0.01, 0.001}) {
      CalibrationRow row;
      row.alpha = alpha;
      std::size_t statics = 0, alarms = 0, found = 0, total = 0;
      for (std::size_t t = 0; t < n; ++t) {
        for (const auto& f : false_alarms[t]) {
          const bool inside = std::any_of(boxes[t].begin(), boxes[t].end(), [&](const Box& b) { return b.contains(f.x, f.y); });
          if (inside) continue;
          ++statics;
          alarms += f.likelihood <= alpha;
        }
        for (const Box& b : boxes[t]) {
          ++total;
          found += std::any_of(false_alarms[t].begin(), false_alarms[t].end(),
                               [&](const auto& f) { return f.likelihood <= alpha && b.contains(f.x, f.y); });
        }
      }
      row.static_rate = statics ? double(alarms) / statics : NAN;
      row.box_recall = total ? double(found) / total : NAN;
      rep.calibration.push_back(row);
    }
  }
  {
    const ScorerRow& selected = rep.scorers.front();
    rep.scorer = selected.name;
    rep.iair = selected.iair;
    rep.auc = selected.auc;
    rep.ap30 = selected.regions30.ap;
    rep.ap50 = selected.regions50.ap;
    rep.median_box_rank = selected.median_box_rank;
  }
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
      const auto seq = Sequence::Open(seq_path, options.map_sequence.empty() ? SequenceOptions{} : options.map_sequence_options);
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
        sbow::quantize_keypoints(e.features);  // as a map's keyframes are kept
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
        std::vector<sbow::ChangeRegion> none;
        auto sw = detector.score_loaded(query_of(t), refs, true);
        auto swo = detector.score_loaded(query_of(t), refs, false);
        detector.to_query_pixels(query_sizes[t], sw, none);
        detector.to_query_pixels(query_sizes[t], swo, none);
        w[t] = eval_detail::to_scored(sw);
        wo[t] = eval_detail::to_scored(swo);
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
    outcomes[t].iair = eval::task_iair(runs.front().features[t], boxes[t], options.rank);
    outcomes[t].regions = runs.front().regions[t].size();
    outcomes[t].top1_error_m = rep.localization.top1_error_m[t];
    outcomes[t].top1_correct =
        !ranked[t].empty() && eval::is_correct_localization(tasks.tasks[t], ranked[t][0], map_poses, exclusion, options.radius_m);
    for (const auto& [k, v] : ms[t]) rep.ms_per_query[k] += v / std::max<std::size_t>(1, n);
  }
  rep.per_task = std::move(outcomes);
  return rep;
}

}  // namespace changedet
