// changedet evaluate --dataset DIR [--tasks FILE] [--json FILE] [options]
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <memory>
#include <sstream>

#include "changedet/changedet.hpp"
#include "cli.hpp"
#include "options_flags.hpp"
#include "sequence_flags.hpp"

namespace changedet::cli {
namespace {

std::vector<int> parse_int_list(const std::string& s, const std::string& option) {
  std::vector<int> out;
  std::stringstream ss(s);
  std::string tok;
  while (std::getline(ss, tok, ',')) {
    char* end = nullptr;
    const long v = std::strtol(tok.c_str(), &end, 10);
    if (tok.empty() || *end != '\0' || v < 1 || v > 1000)
      throw UsageError("--" + option + ": expected a comma-separated list of integers in [1, 1000], got '" + s + "'");
    out.push_back(static_cast<int>(v));
  }
  return out;
}

int run(const Args& a) {
  const std::string dataset = a.get("dataset");
  // A ROS bag as the dataset: the map's frames come from it, the queries from the folder of
  // the tasks file (docs/bags.md).
  const bool bag = BagSequence::Detect(dataset) || Ros2BagSequence::Detect(dataset);
  if (bag && !a.has("tasks")) throw UsageError("--dataset " + dataset + " is a ROS bag: name the tasks with --tasks FILE");
  const std::string tasks_file = a.has("tasks") ? a.get("tasks") : dataset + "/tasks.json";
  const SequenceOptions sequence_options = sequence_options_from_args(a, dataset);
  const std::string query_dir = bag ? std::filesystem::absolute(tasks_file).parent_path().string() : dataset;
  const eval::TaskSet tasks = eval::TaskSet::Read(tasks_file);
  ChangeDetectorOptions opt = options_from_args(a);
  const bool custom = a.has("config") || a.has("set");
  if (a.flag("no-prior")) opt.learn_motion_prior = false;

  std::shared_ptr<const Vocabulary> vocabulary;
  if (a.has("vocabulary") && !a.has("map"))
    vocabulary = open_vocabulary_file(a.get("vocabulary"), &opt.bolcf.features);
  ChangeDetector det(opt);
  std::unique_ptr<StaleCalibrationNote> stale_note;  // said when evaluate ends without an error
  if (a.has("map")) {
    det = ChangeDetector::load(a.get("map"), a.has("vocabulary") ? a.get("vocabulary") : std::string(),
                               custom ? std::optional<ChangeDetectorOptions>(opt) : std::nullopt);
    stale_note = std::make_unique<StaleCalibrationNote>(det, a.get("map"), "evaluate");
  } else {
    const auto seq = Sequence::Open(dataset, sequence_options);
    if (vocabulary) det.set_vocabulary(vocabulary);
    Progress bar("map build", seq->size());
    const MapBuildStats st = det.build_map(*seq, [&](const std::string&, std::size_t d, std::size_t) { bar.update(d); });
    bar.finish();
    if (st.vocabulary_trained_on_map)
      std::cerr << "changedet evaluate: no --vocabulary given: BoLCF vocabulary trained on the map's own frames\n";
    if (a.has("save-map")) det.save(a.get("save-map"));
  }

  EvaluationOptions eo;
  if (bag) {
    eo.map_sequence = dataset;
    eo.map_sequence_options = sequence_options;
  }
  eo.radius_m = a.get_double("radius");
  if (eo.radius_m <= 0) throw UsageError("--radius must be > 0");
  if (a.has("max-tasks")) eo.max_tasks = a.get_int("max-tasks");
  if (a.has("sweep-r")) eo.sweep_r = parse_int_list(a.get("sweep-r"), "sweep-r");
  if (a.has("sweep-bits")) {
    eo.sweep_bits = parse_int_list(a.get("sweep-bits"), "sweep-bits");
    for (int b : eo.sweep_bits)
      if (b < 16 || b > 256) throw UsageError("--sweep-bits: B must be in [16, 256], got " + std::to_string(b));
  }
  if (a.has("scorers")) {
    std::stringstream ss(a.get("scorers"));
    std::string tok;
    while (std::getline(ss, tok, ',')) {
      if (!is_evaluation_scorer(tok))
        throw UsageError("--scorers: unknown scorer '" + tok +
                         "' (verified, default, paper, paper_noprior, random, flow_difference, median_background)");
      eo.scorers.push_back(tok);
    }
  }
  if (a.has("sweep-keyframe-step")) eo.sweep_keyframe_step = parse_int_list(a.get("sweep-keyframe-step"), "sweep-keyframe-step");
  for (const char* stream_only : {"warmup", "kidnaps"})
    if (a.has(stream_only) && !a.flag("stream")) throw UsageError(std::string("--") + stream_only + " needs --stream");
  // One bar per stage (evaluate, sweeps, stream localization, kidnaps).
  std::unique_ptr<Progress> bar;
  std::string bar_stage;
  const auto progress = [&](const std::string& stage, std::size_t d, std::size_t total) {
    if (!bar || stage != bar_stage) {
      if (bar) bar->finish();
      bar = std::make_unique<Progress>(stage, total);
      bar_stage = stage;
    }
    bar->update(d);
  };
  EvaluationReport rep;
  std::optional<StreamEvaluationReport> stream_rep;
  if (a.flag("stream")) {
    if (bag) throw UsageError("--stream reads the query traversal from a dataset folder, not a bag");
    StreamEvaluationOptions so;
    so.tasks = eo;
    if (a.has("warmup")) {
      so.warmup_frames = a.get_int("warmup");
      if (so.warmup_frames < 0) throw UsageError("--warmup must be >= 0");
    }
    if (a.has("kidnaps")) {
      so.kidnap_trials = a.get_int("kidnaps");
      if (so.kidnap_trials < 0) throw UsageError("--kidnaps must be >= 0");
    }
    stream_rep = evaluate_stream(det, tasks, dataset, so, progress);
    rep = stream_rep->single_frame;
  } else {
    rep = evaluate_tasks(det, tasks, query_dir, eo, progress);
  }
  if (bar) bar->finish();
  Json j = rep.to_json();
  if (stream_rep) {
    // The stream's figures beside the single-frame ones (which stay at the top level).
    Json s = Json::object();
    s["warmup_frames"] = stream_rep->warmup_frames;
    s["localization"] = stream_rep->localization.to_json();
    s["changes"] = stream_rep->stream.to_json();  // every key of the single-frame report
    j["stream"] = s;
  }
  j["dataset"] = dataset;
  j["parameters"] = det.options().to_json();
  if (a.has("json")) j.write_file(a.get("json"));
  if (a.get("json") != "-") {
    std::cout << std::fixed << std::setprecision(3) << "tasks " << rep.tasks << ", boxes " << rep.boxes << "\n"
              << "scorer " << rep.scorer << ": IAIR " << rep.iair << " (ideal " << rep.iair_ideal << ", x"
              << rep.iair / std::max(rep.iair_ideal, 1e-9) << "), AUC " << rep.auc << ", AP30 " << rep.ap30
              << ", AP50 " << rep.ap50 << "\n"
              << "paper scorer: IAIR " << rep.iair_paper << " (without motion prior " << rep.iair_without_motion_prior
              << ")\n"
              << "motion prior better in " << rep.prior_effect.better << "/" << rep.prior_effect.tasks
              << " tasks (share " << rep.prior_effect.better_share << ")\n"
              << "localization top1 " << rep.localization.top1 << " top2 " << rep.localization.top2 << " top5 "
              << rep.localization.top5 << " top10 " << rep.localization.top10 << ", median top-1 error "
              << rep.localization.median_top1_error_m << " m\n";
    for (const auto& [k, v] : rep.ms_per_query) std::cout << "ms per query, " << k << ": " << v << "\n";
    if (rep.scorers.size() > 1) {
      std::cout << "scorer              IAIR/ideal   median rank   AUC     AP30    AP50    best F1   ms\n";
      for (const auto& row : rep.scorers) {
        if (!row.available) {
          std::cout << std::left << std::setw(20) << row.name << std::right << "n/a: " << row.note << "\n";
          continue;
        }
        std::cout << std::left << std::setw(20) << row.name << std::right << std::setw(10)
                  << row.iair / std::max(row.iair_ideal, 1e-9) << std::setw(14) << row.median_box_rank << std::setw(8)
                  << row.auc << std::setw(8) << row.regions30.ap << std::setw(8) << row.regions50.ap << std::setw(10)
                  << row.regions30.best_f1 << std::setw(9) << row.ms << "\n";
      }
    }
    for (const auto& c : rep.calibration)
      std::cout << "false alarm <= " << c.alpha << ": static features " << c.static_rate << ", boxes found "
                << c.box_recall << "\n";
    for (const auto& [r, v] : rep.iair_vs_r) std::cout << "R " << r << ": IAIR " << v << "\n";
    for (const auto& row : rep.iair_vs_bits)
      std::cout << "B " << row.bits << ": IAIR " << row.iair << " (without motion prior " << row.iair_without_motion_prior
                << ")\n";
    for (const auto& row : rep.prior_effect_vs_keyframe_step)
      std::cout << "keyframe step " << row.step << ": motion prior better " << row.prior_effect.better << ", worse "
                << row.prior_effect.worse << ", equal " << row.prior_effect.equal << " (share "
                << row.prior_effect.better_share << "); IAIR " << row.iair << " (without motion prior "
                << row.iair_without_motion_prior << ")\n";
    if (stream_rep) {
      const StreamLocalizationStats& l = stream_rep->localization;
      const EvaluationReport& c = stream_rep->stream;
      std::cout << "stream over " << l.traversal << ": " << l.frames << " frames (" << l.localizable
                << " localizable), top1 " << l.top1 << " (single frame " << l.top1_single << "), median error "
                << l.median_error_m << " m (single frame " << l.median_error_single_m << " m), " << l.lost
                << " lost; kidnaps " << l.kidnap_trials << ": relocalized within 5 frames " << l.relocalized_within
                << ", median " << l.median_frames_to_relocalize << " frames, worst " << l.worst_frames_to_relocalize
                << "; " << l.ms_per_frame << " ms per frame (filter " << l.ms_filter << ")\n";
      if (!l.note.empty()) std::cout << "stream: " << l.note << "\n";
      std::cout << "stream references (" << stream_rep->warmup_frames << " frames before each query): scorer "
                << c.scorer << " IAIR " << c.iair << " (x" << c.iair / std::max(c.iair_ideal, 1e-9) << "), AUC " << c.auc
                << ", AP30 " << c.ap30 << ", AP50 " << c.ap50 << "; paper scorer IAIR " << c.iair_paper << "\n";
    }
    if (rep.sweep_frames_extracted > 0)
      std::cout << "sweeps: SBoW features of " << rep.sweep_frames_extracted << " map frames extracted, "
                << rep.sweep_ms / 1000 << " s\n";
  }
  return 0;
}

const Register reg({"evaluate",
                    "runs the paper's protocol on a dataset with tasks",
                    "--dataset DIR [--tasks FILE] [--json FILE] [--map MAP] [--config YAML] [--radius M] [--sweep-r LIST] "
                    "[--sweep-bits LIST] [--sweep-keyframe-step LIST] [--scorers LIST]",
                    {{"dataset", "DIR", "sequence folder with tasks.json (e.g. from `changedet simulate`)", "", true},
                     {"tasks", "FILE", "tasks file (default DIR/tasks.json)", "", false},
                     {"json", "FILE", "write the results as JSON ('-' = stdout)", "", false},
                     {"map", "MAP", "use this map instead of building one from DIR", "", false},
                     {"save-map", "MAP", "save the map built from DIR", "", false},
                     kConfigOption,
                     kSetOption,
                     {"vocabulary", "FILE", "BoLCF vocabulary from `changedet vocab train` (with --map: the file the map references)", "", false},
                     {"no-prior", "", "build without the motion prior", "", false},
                     {"radius", "M", "a retrieved frame within M metres of the query is correct", "10", false},
                     {"max-tasks", "N", "evaluate the first N tasks only", "", false},
                     {"stream", "",
                      "also run the online detector: localization along the query traversal (query/ with "
                      "query_poses.txt, else the dataset's own frames), kidnaps, and the tasks with references from "
                      "the stream's posterior (JSON key 'stream')",
                      "", false},
                     {"warmup", "N", "with --stream: frames pushed before each task's query (default 10)", "", false},
                     {"kidnaps", "N", "with --stream: kidnap trials along the traversal (default 20)", "", false},
                     {"sweep-r", "LIST", "also report IAIR for these R, e.g. 1,2,5,10", "", false},
                     {"scorers", "LIST",
                      "also compare these scorers on the same localization and points (JSON key scorers): verified, "
                      "default, paper, paper_noprior, random, flow_difference, median_background",
                      "", false},
                     {"sweep-bits", "LIST",
                      "also report IAIR with/without the motion prior for these B (16..256), e.g. 16,32,64,128,256; "
                      "same tasks and references, SBoW features re-extracted from DIR's images once",
                      "", false},
                     {"sweep-keyframe-step", "LIST",
                      "also report the motion-prior effect when references are every STEP-th frame, e.g. 1,2,5,10,20; "
                      "features of frames that are not map keyframes are extracted from DIR's images",
                      "", false},
                     {"topic", "T", "image topic when DIR is a ROS bag (queries: relative to the --tasks file)", "", false},
                     kPoseTopicOption},
                    0,
                    {},
                    run});

}  // namespace
}  // namespace changedet::cli
