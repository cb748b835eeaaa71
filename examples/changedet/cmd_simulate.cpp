// changedet simulate --out DIR [--frames N] [--seed S] [--size WxH] [--mode loop|pair] [--shadows on|off|default] ...
#include <chrono>
#include <cstdio>
#include <iostream>

#include "changedet/core.hpp"
#include "changedet/sim.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

void parse_size(const std::string& s, int& w, int& h) {
  const auto x = s.find('x');
  if (x == std::string::npos) throw UsageError("--size: expected WxH, e.g. 1024x768, got '" + s + "'");
  char* end = nullptr;
  const long a = std::strtol(s.substr(0, x).c_str(), &end, 10);
  const bool ok_a = end && *end == '\0' && x > 0;
  const long b = std::strtol(s.substr(x + 1).c_str(), &end, 10);
  const bool ok_b = end && *end == '\0' && x + 1 < s.size();
  if (!ok_a || !ok_b || a < 16 || b < 16 || a > 8192 || b > 8192)
    throw UsageError("--size: expected WxH with 16 <= W, H <= 8192, got '" + s + "'");
  w = static_cast<int>(a);
  h = static_cast<int>(b);
}

int run(const Args& a) {
  sim::Options o;
  o.frames = a.get_int("frames");
  if (o.frames < 1) throw UsageError("--frames: must be >= 1, got " + a.get("frames"));
  {
    const std::string s = a.get("seed");
    char* end = nullptr;
    const unsigned long long v = std::strtoull(s.c_str(), &end, 10);
    if (s.empty() || *end != '\0' || s[0] == '-') throw UsageError("--seed: expected a non-negative integer, got '" + s + "'");
    o.seed = v;
  }
  parse_size(a.get("size"), o.width, o.height);
  // fx = fy = 795 at 1024 wide (Malaga's rectified camera); other sizes keep the field of view.
  if (a.has("fx")) {
    o.fx = o.fy = a.get_double("fx");
  } else {
    o.fx = o.fy = 795.0 * o.width / 1024.0;
  }
  try {
    o.mode = sim::mode_from_string(a.get("mode"));
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("--mode: ") + e.what());
  }
  o.image_format = a.get("format");
  if (o.image_format != "png" && o.image_format != "jpg") throw UsageError("--format: expected png or jpg, got '" + o.image_format + "'");
  o.speed = a.get_double("speed");
  o.fps = a.get_double("fps");
  o.noise_sigma = a.get_double("noise");
  o.exclusion = a.get_int("exclusion");
  o.task_step = a.get_int("task-step");
  o.parked_cars = a.get_int("parked");
  o.moving_cars = a.get_int("cars");
  o.pedestrians = a.get_int("pedestrians");
  // cast sun shadows: the built-in lighting cycle as it is (default), or with shadows
  // switched on or off in every traversal / lap
  const std::string shadows = a.get("shadows");
  if (shadows != "default" && shadows != "on" && shadows != "off")
    throw UsageError("--shadows: expected on, off or default, got '" + shadows + "'");
  if (shadows != "default") {
    o.lighting = sim::default_lighting();
    for (auto& l : o.lighting) l.shadows = shadows == "on";
  }
  const std::string out = a.get("out");
  const auto t0 = std::chrono::steady_clock::now();
  sim::Simulator simulator(o);
  const double setup = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  Progress bar("simulate", static_cast<std::size_t>(simulator.traversals()) * o.frames);
  const sim::SimulationStats st = simulator.write(out, [&](std::size_t done, std::size_t) { bar.update(done); });
  bar.finish();
  Json j = Json::object();
  j["out"] = out;
  j["mode"] = sim::to_string(o.mode);
  j["shadows"] = shadows;
  j["frames"] = st.frames;
  j["traversals"] = st.traversals;
  j["tasks"] = st.tasks;
  j["change_boxes"] = st.change_boxes;
  j["loop_closures"] = st.loop_closures;
  j["route_length_m"] = st.route_length;
  j["path_length_m"] = st.path_length;
  j["seconds"] = st.seconds + setup;
  j["setup_seconds"] = setup;
  j["render_ms_per_frame"] = st.render_ms;
  j["bytes"] = static_cast<double>(st.bytes);
  if (a.has("json")) {
    j.write_file(a.get("json"));
    if (a.get("json") == "-") return 0;
  }
  std::printf("%s: %d frames (%d traversal%s, %s), %d tasks with %d change boxes, %d loop-closure frames\n", out.c_str(),
              st.frames, st.traversals, st.traversals == 1 ? "" : "s", sim::to_string(o.mode).c_str(), st.tasks,
              st.change_boxes, st.loop_closures);
  std::printf("  route %.0f m per lap, drove %.0f m; %.1f s (%.1f s world setup), %.1f ms render per frame, %.1f MB\n",
              st.route_length, st.path_length, st.seconds + setup, setup, st.render_ms, st.bytes / 1e6);
  return 0;
}

