// changedet odometry --sequence DIR [--json FILE] [options]
// and the `egomotion` row of changedet bench.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <random>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>
#include <unistd.h>

#include "changedet/core.hpp"
#include "changedet/egomotion.hpp"
#include "cli.hpp"
#include "sequence_flags.hpp"

namespace changedet::cli {
namespace {

double rot_angle_deg(const Eigen::Matrix3d& R) {
  return std::acos(std::clamp((R.trace() - 1.0) / 2.0, -1.0, 1.0)) * 180.0 / M_PI;
}
double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

EgoMotionOptions options_from(const Args& a) {
  EgoMotionOptions o;
  o.curvature_window = a.get_int("window");
  o.curvature_threshold_deg = a.get_double("threshold");
  o.keyframe_step = a.get_int("keyframe-step");
  const std::string mode = a.get("keyframes");
  if (mode == "every") {
    o.keyframe_mode = KeyframeMode::EveryN;
  } else if (mode == "survival") {
    o.keyframe_mode = KeyframeMode::TrackSurvival;
  } else {
    throw UsageError("--keyframes: expected 'every' or 'survival', got '" + mode + "'");
  }
  o.keyframe_min_survival = a.get_double("min-survival");
  o.keyframe_max_rotation_deg = a.get_double("max-rotation");
  o.max_corners = a.get_int("max-corners");
  o.metric_from_poses = !a.flag("unit-scale");
  o.speed = a.get_double("speed");
  try {
    o.check();
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  return o;
}

int run(const Args& a) {
  const EgoMotionOptions opt = options_from(a);
  const auto seq = open_sequence(a.get("sequence"), a);
  CHANGEDET_RUNTIME(seq->intrinsics().has_value(),
                    seq->path() << ": no intrinsics (calib.txt with fx fy cx cy is needed for odometry)");
  const int first = a.get_int("first"), count = a.get_int("frames");
  if (first < 0) throw UsageError("--first: expected >= 0, got " + std::to_string(first));
  if (count < 0) throw UsageError("--frames: expected >= 0, got " + std::to_string(count));
  CHANGEDET_CHECK(static_cast<std::size_t>(first) < seq->size(),
                  "--first " << first << " beyond the " << seq->size() << " frames of " << seq->path());
  VisualOdometry vo(*seq->intrinsics(), opt);
  const auto frames = vo.run(*seq, static_cast<std::size_t>(first), static_cast<std::size_t>(count));

  // Against ground truth when the sequence has poses.
  bool have_gt = !frames.empty();
  std::vector<Pose> gt;
  for (std::size_t i = 0; i < frames.size() && have_gt; ++i) {
    const auto& p = seq->frame(first + i).pose;
    have_gt = p.has_value();
    if (have_gt) gt.push_back(*p);
  }
  std::vector<double> er, et;
  AnomalyEgoMotionResult gt_flags;
  if (have_gt) {
    const auto rel = relative_motions(gt);
    for (std::size_t i = 1; i < frames.size(); ++i) {
      if (!frames[i].valid()) continue;
      er.push_back(rot_angle_deg(frames[i].R.transpose() * rel[i].R));
      if (rel[i].t.norm() > 1e-9)
        et.push_back(std::acos(std::clamp(frames[i].t.normalized().dot(rel[i].t.normalized()), -1.0, 1.0)) * 180 /
                     M_PI);
    }
    gt_flags = AnomalyEgoMotionFilter(opt).evaluate(gt);
  }

  int ok = 0, anomalies = 0, keyframes = 0;
  double ms = 0;
  std::map<std::string, int> by_status;
  Json jf = Json::array();
  for (const auto& f : frames) {
    ok += f.valid() ? 1 : 0;
    anomalies += f.anomaly ? 1 : 0;
    keyframes += f.keyframe ? 1 : 0;
    ms += f.ms;
    ++by_status[to_string(f.status)];
    Json j = Json::object();
    j["index"] = first + f.index;
    Json R = Json::array();
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) R.push_back(f.R(r, c));
    j["R"] = R;
    j["t"] = Json(std::vector<double>{f.t.x(), f.t.y(), f.t.z()});
    j["inliers"] = f.inliers;
    j["tracks"] = f.tracks;
    j["curvature_deg"] = f.curvature_deg;
    j["anomaly"] = f.anomaly;
    j["keyframe"] = f.keyframe;
    j["status"] = to_string(f.status);
    j["parallax_px"] = f.parallax;
    j["ms"] = f.ms;
    if (have_gt) j["gt_curvature_deg"] = gt_flags.curvature_deg[static_cast<std::size_t>(f.index)];
    jf.push_back(j);
  }
  Json summary = Json::object();
  summary["frames"] = static_cast<int>(frames.size());
  summary["ok"] = ok;
  summary["anomaly"] = anomalies;
  summary["keyframes"] = keyframes;
  summary["ms_per_frame"] = frames.empty() ? 0.0 : ms / static_cast<double>(frames.size());
  Json st = Json::object();
  for (const auto& [k, v] : by_status) st[k] = v;
  summary["status"] = st;
  summary["scale"] = opt.metric_from_poses && have_gt ? "poses" : (opt.speed > 0 ? "speed" : "unit");
  if (have_gt) {
    summary["median_rotation_error_deg"] = median(er);
    summary["median_translation_direction_error_deg"] = median(et);
    summary["gt_anomaly"] = gt_flags.flagged();
    // The VO flags against the flags of the GT path (same L, Tc).
    int tp = 0, fp = 0, fn = 0;
    for (const auto& f : frames) {
      const bool g = gt_flags.anomaly[static_cast<std::size_t>(f.index)];
      tp += f.anomaly && g;
      fp += f.anomaly && !g;
      fn += !f.anomaly && g;
    }
    summary["anomaly_precision"] = tp + fp > 0 ? double(tp) / (tp + fp) : 1.0;
    summary["anomaly_recall"] = tp + fn > 0 ? double(tp) / (tp + fn) : 1.0;
  }
  Json params = Json::object();
  params["L"] = opt.curvature_window;
  params["Tc"] = opt.curvature_threshold_deg;
  params["keyframes"] = a.get("keyframes");
  params["keyframe_step"] = opt.keyframe_step;
  params["max_corners"] = opt.max_corners;
  summary["parameters"] = params;
  Json out = Json::object();
  out["sequence"] = seq->path();
  out["frames"] = jf;
  out["summary"] = summary;

  if (a.has("json")) {
    out.write_file(a.get("json"));
    if (a.get("json") == "-") return 0;
  }
  std::cout << seq->path() << ": " << frames.size() << " frames, " << ok << " ok, " << anomalies
            << " anomaly ego-motion, " << keyframes << " keyframes, " << std::fixed << std::setprecision(1)
            << (frames.empty() ? 0.0 : ms / frames.size()) << " ms/frame\n";
  std::cout << "  status:";
  for (const auto& [k, v] : by_status) std::cout << " " << k << "=" << v;
  std::cout << "\n";
  if (have_gt)
    std::cout << std::setprecision(3) << "  vs poses: median rotation error " << median(er)
              << " deg, median translation-direction error " << median(et) << " deg; GT anomaly frames "
              << gt_flags.flagged() << " (flags: precision " << summary.at("anomaly_precision").as_number() << ", recall "
              << summary.at("anomaly_recall").as_number() << ")\n";
  if (a.flag("verbose")) {
    std::cout << "  index status             tracks inliers  curv_deg anomaly keyframe\n";
    for (const auto& f : frames)
      std::cout << "  " << std::setw(5) << first + f.index << " " << std::left << std::setw(18) << to_string(f.status)
                << std::right << std::setw(7) << f.tracks << std::setw(8) << f.inliers << std::setw(10)
                << std::setprecision(2) << f.curvature_deg << std::setw(8) << (f.anomaly ? "yes" : "-")
                << std::setw(9) << (f.keyframe ? "yes" : "-") << "\n";
  }
  return 0;
}

const Register reg({"odometry",
                    "visual odometry, curvature, anomaly flags and keyframes per frame",
                    "--sequence DIR [--json FILE] [options]",
                    {{"sequence", "DIR", "sequence folder, KITTI or Malaga folder, video or ROS bag", "", true},
                     {"json", "FILE", "write per-frame results as JSON ('-' = stdout)", "", false},
                     {"first", "N", "first frame", "0", false},
                     {"frames", "N", "number of frames (0 = all)", "0", false},
                     {"window", "L", "curvature window, frames", "10", false},
                     {"threshold", "DEG", "curvature threshold Tc for anomaly ego-motion", "5", false},
                     {"keyframes", "MODE", "'every' (every N frames) or 'survival' (track survival)", "every", false},
                     {"keyframe-step", "N", "frames between keyframes (every)", "10", false},
                     {"min-survival", "S", "share of tracks surviving since the last keyframe (survival)", "0.3",
                      false},
                     {"max-rotation", "DEG", "rotation since the last keyframe that forces one (survival; 0 = off)", "10",
                      false},
                     {"max-corners", "N", "KLT corners kept alive", "1000", false},
                     {"speed", "M/S", "metric steps from a constant speed when there are no poses", "0", false},
                     {"unit-scale", "", "unit steps even when the sequence has poses", "", false},
                     {"verbose", "", "print a line per frame", "", false},
                     kTopicOption,
                     kPoseTopicOption},
                    0,
                    {},
                    run});

// ---- bench: tracking + VO at 1024x768 ---------------------------------------------------


struct BenchData {
  std::vector<cv::Mat> frames;
  CameraIntrinsics K;
  std::vector<Pose> gt;
  std::string source;
};

// KITTI sequence 2 (the turn) resized to 1024x768, or, without the data, a textured plane
// seen by a camera that drives forward and turns (homographies).
BenchData bench_frames(int n) {
  BenchData d;
  const cv::Size size(1024, 768);
  const std::string dir = shared_data_dir() + "/kitti-vo-mini/KITTI_sequence_2";
  if (std::filesystem::exists(dir)) {
    const auto seq = Sequence::Open(dir);
    const auto k = *seq->intrinsics();
    const cv::Mat first = seq->load_image(0, cv::IMREAD_GRAYSCALE);
    const double sx = double(size.width) / first.cols, sy = double(size.height) / first.rows;
    d.K = k.scaled(sx, sy);
    for (int i = 0; i < n && i < static_cast<int>(seq->size()); ++i) {
      cv::Mat g;
      cv::resize(seq->load_image(i, cv::IMREAD_GRAYSCALE), g, size, 0, 0, cv::INTER_LINEAR);
      d.frames.push_back(g);
      d.gt.push_back(*seq->frame(i).pose);
    }
    d.source = "KITTI_sequence_2 resized to 1024x768";
    return d;
  }
  d.K = CameraIntrinsics(800, 800, 512, 384, 1024, 768);
  cv::Mat tex(1536, 2048, CV_8U);
  cv::RNG rng(1);
  rng.fill(tex, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(tex, tex, cv::Size(0, 0), 2.0);
  cv::normalize(tex, tex, 0, 255, cv::NORM_MINMAX);
  const Eigen::Matrix3d K = d.K.K();
  Pose cam;
  for (int i = 0; i < n; ++i) {
    // Plane z = 20 (texture pixels = 0.02 m) seen from camera `cam`.
    const Eigen::Matrix3d Rt = cam.R.transpose();
    const Eigen::Vector3d tt = -(Rt * cam.t);
    Eigen::Matrix3d P;  // plane point (X, Y, 1) with Z = 20 -> camera
    P.col(0) = Rt.col(0) * 0.02;
    P.col(1) = Rt.col(1) * 0.02;
    P.col(2) = Rt.col(2) * 20 + tt + Rt.col(0) * (-1024 * 0.02) + Rt.col(1) * (-768 * 0.02);
    const Eigen::Matrix3d H = K * P;
    cv::Mat Hcv(3, 3, CV_64F);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) Hcv.at<double>(r, c) = H(r, c);
    cv::Mat img;
    cv::warpPerspective(tex, img, Hcv, size, cv::INTER_LINEAR, cv::BORDER_REFLECT);
    d.frames.push_back(img);
    d.gt.push_back(cam);
    const Eigen::Matrix3d turn = Eigen::AngleAxisd(0.5 * M_PI / 180, Eigen::Vector3d::UnitY()).toRotationMatrix();
    cam = cam * Pose(turn, Eigen::Vector3d(0.05, 0, 0.3));
  }
  d.source = "synthetic textured plane 1024x768 (KITTI data not found)";
  return d;
}

// The textbook pipeline with OpenCV's default settings: fresh goodFeaturesToTrack corners on
// every previous frame, calcOpticalFlowPyrLK (default window/levels, no forward-backward
// check), findEssentialMat with plain RANSAC, recoverPose.
std::vector<Eigen::Matrix3d> baseline_vo(const BenchData& d) {
  std::vector<Eigen::Matrix3d> rel(d.frames.size(), Eigen::Matrix3d::Identity());
  const cv::Mat K = (cv::Mat_<double>(3, 3) << d.K.fx, 0, d.K.cx, 0, d.K.fy, d.K.cy, 0, 0, 1);
  for (std::size_t i = 1; i < d.frames.size(); ++i) {
    std::vector<cv::Point2f> p0, p1, a, b;
    cv::goodFeaturesToTrack(d.frames[i - 1], p0, 1000, 0.01, 10);
    std::vector<uchar> s;
    std::vector<float> e;
    if (p0.empty()) continue;
    cv::calcOpticalFlowPyrLK(d.frames[i - 1], d.frames[i], p0, p1, s, e);
    for (std::size_t k = 0; k < p0.size(); ++k)
      if (s[k]) a.push_back(p0[k]), b.push_back(p1[k]);
    if (a.size() < 5) continue;
    cv::Mat mask, R, t;
    const cv::Mat E = cv::findEssentialMat(a, b, K, cv::RANSAC, 0.999, 1.0, mask);
    if (E.rows < 3) continue;
    cv::recoverPose(E.rowRange(0, 3), a, b, K, R, t, mask);
    Eigen::Matrix3d Re;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) Re(r, c) = R.at<double>(r, c);
    rel[i] = Re.transpose();
  }
  return rel;
}

double median_rot_err(const std::vector<Eigen::Matrix3d>& est, const std::vector<Pose>& gt) {
  const auto rel = relative_motions(gt);
  std::vector<double> e;
  for (std::size_t i = 1; i < est.size(); ++i) e.push_back(rot_angle_deg(est[i].transpose() * rel[i].R));
  return median(e);
}

BenchRow bench(bool quick) {
  const BenchData d = bench_frames(quick ? 4 : 51);
  const int reps = quick ? 1 : 2;
  double best = 1e300, best_base = 1e300, cpu = 1e300, cpu_base = 1e300;
  std::vector<Eigen::Matrix3d> ours, base;
  int ok = 0;
  for (int r = 0; r < reps; ++r) {
    VisualOdometry vo(d.K);
    const auto t0 = std::chrono::steady_clock::now();
    const std::clock_t c0 = std::clock();
    for (const auto& f : d.frames) vo.process(f);
    cpu = std::min(cpu, 1000.0 * static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC);
    best = std::min(best, std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    ours.clear();
    ok = 0;
    for (const auto& f : vo.frames()) {
      ours.push_back(f.R);
      ok += f.valid() ? 1 : 0;
    }
    const auto t1 = std::chrono::steady_clock::now();
    const std::clock_t c1 = std::clock();
    base = baseline_vo(d);
    cpu_base = std::min(cpu_base, 1000.0 * static_cast<double>(std::clock() - c1) / CLOCKS_PER_SEC);
    best_base =
        std::min(best_base, std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t1).count());
  }
  const double n = static_cast<double>(d.frames.size());
  BenchRow row;
  row.name = "egomotion";
  row.ms = best / n;
  row.baseline = "opencv-defaults VO";
  row.baseline_ms = best_base / n;
  std::ostringstream note;
  note << std::fixed << std::setprecision(1) << 1000.0 / row.ms << " fps tracking+VO per frame on " << d.source
       << ", " << cv::getNumThreads() << " threads; CPU " << cpu / n << " ms/frame (baseline " << cpu_base / n
       << "); median rot err " << std::setprecision(3)
       << median_rot_err(ours, d.gt) << " deg (" << ok << "/" << d.frames.size() - 1 << " ok) vs baseline "
       << median_rot_err(base, d.gt) << " deg";
  row.note = note.str();
  return row;
}

const RegisterBench bench_reg("egomotion", bench);

}  // namespace
}  // namespace changedet::cli
