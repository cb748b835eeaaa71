// changedet detect --map MAP --image IMG [--json FILE] [--overlay PNG] [--top R]
#include <filesystem>
#include <iostream>

#include <opencv2/imgcodecs.hpp>

#include "changedet/changedet.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

int run(const Args& a) {
  ChangeDetector det = ChangeDetector::load(a.get("map"), a.has("vocabulary") ? a.get("vocabulary") : std::string());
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
  std::string img_path = a.get("image");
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
    if (ts.exclusion > 0) {
      opt.exclude_frame = t.query_frame;
      opt.exclusion = ts.exclusion;
    }
    gt_boxes = t.changes;
  } else if (!a.has("image")) {
    throw UsageError("--image IMG (or --tasks FILE --task N) is required");
  }
  if (a.has("exclude-frame")) {
    opt.exclude_frame = a.get_int("exclude-frame");
    opt.exclusion = a.get_int("exclusion");
  }
  const cv::Mat img = read_image_file(img_path, cv::IMREAD_COLOR);
  if (!gt_boxes.empty()) eval::clip_boxes(gt_boxes, img.cols, img.rows);
  const DetectionResult r = det.detect(img, opt);

  Json out = Json::object();
  Json feats = Json::array();
  for (const auto& f : r.features) {
    Json j = Json::object();
    j["x"] = f.x;
    j["y"] = f.y;
    j["scale"] = f.scale;
    j["likelihood"] = f.likelihood;
    j["reference_frame"] = f.reference_frame;
    j["hamming"] = f.hamming;
    j["anomalous_motion"] = f.anomalous_motion;
    feats.push_back(j);
  }
  out["features"] = feats;
  Json regions = Json::array();
  for (const auto& g : r.regions) {
    Json j = Json::object();
    j["box"] = std::vector<double>{g.box.x0, g.box.y0, g.box.x1, g.box.y1};
    j["score"] = g.score;
    j["features"] = g.features;
    regions.push_back(j);
  }
  out["regions"] = regions;
  out["scorer"] = scorer_name(r.scorer);
  out["references"] = r.references;
  Json loc = Json::array();
  for (const auto& q : r.localization) {
    Json j = Json::object();
    j["frame"] = q.frame;
    j["distance"] = q.distance;
    loc.push_back(j);
  }
  out["localization"] = loc;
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
                    "--map MAP [--vocabulary FILE] (--image IMG | --tasks FILE --task N) [--json FILE] [--overlay PNG] [--top R] [--scorer NAME] "
                    "[--no-prior]",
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
                     {"exclusion", "E", "frames each side of --exclude-frame left out", "400", false}},
                    0,
                    {},
                    run});

}  // namespace
}  // namespace changedet::cli