const Register reg({"simulate",
                    "writes a ground-truthed street-scene dataset (images, poses, calib, objects.json, tasks.json)",
                    "--out DIR [--frames N] [--seed S] [--size WxH] [--mode loop|pair] [--format png|jpg] [--shadows on|off|default]",
                    {{"out", "DIR", "output folder (created)", "", true},
                     {"frames", "N", "frames per traversal", "3000", false},
                     {"seed", "S", "random seed (world, objects, jitter, noise)", "1", false},
                     {"size", "WxH", "image size", "1024x768", false},
                     {"fx", "F", "focal length in pixels (fx = fy)", "", false},
                     {"mode", "MODE", "loop: one sequence with revisits; pair: map traversal + query traversal", "loop", false},
                     {"format", "FMT", "image format png or jpg", "jpg", false},
                     {"speed", "M/S", "cruise speed", "9", false},
                     {"fps", "HZ", "frame rate", "20", false},
                     {"noise", "SIGMA", "sensor noise, grey levels", "1", false},
                     {"exclusion", "N", "loop mode: frames around a query left out of its map", "400", false},
                     {"task-step", "N", "minimum frames between two queries", "20", false},
                     {"parked", "N", "parking slots", "60", false},
                     {"cars", "N", "moving cars", "10", false},
                     {"pedestrians", "N", "pedestrians", "40", false},
                     {"shadows", "on|off|default", "cast sun shadows in every traversal or lap (on), in none (off), or as the built-in lighting cycle has them (default: clear day, noon, evening yes; overcast no)", "default", false},
                     {"json", "FILE", "write a summary as JSON ('-' = stdout)", "", false}},
                    0,
                    {},
                    run});

}  // namespace
}  // namespace changedet::cli

// ---- benchmark: frames per second of the renderer ----
#include <opencv2/imgproc.hpp>

namespace changedet::cli {
namespace {

sim::Options bench_options(int w, int h) {
  sim::Options o;
  o.width = w;
  o.height = h;
  o.fx = o.fy = 795.0 * w / 1024.0;
  o.frames = 400;
  return o;
}

/// Mean ms per render of n frames spread over straights and corners (the first call, which
/// builds the lap's shadow casters, is not timed).
double render_ms(const sim::Simulator& s, int n) {
  (void)s.render(0, 0);
  const auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < n; ++i) (void)s.render(0, (i * 397) % s.frame_count());
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count() / n;
}

BenchRow bench_size(int w, int h, bool quick) {
  // default settings: the first lap's lighting is the clear day, with cast shadows
  sim::Simulator s(bench_options(w, h));
  const int n = quick ? 2 : 20;
  const double ms = render_ms(s, n);
  // Baseline: OpenCV warping one textured plane to the same image size (the cost of a
  // single full-screen textured surface with bilinear sampling, no visibility).
  cv::Mat tex(1024, 1024, CV_8UC3);
  cv::randu(tex, 0, 255);
  cv::Mat H = (cv::Mat_<double>(3, 3) << 0.9, 0.05, 10, 0.02, 0.8, 20, 0.0001, 0.0002, 1);
  cv::Mat dst;
  const auto t1 = std::chrono::steady_clock::now();
  for (int i = 0; i < n; ++i) cv::warpPerspective(tex, dst, H, cv::Size(w, h), cv::INTER_LINEAR);
  const double base = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t1).count() / n;
  BenchRow r;
  r.name = "simulate " + std::to_string(w) + "x" + std::to_string(h);
  r.ms = ms;
  r.baseline = "cv::warpPerspective 1 plane";
  r.baseline_ms = base;
  char note[160];
  std::snprintf(note, sizeof note, "%.1f frames/s (render only, shadows on, %d frames, %d threads)", 1000.0 / ms, n, cv::getNumThreads());
  r.note = note;
  return r;
}

/// The cost of cast shadows: the same frames rendered with shadows on, against shadows off.
BenchRow bench_shadows(int w, int h, bool quick) {
  sim::Options o = bench_options(w, h);
  o.lighting = {sim::default_lighting()[0]};
  o.lighting[0].shadows = false;
  const sim::Simulator off(o);
  o.lighting[0].shadows = true;
  const sim::Simulator on(o);
  const int n = quick ? 2 : 20;
  // interleaved halves, so that a change of machine load hits both alike
  double ms_on = 0, ms_off = 0;
  for (int half = 0; half < 2; ++half) {
    ms_off += render_ms(off, n / 2 + (quick ? 1 : 0));
    ms_on += render_ms(on, n / 2 + (quick ? 1 : 0));
  }
  ms_on /= 2;
  ms_off /= 2;
  BenchRow r;
  r.name = "sim shadows " + std::to_string(w) + "x" + std::to_string(h);
  r.ms = ms_on;
  r.baseline = "same frames, no shadows";
  r.baseline_ms = ms_off;
  char note[160];
  std::snprintf(note, sizeof note, "%.1f frames/s with shadows, %.1f without (+%.0f %% time; %d threads)", 1000.0 / ms_on,
                1000.0 / ms_off, 100.0 * (ms_on / ms_off - 1), cv::getNumThreads());
  r.note = note;
  return r;
}

const RegisterBench bench_640("simulate 640x480", [](bool quick) { return bench_size(640, 480, quick); });
const RegisterBench bench_1024("simulate 1024x768", [](bool quick) { return bench_size(1024, 768, quick); });
const RegisterBench bench_sh_640("sim shadows 640x480", [](bool quick) { return bench_shadows(640, 480, quick); });
const RegisterBench bench_sh_1024("sim shadows 1024x768", [](bool quick) { return bench_shadows(1024, 768, quick); });

}  // namespace
}  // namespace changedet::cli
