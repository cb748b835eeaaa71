// changedet detect --map MAP --image IMG [--json FILE] [--overlay PNG] [--top R]
// changedet detect --map MAP --stream SEQ --json-lines FILE   (the online detector)
#include <cstdint>
#include <filesystem>
#include <optional>
#include <iostream>
#include <sstream>

#include <opencv2/imgcodecs.hpp>

#include "changedet/changedet.hpp"
#include "cli.hpp"
#include "options_flags.hpp"
#include "sequence_flags.hpp"

namespace changedet::cli {
namespace {

// features, regions, scorer, references of a detection (detect --json and each stream line).
void put_detection(Json& out, const DetectionResult& r) {
  Json feats = Json::array();
  for (std::size_t i = 0; i < r.features.size(); ++i) {
    const auto& f = r.features[i];
    Json j = Json::object();
    j["x"] = f.x;
    j["y"] = f.y;
    j["scale"] = f.scale;
    j["likelihood"] = f.likelihood;
    j["reference_frame"] = f.reference_frame;
    j["hamming"] = f.hamming;
    j["anomalous_motion"] = f.anomalous_motion;
    // The calibrated false-alarm rate (maps built by this version, default scorer).
    if (!r.false_alarm.empty()) j["false_alarm"] = r.false_alarm[i];
    feats.push_back(j);
  }
  out["features"] = feats;
  Json regions = Json::array();
  for (const auto& g : r.regions) {
    Json j = Json::object();
    j["box"] = std::vector<double>{g.box.x0, g.box.y0, g.box.x1, g.box.y1};
    j["score"] = g.score;
    j["features"] = g.features;
    if (g.false_alarm >= 0) j["false_alarm"] = g.false_alarm;
    regions.push_back(j);
  }
  out["regions"] = regions;
  out["scorer"] = scorer_name(r.scorer);
  out["references"] = r.references;
  // Reference images the default scorer registered onto the query (0: features alone).
  if (r.scorer == Scorer::Verified) {
    out["registered_references"] = r.registered_references;
    if (r.registration_residual >= 0) out["registration_residual"] = r.registration_residual;
  }
}

// [{frame, <key>}] of the first `most` (frame, value) pairs.
template <class T, class Value>
Json frames_json(const std::vector<T>& items, const char* key, Value value, std::size_t most = SIZE_MAX) {
  Json out = Json::array();
  for (const auto& it : items) {
    if (out.size() >= most) break;
    Json j = Json::object();
    j["frame"] = it.frame;
    j[key] = value(it);
    out.push_back(j);
  }
  return out;
}

// --stream: one JSON object per frame, written to FILE atomically at the end ('-': stdout,
// a line as soon as its frame is done).
int run_stream(const Args& a, const ChangeDetector& det, const DetectOptions& opt) {
  if (!a.has("json-lines")) throw UsageError("--stream needs --json-lines FILE ('-' = stdout)");
  for (const char* other : {"image", "tasks", "task", "overlay", "json"})
    if (a.has(other)) throw UsageError(std::string("--stream does not take --") + other);
  StreamOptions so;
  so.detect = opt;
  so.detect_changes = !a.flag("localize-only");
  if (a.has("references")) {
    try {
      so.references = parse_stream_references(a.get("references"));
    } catch (const std::invalid_argument& e) {
      throw UsageError(std::string("--references: ") + e.what());
    }
  }
  if (a.has("no-odometry")) so.use_odometry = false;
  const auto seq = open_sequence(a.get("stream"), a);
  if (seq->empty()) throw IoError(a.get("stream") + ": the stream has no frames");
  if (seq->intrinsics() && seq->intrinsics()->valid()) so.camera = *seq->intrinsics();
  // The sequence's time stamps when they increase (folders without times: frame numbers).
  bool timed = true;
  for (std::size_t i = 1; i < seq->size() && timed; ++i) timed = seq->frame(i).timestamp > seq->frame(i - 1).timestamp;
  DetectionStream stream(det, so);
  const std::string path = a.get("json-lines");
  const bool to_stdout = path == "-";
  std::string text;
  Progress bar("detect --stream", seq->size());
  std::size_t lost = 0;
  double ms = 0;
  for (std::size_t i = 0; i < seq->size(); ++i) {
    const cv::Mat img = seq->load_image(i, cv::IMREAD_COLOR);
    const StreamFrame f = stream.push(img, timed ? std::optional<double>(seq->frame(i).timestamp) : std::nullopt);
    Json line = Json::object();
    line["index"] = static_cast<double>(f.index);
    line["timestamp"] = f.timestamp;
    line["image"] = seq->frame(i).image_path;
    line["localization"] = frames_json(f.localization, "weight", [](const FrameWeight& w) { return w.weight; });
    line["confidence"] = f.confidence;
    line["lost"] = f.lost;
    line["position"] = f.position;
    line["motion"] = to_string(f.motion);
    line["advance"] = f.advance;
    line["references_from_posterior"] = f.references_from_posterior;
    line["single_frame"] = frames_json(f.observation, "distance", [](const QueryResult& q) { return q.distance; }, 10);
    put_detection(line, f.detection);
    line["ms"] = timings_json(f.ms);
    const std::string s = line.dump() + "\n";
    if (to_stdout) std::cout << s << std::flush;
    else text += s;
    lost += f.lost;
    ms += f.ms.at("total");
    bar.update(i + 1);
  }
  bar.finish();
  if (!to_stdout) {
    write_file_atomically(path, text.data(), text.size());
    std::cout << path << ": " << seq->size() << " frames, " << lost << " lost, " << ms / seq->size()
              << " ms per frame\n";
  }
  return 0;
}

int run(const Args& a) {
  ChangeDetector det = ChangeDetector::load(a.get("map"), a.has("vocabulary") ? a.get("vocabulary") : std::string());
  const StaleCalibrationNote stale_note(det, a.get("map"), "detect");
  if (a.has("top")) {
    const int r = a.get_int("top");
    if (r < 1) throw UsageError("--top must be >= 1, got " + std::to_string(r));
    det.mutable_options().localization.top_r = r;
  }
  DetectOptions opt;
  opt.use_motion_prior = !a.flag("no-prior");
  if (a.has("scorer")) {
    try {
      opt.scorer = parse_scorer(a.get("scorer"));
    } catch (const std::invalid_argument& e) {
      throw UsageError(std::string("--scorer: ") + e.what());
    }
  }
  // --no-prior keeps its meaning with the default scorer: the paper's L without the prior.
  if (a.flag("no-prior") && !opt.scorer) opt.scorer = Scorer::PaperNoPrior;
  if (a.has("exclude-frame")) {
    opt.exclude_frame = a.get_int("exclude-frame");
    opt.exclusion = a.get_int("exclusion");
  }
  if (a.has("stream")) return run_stream(a, det, opt);
  for (const char* stream_only : {"json-lines", "localize-only", "references", "no-odometry", "topic", "pose-topic"})
    if (a.has(stream_only)) throw UsageError(std::string("--") + stream_only + " needs --stream");
  std::string img_path = a.get("image");
  std::optional<eval::Task> task_query;  // with --tasks: read as the task names it (an image, or a bag's message)
  std::vector<Box> gt_boxes;
  if (a.has("tasks")) {
    // One task of a tasks.json: its query, its exclusion, its ground-truth boxes.
    if (!a.has("task")) throw UsageError("--tasks needs --task N");
    if (a.has("image")) throw UsageError("give either --image or --tasks/--task");
    const eval::TaskSet ts = eval::TaskSet::Read(a.get("tasks"));
    const int k = a.get_int("task");
    if (k < 0 || k >= static_cast<int>(ts.tasks.size()))
      throw UsageError("--task " + std::to_string(k) + " out of range (the file has " +
                       std::to_string(ts.tasks.size()) + " tasks)");
    const auto& t = ts.tasks[k];
    img_path = std::filesystem::path(a.get("tasks")).parent_path().string() + "/" + t.query;
    task_query = t;
    if (ts.exclusion > 0) {
      opt.exclude_frame = t.query_frame;
      opt.exclusion = ts.exclusion;
    }
    gt_boxes = t.changes;
  } else if (!a.has("image")) {
    throw UsageError("--image IMG (or --tasks FILE --task N, or --stream SEQ) is required");
  }
  const cv::Mat img =
      task_query ? eval::TaskQueryReader(std::filesystem::path(a.get("tasks")).parent_path().string())
                       .read(*task_query, cv::IMREAD_COLOR)
                 : read_image_file(img_path, cv::IMREAD_COLOR);
  if (!gt_boxes.empty()) eval::clip_boxes(gt_boxes, img.cols, img.rows);
  const DetectionResult r = det.detect(img, opt);

  Json out = Json::object();
  put_detection(out, r);
  out["localization"] = frames_json(r.localization, "distance", [](const QueryResult& q) { return q.distance; });
  out["ms"] = timings_json(r.ms);

  if (a.has("overlay")) sbow::write_overlay_png(a.get("overlay"), img, r.features, gt_boxes, {}, r.regions);
  if (a.has("json")) out.write_file(a.get("json"));
  if (a.get("json") != "-") {
    std::cout << img_path << ": " << r.features.size() << " features scored against keyframes";
    for (int k : r.references) std::cout << " " << k;
    std::cout << " in " << r.ms.at("total") << " ms (scorer " << scorer_name(r.scorer) << ", " << r.regions.size()
              << " change regions)\n";
  }
  return 0;
}

const Register reg({"detect",
                    "per-feature change likelihoods of an image against a map; overlay picture",
                    "--map MAP [--vocabulary FILE] (--image IMG | --tasks FILE --task N | --stream SEQ --json-lines FILE) "
                    "[--json FILE] "
                    "[--overlay PNG] [--top R] [--scorer NAME] [--no-prior]",
                    {{"map", "MAP", "map file built by `changedet map build`", "", true},
                     {"vocabulary", "FILE", "the vocabulary file the map references (default: its file name beside the map)", "", false},
                     {"image", "IMG", "query image", "", false},
                     {"tasks", "FILE", "take the query, exclusion and boxes from this tasks.json ...", "", false},
                     {"task", "N", "... task number N (0-based)", "", false},
                     {"json", "FILE", "write features, regions, references and timings as JSON ('-' = stdout)", "", false},
                     {"overlay", "PNG", "write a heatmap of the likelihoods over the image", "", false},
                     {"top", "R", "reference images retrieved (default: the map's R)", "", false},
                     {"scorer", "NAME",
                      "verified (= default: geometry-verified, calibrated per query, pooled), paper (SPEC.md's L), "
                      "paper_noprior, random",
                      "", false},
                     {"no-prior", "", "the paper's L without the motion prior (= --scorer paper_noprior)", "", false},
                     {"exclude-frame", "F", "leave map frames near F out (loop-closure protocol)", "", false},
                     {"exclusion", "E", "frames each side of --exclude-frame left out", "400", false},
                     {"stream", "SEQ",
                      "the online detector over a stream (sequence folder, KITTI, Malaga, video): localization by a "
                      "filter over the map position, changes per frame",
                      "", false},
                     {"json-lines", "FILE", "with --stream: one JSON object per frame ('-' = stdout, as they come)", "",
                      false},
                     {"localize-only", "", "with --stream: localization only, no change scores", "", false},
                     {"references", "FROM",
                      "with --stream: change references: 'checked' (default: the frame's own top-R unless the "
                      "filter's posterior contradicts its top-1), 'posterior', 'single'",
                      "", false},
                     {"no-odometry", "", "with --stream: no visual odometry (the map's speed prior alone moves the belief)",
                      "", false},
                     kTopicOption,
                     kPoseTopicOption},
                    0,
                    {},
                    run});

}  // namespace
}  // namespace changedet::cli
