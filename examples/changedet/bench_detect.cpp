// End-to-end `changedet bench` rows of issue #16, on a simulated 3000-frame route:
//   detect 640x480     ChangeDetector::detect per query (localize + extract + score + regions),
//                      median wall ms over the queries, concurrent_stages on (the default)
//                      against the one-stage-after-another path, alternating query by query
//   detect 1024x768    the same at 1024x768
//   map build 640x480  build_map ms per frame, with and without concurrent_stages
// The route (map traversal) and the queries (the second traversal of the simulator's pair
// mode, the same street later) are rendered first and not timed. The BoLCF vocabulary is
// trained once on frames spread over the route (as `vocab train` would) and given to both
// builds, so neither build times vocabulary training. CHANGEDET_BENCH_DATA=DIR keeps the
// rendered routes in DIR between runs (else a temporary folder, removed afterwards).
#include <sys/resource.h>
#include <sys/stat.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <sstream>
#include <thread>

#include <opencv2/core/utility.hpp>
#include <opencv2/imgcodecs.hpp>

#include "changedet/changedet.hpp"
#include "changedet/sim.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

struct RouteSpec {
  cv::Size size;
  int frames = 3000;
  int queries = 40;
};

// A rendered route: a sequence folder (images/, poses.txt, calib.txt) and query images with
// the map frame each is nearest to.
struct Route {
  std::string dir;
  std::vector<cv::Mat> queries;
  std::vector<int> nearest_frame;
  bool temporary = false;
  ~Route() {
    std::error_code ec;
    if (temporary) fs::remove_all(dir, ec);
  }
};

sim::Options route_options(const RouteSpec& spec) {
  sim::Options o;
  o.mode = sim::Mode::Pair;
  o.width = spec.size.width;
  o.height = spec.size.height;
  o.frames = spec.frames;
  o.seed = 5;
  return o;
}

std::unique_ptr<Route> render_route(const RouteSpec& spec) {
  auto route = std::make_unique<Route>();
  std::ostringstream name;
  name << "detect_route_" << spec.size.width << "x" << spec.size.height << "_" << spec.frames;
  const char* keep = std::getenv("CHANGEDET_BENCH_DATA");
  if (keep && *keep) {
    route->dir = (fs::path(keep) / name.str()).string();
  } else {
    std::string t = (fs::temp_directory_path() / (name.str() + ".XXXXXX")).string();
    CHANGEDET_RUNTIME(::mkdtemp(t.data()) != nullptr, "cannot make a temporary folder " << t);
    route->dir = t;
    route->temporary = true;
  }
  const sim::Simulator simulator(route_options(spec));
  const std::string stamp = route->dir + "/RENDERED";
  if (!fs::exists(stamp)) {
    fs::create_directories(route->dir + "/images");
    std::vector<Pose> poses(static_cast<std::size_t>(spec.frames));
    cv::parallel_for_(cv::Range(0, spec.frames), [&](const cv::Range& r) {
      for (int i = r.start; i < r.end; ++i) {
        const sim::RenderedFrame f = simulator.render(0, i);
        char file[32];
        std::snprintf(file, sizeof file, "/images/%06d.jpg", i);
        CHANGEDET_RUNTIME(cv::imwrite(route->dir + file, f.image, {cv::IMWRITE_JPEG_QUALITY, 95}),
                          "cannot write " << route->dir + file);
        poses[static_cast<std::size_t>(i)] = f.pose;
      }
    });
    write_poses_file(route->dir + "/poses.txt", poses);
    const CameraIntrinsics k = simulator.intrinsics();
    std::ofstream(route->dir + "/calib.txt") << std::setprecision(10) << k.fx << " " << k.fy << " " << k.cx << " "
                                             << k.cy << "\n";
    std::ofstream(stamp) << "ok\n";
  }
  // Queries: frames of the second traversal spread over the route (skipping its ends).
  std::vector<Eigen::Vector3d> map_positions;
  for (int i = 0; i < spec.frames; ++i) map_positions.push_back(simulator.pose(0, i).t);
  for (int q = 0; q < spec.queries; ++q) {
    const int frame = spec.frames / 20 + q * (spec.frames * 9 / 10) / std::max(1, spec.queries);
    route->queries.push_back(simulator.render(1, frame).image);
    const Eigen::Vector3d at = simulator.pose(1, frame).t;
    int best = 0;
    for (int i = 1; i < spec.frames; ++i)
      if ((map_positions[i] - at).squaredNorm() < (map_positions[best] - at).squaredNorm()) best = i;
    route->nearest_frame.push_back(best);
  }
  return route;
}

std::shared_ptr<const Vocabulary> route_vocabulary(const Sequence& seq, const ChangeDetectorOptions& o) {
  const auto extractor = LocalFeatureExtractor::Create(o.bolcf.features);
  VocabularyOptions vo = o.bolcf.vocabulary;
  vo.words = 1 << 18;
  // About as many descriptors as the default vocabulary's 1,081 frames give.
  vo.max_train_descriptors = 180000;
  return std::make_shared<const Vocabulary>(train_vocabulary(seq, *extractor, vo));
}

struct BuiltRoute {
  std::unique_ptr<Route> route;
  std::shared_ptr<const Vocabulary> vocabulary;
  ChangeDetector detector;
  double build_ms_per_frame = 0;
  MapBuildStats stats;
};

