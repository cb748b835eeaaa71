// evaluate_stream: the paper's protocol with the online detector (tasks as parts of a query
// stream), per-frame localization along a query traversal and relocalization after kidnaps;
// part of the changedet facade (changedet/changedet.hpp includes every part).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "changedet/facade/evaluate.hpp"
#include "changedet/facade/stream.hpp"

namespace changedet {

struct StreamEvaluationOptions {
  StreamOptions stream;        ///< the filter and the stream's settings
  EvaluationOptions tasks;     ///< the task evaluation's (run once with single-frame references, once with the stream's)
  /// Each task's query is pushed after this many preceding frames of its folder (the query
  /// traversal), so the filter has a past; its references then come from the posterior.
  int warmup_frames = 10;
  /// Along the whole query traversal: kidnaps (the stream jumps by >= kidnap_jump frames,
  /// unannounced) after settle_frames frames each; a kidnap is recovered when the top-1 is
  /// within radius again, counted up to max_recovery_frames.
  int kidnap_trials = 20;
  int kidnap_jump = 200;
  int settle_frames = 10;
  int relocalize_within = 5;   ///< the "relocalized within N frames" share's N
  int max_recovery_frames = 30;
  int max_frames = 0;          ///< traversal frames used (0 = all)
  std::uint64_t seed = 1;      ///< kidnap places
  bool run_tasks = true;       ///< false: localization along the traversal only
  void check() const {
    stream.check();
    CHANGEDET_CHECK(warmup_frames >= 0, "StreamEvaluationOptions.warmup_frames must be >= 0, got " << warmup_frames);
    CHANGEDET_CHECK(kidnap_trials >= 0 && kidnap_jump >= 1 && settle_frames >= 1 && relocalize_within >= 1 &&
                        max_recovery_frames >= relocalize_within && max_frames >= 0,
                    "StreamEvaluationOptions: bad kidnap settings");
    CHANGEDET_CHECK(tasks.radius_m > 0, "StreamEvaluationOptions.tasks.radius_m must be > 0");
  }
};

/// Localization of every frame of a query traversal, by the stream and by single frames.
struct StreamLocalizationStats {
  std::string traversal;      ///< where the frames came from
  std::string note;           ///< why a figure is missing
  int frames = 0;             ///< frames pushed
  int localizable = 0;        ///< frames with an allowed map frame within radius (the others are not scored)
  double top1 = NAN, top1_single = NAN;  ///< share of localizable frames whose top-1 lies within radius
  double median_error_m = NAN, median_error_single_m = NAN;  ///< top-1 error over localizable frames
  int lost = 0;               ///< frames the stream reported lost
  int kidnap_trials = 0;
  int relocalized_within = 0; ///< trials recovered within relocalize_within frames
  double relocalized_share = NAN;
  double median_frames_to_relocalize = NAN;
  int worst_frames_to_relocalize = 0;  ///< max over trials (max_recovery_frames + 1 = never)
  double ms_per_frame = 0, ms_localize = 0, ms_odometry = 0, ms_filter = 0;
  Json to_json() const {
    const auto num = [](double v) { return std::isfinite(v) ? Json(v) : Json(); };
    Json o = Json::object();
    o["traversal"] = traversal;
    if (!note.empty()) o["note"] = note;
    o["frames"] = frames;
    o["localizable"] = localizable;
    o["top1"] = num(top1);
    o["top1_single_frame"] = num(top1_single);
    o["median_error_m"] = num(median_error_m);
    o["median_error_single_frame_m"] = num(median_error_single_m);
    o["lost"] = lost;
    Json k = Json::object();
    k["trials"] = kidnap_trials;
    k["relocalized_within"] = relocalized_within;
    k["relocalized_share"] = num(relocalized_share);
    k["median_frames"] = num(median_frames_to_relocalize);
    k["worst_frames"] = worst_frames_to_relocalize;
    o["kidnap"] = k;
    Json ms = Json::object();
    ms["total"] = ms_per_frame;
    ms["localize"] = ms_localize;
    ms["odometry"] = ms_odometry;
    ms["filter"] = ms_filter;
    o["ms_per_frame"] = ms;
    return o;
  }
};

struct StreamEvaluationReport {
  StreamLocalizationStats localization;
  bool tasks_run = false;
  EvaluationReport single_frame;  ///< the tasks with each query's own top-R references (SPEC.md)
  EvaluationReport stream;        ///< the same tasks with references from the stream's posterior
  int warmup_frames = 0;
};

namespace stream_detail {

struct Traversal {
  std::string name;
  std::vector<std::string> images;
  std::vector<std::optional<Pose>> poses;
  int exclusion = 0;  // frames each side of frame i's own index left out (the map's own traversal)
  bool self = false;
};

// The query traversal of a dataset: pair mode's query/ with query_poses.txt, else the
// dataset's own sequence (loop closure: each frame's neighbours excluded as the tasks say).
inline Traversal traversal_of(const std::string& dataset_dir, int exclusion) {
  namespace fs = std::filesystem;
  Traversal t;
  const fs::path q = fs::path(dataset_dir) / "query", qp = fs::path(dataset_dir) / "query_poses.txt";
  std::error_code ec;
  if (fs::is_directory(q, ec) && fs::is_regular_file(qp, ec)) {
    t.name = q.string();
    t.images = list_image_files(q.string());
    const std::vector<Pose> poses = read_poses_file(qp.string());
    CHANGEDET_IO_CHECK(poses.size() == t.images.size(),
                       qp.string() << ": " << poses.size() << " poses for " << t.images.size() << " query images");
    for (const auto& p : poses) t.poses.push_back(p);
    return t;
  }
  const auto seq = Sequence::Open(dataset_dir);
  t.name = dataset_dir + " (the map's own frames)";
  t.self = true;
  t.exclusion = exclusion;
  for (std::size_t i = 0; i < seq->size(); ++i) {
    t.images.push_back(seq->frame(i).image_path);
    t.poses.push_back(seq->frame(i).pose);
  }
  return t;
}

inline double median_of(std::vector<double> v) {
  if (v.empty()) return NAN;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

}  // namespace stream_detail

/// Localization along a dataset's query traversal by the stream (and by single frames, from
/// the same observations), then kidnaps. A frame is localizable when some map frame it may
/// use lies within radius_m of its pose; without poses nothing is scored (note says so).
inline StreamLocalizationStats evaluate_stream_localization(const ChangeDetector& detector, const std::string& dataset_dir,
                                                           int exclusion, const StreamEvaluationOptions& options,
                                                           const ChangeDetector::Progress& progress = nullptr) {
  options.check();
  const stream_detail::Traversal tr = stream_detail::traversal_of(dataset_dir, exclusion);
  StreamLocalizationStats st;
  st.traversal = tr.name;
  std::size_t n = tr.images.size();
  if (options.max_frames > 0) n = std::min<std::size_t>(n, static_cast<std::size_t>(options.max_frames));
  if (tr.self) CHANGEDET_CHECK(n <= detector.size(), "evaluate_stream: the dataset has more frames than the map");
  std::vector<std::optional<Eigen::Vector3d>> map_centres;
  bool map_poses = true;
  for (const auto& f : detector.frames()) {
    map_centres.push_back(f.pose ? std::optional<Eigen::Vector3d>(f.pose->t) : std::nullopt);
    map_poses = map_poses && f.pose.has_value();
  }
  bool query_poses = true;
  for (std::size_t i = 0; i < n; ++i) query_poses = query_poses && tr.poses[i].has_value();
  const bool scored = map_poses && query_poses;
  if (!scored) st.note = "no poses for the map or the traversal: localization is not scored";
  const auto detect_for = [&](std::size_t i) {
    DetectOptions d;
    if (tr.self && tr.exclusion > 0) {
      d.exclude_frame = static_cast<int>(i);
      d.exclusion = tr.exclusion;
    }
    return d;
  };
  const double r2 = options.tasks.radius_m * options.tasks.radius_m;
  // Whether frame i can be localized at all, and the error of a given answer.
  std::vector<char> localizable(n, 0);
  if (scored)
    for (std::size_t i = 0; i < n; ++i) {
      const DetectOptions d = detect_for(i);
      for (std::size_t j = 0; j < map_centres.size() && !localizable[i]; ++j)
        localizable[i] = ChangeDetector::allowed_frame(static_cast<int>(j), d) &&
                         (*map_centres[j] - tr.poses[i]->t).squaredNorm() <= r2;
    }
  const auto error_m = [&](std::size_t i, int frame) { return (*map_centres[frame] - tr.poses[i]->t).norm(); };

  StreamOptions so = options.stream;
  so.detect_changes = false;
  std::vector<double> err_stream, err_single;
  int right_stream = 0, right_single = 0;
  double ms_total = 0, ms_loc = 0, ms_odo = 0, ms_filter = 0;
  int pushed = 0;
  const auto push = [&](DetectionStream& s, std::size_t i, double t) {
    StreamFrameOptions fo;
    fo.detect = detect_for(i);
    const StreamFrame f = s.push(read_image_file(tr.images[i], cv::IMREAD_COLOR), t, fo);
    ms_total += f.ms.at("total");
    ms_loc += f.ms.at("localize");
    ms_odo += f.ms.at("odometry");
    ms_filter += f.ms.at("filter");
    ++pushed;
    return f;
  };
  {
    DetectionStream s(detector, so);
    for (std::size_t i = 0; i < n; ++i) {
      const StreamFrame f = push(s, i, static_cast<double>(i));
      ++st.frames;
      st.lost += f.lost;
      if (ChangeDetector::Progress p = progress) p("stream localization", i + 1, n);
      if (!scored || !localizable[i]) continue;
      ++st.localizable;
      if (!f.localization.empty()) {
        const double e = error_m(i, f.localization.front().frame);
        err_stream.push_back(e);
        right_stream += e <= options.tasks.radius_m;
      }
      if (!f.observation.empty()) {
        const double e = error_m(i, f.observation.front().frame);
        err_single.push_back(e);
        right_single += e <= options.tasks.radius_m;
      }
    }
  }
  if (st.localizable > 0) {
    st.top1 = static_cast<double>(right_stream) / st.localizable;
    st.top1_single = static_cast<double>(right_single) / st.localizable;
    st.median_error_m = stream_detail::median_of(err_stream);
    st.median_error_single_m = stream_detail::median_of(err_single);
  }

  // Kidnaps: settle at a, jump to b (|b - a| >= kidnap_jump, b localizable), count frames
  // until the top-1 is right again.
  const std::size_t need = static_cast<std::size_t>(options.settle_frames + options.max_recovery_frames);
  if (options.kidnap_trials > 0 && scored && n > need + static_cast<std::size_t>(options.kidnap_jump)) {
    std::mt19937_64 rng(options.seed);
    std::vector<double> recover;
    DetectionStream s(detector, so);
    double t = 0;
    for (int trial = 0; trial < options.kidnap_trials; ++trial) {
      std::uniform_int_distribution<std::size_t> pick(0, n - need);
      std::size_t a = 0, b = 0;
      for (int attempt = 0; attempt < 10000 && a == b; ++attempt) {
        a = pick(rng), b = pick(rng);
        const std::size_t gap = a > b ? a - b : b - a;
        if (gap < static_cast<std::size_t>(options.kidnap_jump) || !localizable[b]) b = a;
      }
      if (b == a) break;  // no jump of that length lands on a localizable frame
      for (int k = 0; k < options.settle_frames; ++k) push(s, a + k, t += 1);
      int frames = options.max_recovery_frames + 1;
      for (int k = 0; k < options.max_recovery_frames; ++k) {
        const std::size_t i = b + k;
        const StreamFrame f = push(s, i, t += 1);
        if (localizable[i] && !f.localization.empty() && error_m(i, f.localization.front().frame) <= options.tasks.radius_m) {
          frames = k + 1;
          break;
        }
      }
      ++st.kidnap_trials;
      st.relocalized_within += frames <= options.relocalize_within;
      st.worst_frames_to_relocalize = std::max(st.worst_frames_to_relocalize, frames);
      recover.push_back(frames);
      if (ChangeDetector::Progress p = progress) p("kidnaps", trial + 1, options.kidnap_trials);
    }
    if (st.kidnap_trials > 0) {
      st.relocalized_share = static_cast<double>(st.relocalized_within) / st.kidnap_trials;
      st.median_frames_to_relocalize = stream_detail::median_of(recover);
    }
  } else if (options.kidnap_trials > 0) {
    st.note += std::string(st.note.empty() ? "" : "; ") + "no kidnaps: the traversal is too short for jumps of " +
               std::to_string(options.kidnap_jump) + " frames (or it has no poses)";
  }
  if (pushed > 0) {
    st.ms_per_frame = ms_total / pushed;
    st.ms_localize = ms_loc / pushed;
    st.ms_odometry = ms_odo / pushed;
    st.ms_filter = ms_filter / pushed;
  }
  return st;
}

/// The tasks as parts of a query stream: each task's query pushed after its preceding
/// warmup_frames frames (of the query's own folder, in name order) into a fresh stream with
/// the task's exclusion; its change references come from the posterior. Reported next to
/// the same tasks with single-frame references, and with the traversal's localization.
inline StreamEvaluationReport evaluate_stream(const ChangeDetector& detector, const eval::TaskSet& tasks,
                                              const std::string& dataset_dir, const StreamEvaluationOptions& options = {},
                                              const ChangeDetector::Progress& progress = nullptr) {
  options.check();
  StreamEvaluationReport rep;
  rep.warmup_frames = options.warmup_frames;
  rep.localization = evaluate_stream_localization(detector, dataset_dir, tasks.exclusion, options, progress);
  if (!options.run_tasks) return rep;
  rep.tasks_run = true;
  rep.single_frame = evaluate_tasks(detector, tasks, dataset_dir, options.tasks, progress);
  // Each task's preceding frames: the files before its query in the query's folder.
  std::map<std::string, std::vector<std::string>> listings;
  std::vector<std::vector<std::string>> warmups(tasks.tasks.size());
  for (std::size_t t = 0; t < tasks.tasks.size(); ++t) {
    const std::filesystem::path q = std::filesystem::path(dataset_dir) / tasks.tasks[t].query;
    const std::string dir = q.parent_path().string();
    if (!listings.count(dir)) listings[dir] = list_image_files(dir);
    const auto& files = listings[dir];
    const auto it = std::find(files.begin(), files.end(), q.string());
    const std::size_t at = it == files.end() ? 0 : static_cast<std::size_t>(it - files.begin());
    const std::size_t from = at >= static_cast<std::size_t>(options.warmup_frames) ? at - options.warmup_frames : 0;
    if (it != files.end()) warmups[t].assign(files.begin() + from, files.begin() + at);
  }
  EvaluationOptions eo = options.tasks;
  StreamOptions so = options.stream;
  so.detect_changes = false;
  eo.references = [&](std::size_t t, const cv::Mat& query, const DetectOptions& d) {
    StreamOptions task_options = so;
    task_options.detect = d;
    DetectionStream s(detector, task_options);
    double time = 0;
    for (const std::string& f : warmups[t]) s.push(read_image_file(f, cv::IMREAD_COLOR), time += 1);
    const StreamFrame last = s.push(query, time += 1);
    DetectOptions references_options = d;  // the task's exclusion, the map's R (not a sweep's largest)
    references_options.top_r = detector.options().localization.top_r;
    return s.references(last, references_options);
  };
  rep.stream = evaluate_tasks(detector, tasks, dataset_dir, eo, progress);
  return rep;
}

}  // namespace changedet