BuiltRoute build_route(const RouteSpec& spec) {
  BuiltRoute b;
  b.route = render_route(spec);
  const auto seq = Sequence::Open(b.route->dir);
  b.vocabulary = route_vocabulary(*seq, b.detector.options());
  b.detector.set_vocabulary(b.vocabulary);
  const auto t0 = Clock::now();
  b.stats = b.detector.build_map(*seq);
  b.build_ms_per_frame = ms_since(t0) / static_cast<double>(seq->size());
  return b;
}

double peak_rss_mb() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_maxrss) / 1024.0;
}

BenchRow bench_detect(const RouteSpec& spec, const std::string& name) {
  BuiltRoute b = build_route(spec);
  ChangeDetector& det = b.detector;
  det.detect(b.route->queries.front());  // warm-up: lazily built search structures
  std::vector<double> ours, baseline, localize, extract, score;
  int same = 0, top1 = 0;
  for (std::size_t q = 0; q < b.route->queries.size(); ++q) {
    DetectionResult r[2];
    for (int pass = 0; pass < 2; ++pass) {
      // Alternate which path goes first, so both see the same cache and load conditions.
      const bool concurrent = (pass == 0) == (q % 2 == 0);
      det.mutable_options().concurrent_stages = concurrent;
      const auto t0 = Clock::now();
      r[concurrent ? 1 : 0] = det.detect(b.route->queries[q]);
      (concurrent ? ours : baseline).push_back(ms_since(t0));
    }
    const DetectionResult& a = r[1];
    localize.push_back(a.ms.at("localize"));
    extract.push_back(a.ms.at("extract"));
    score.push_back(a.ms.at("score"));
    bool equal = a.references == r[0].references && a.features.size() == r[0].features.size();
    for (std::size_t i = 0; equal && i < a.features.size(); ++i) equal = a.features[i].likelihood == r[0].features[i].likelihood;
    same += equal;
    top1 += !a.localization.empty() && std::abs(a.localization.front().frame - b.route->nearest_frame[q]) <= 5;
  }
  det.mutable_options().concurrent_stages = true;
  BenchRow row;
  row.name = name;
  row.ms = median(ours);
  row.baseline = "stages one after another";
  row.baseline_ms = median(baseline);
  std::ostringstream note;
  note << std::fixed << std::setprecision(1) << det.size() << "-frame map (" << det.keyframes().size() << " keyframes, "
       << b.vocabulary->size() << "-word vocabulary), " << b.route->queries.size()
       << " queries of a later traversal, " << std::thread::hardware_concurrency()
       << " hardware threads; median ms localize " << median(localize) << ", extract " << median(extract) << ", score "
       << median(score) << "; identical results " << same << "/" << b.route->queries.size()
       << ", top-1 within 5 frames " << top1 << "/" << b.route->queries.size() << "; peak RSS " << std::setprecision(0)
       << peak_rss_mb() << " MB";
  row.note = note.str();
  return row;
}

BenchRow bench_detect_640(bool quick) {
  return bench_detect(quick ? RouteSpec{cv::Size(320, 240), 120, 4} : RouteSpec{cv::Size(640, 480), 3000, 40},
                      "detect 640x480");
}
BenchRow bench_detect_1024(bool quick) {
  return bench_detect(quick ? RouteSpec{cv::Size(400, 300), 120, 4} : RouteSpec{cv::Size(1024, 768), 3000, 40},
                      "detect 1024x768");
}

BenchRow bench_map_build(bool quick) {
  const RouteSpec spec = quick ? RouteSpec{cv::Size(320, 240), 120, 1} : RouteSpec{cv::Size(640, 480), 3000, 1};
  const auto route = render_route(spec);
  const auto seq = Sequence::Open(route->dir);
  ChangeDetectorOptions o;
  const auto vocabulary = route_vocabulary(*seq, o);
  double ms[2] = {0, 0};
  std::map<std::string, double> stage_ms;
  for (int concurrent = 1; concurrent >= 0; --concurrent) {
    o.concurrent_stages = concurrent == 1;
    ChangeDetector det(o);
    det.set_vocabulary(vocabulary);
    const auto t0 = Clock::now();
    const MapBuildStats st = det.build_map(*seq);
    ms[concurrent] = ms_since(t0) / static_cast<double>(seq->size());
    if (concurrent) stage_ms = st.ms;
  }
  BenchRow row;
  row.name = "map build 640x480";
  row.ms = ms[1];
  row.baseline = "stages one after another";
  row.baseline_ms = ms[0];
  std::ostringstream note;
  note << std::fixed << std::setprecision(1) << seq->size() << " frames " << spec.size.width << "x" << spec.size.height
       << ", ms per frame (" << 1000.0 / ms[1] << " frames/s; baseline " << 1000.0 / ms[0]
       << "), vocabulary given (" << vocabulary->size() << " words); stage ms of ours:";
  for (const auto& [stage, v] : stage_ms) note << " " << stage << " " << std::setprecision(0) << v;
  row.note = note.str();
  return row;
}

const RegisterBench reg_detect_640("detect 640x480", bench_detect_640);
const RegisterBench reg_detect_1024("detect 1024x768", bench_detect_1024);
const RegisterBench reg_map_build("map build 640x480", bench_map_build);

}  // namespace
}  // namespace changedet::cli
