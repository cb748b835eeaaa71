// Unit tests of the ego-motion component: options, curvature, filter, keyframes, the
// relative-pose estimator on synthetic geometry, and the tracker/VO on real KITTI frames
// with the degenerate inputs of issue 4 (repeated frame, black frame, 2-frame sequence,
// pure rotation).
#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/core.hpp"
#include "changedet/egomotion.hpp"
#include "test_util.hpp"

using namespace changedet;
using Catch::Matchers::Contains;
using Catch::Matchers::Equals;

namespace {

const char* kSeq2 = "kitti-vo-mini/KITTI_sequence_2";

Eigen::Matrix3d rot_y(double deg) { return Eigen::AngleAxisd(deg * M_PI / 180.0, Eigen::Vector3d::UnitY()).toRotationMatrix(); }

double rot_angle_deg(const Eigen::Matrix3d& R) {
  return std::acos(std::clamp((R.trace() - 1.0) / 2.0, -1.0, 1.0)) * 180.0 / M_PI;
}

// Camera centres on a planar path (x-z plane) with heading change `turn_deg[i]` per step.
std::vector<Pose> planar_path(const std::vector<double>& turn_deg, double step = 1.0) {
  std::vector<Pose> p(1);
  double heading = 0;
  for (double d : turn_deg) {
    heading += d;
    const Eigen::Matrix3d R = rot_y(heading);
    p.emplace_back(R, p.back().t + R * Eigen::Vector3d(0, 0, step));
  }
  return p;
}

bool all_finite(const std::vector<OdometryFrame>& f) {
  for (const auto& x : f)
    if (!x.R.allFinite() || !x.t.allFinite()) return false;
  return true;
}

struct Synthetic {
  std::vector<cv::Point2f> prev, cur;
};

// Random 3D points in front of camera A, seen by camera B = A * rel (KITTI convention).
Synthetic project_pair(const Pose& rel, const CameraIntrinsics& K, int n, double noise_px, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> ux(-20, 20), uy(-3, 3), uz(5, 60);
  std::normal_distribution<double> nz(0, noise_px);
  Synthetic s;
  const Pose inv = rel.inverse();
  while (static_cast<int>(s.prev.size()) < n) {
    const Eigen::Vector3d Xa(ux(rng), uy(rng), uz(rng));
    const Eigen::Vector3d Xb = inv * Xa;
    if (Xb.z() < 1) continue;
    const Eigen::Vector2d a = K.project(Xa), b = K.project(Xb);
    if (a.x() < 0 || a.x() >= 1241 || b.x() < 0 || b.x() >= 1241 || a.y() < 0 || a.y() >= 376 || b.y() < 0 ||
        b.y() >= 376)
      continue;
    s.prev.emplace_back(static_cast<float>(a.x() + nz(rng)), static_cast<float>(a.y() + nz(rng)));
    s.cur.emplace_back(static_cast<float>(b.x() + nz(rng)), static_cast<float>(b.y() + nz(rng)));
  }
  return s;
}

const CameraIntrinsics kKitti(718.856, 718.856, 607.1928, 185.2157, 1241, 376);

}  // namespace

TEST_CASE("EgoMotionOptions: SPEC defaults and checks naming the field", "[egomotion]") {
  EgoMotionOptions o;
  CHECK(o.curvature_window == 10);
  CHECK(o.curvature_threshold_deg == 5.0);
  // SPEC.md's baseline is every 10th frame; changedet's default is every 5th (denser
  // references: docs/scoring.md, measured on the simulator).
  CHECK(o.keyframe_step == 5);
  CHECK(o.keyframe_mode == KeyframeMode::EveryN);
  CHECK_NOTHROW(o.check());
  auto bad = [](auto mutate, const char* name) {
    EgoMotionOptions x;
    mutate(x);
    CHECK_THROWS_WITH(x.check(), Contains(name));
    CHECK_THROWS_AS(KltTracker(x), std::invalid_argument);
  };
  bad([](EgoMotionOptions& x) { x.curvature_window = 7; }, "curvature_window");
  bad([](EgoMotionOptions& x) { x.curvature_threshold_deg = -1; }, "curvature_threshold_deg");
  bad([](EgoMotionOptions& x) { x.lk_window = 20; }, "lk_window");
  bad([](EgoMotionOptions& x) { x.max_corners = 0; }, "max_corners");
  bad([](EgoMotionOptions& x) { x.keyframe_step = 0; }, "keyframe_step");
  bad([](EgoMotionOptions& x) { x.ransac_confidence = 1.0; }, "ransac_confidence");
  bad([](EgoMotionOptions& x) { x.keyframe_max_gap = 1; }, "keyframe_max_gap");
  bad([](EgoMotionOptions& x) { x.speed = -2; }, "speed");
}

TEST_CASE("OdometryStatus names round-trip", "[egomotion]") {
  for (auto s : {OdometryStatus::Ok, OdometryStatus::FirstFrame, OdometryStatus::TooFewTracks, OdometryStatus::Standstill,
                 OdometryStatus::PureRotation, OdometryStatus::Blank, OdometryStatus::EstimationFailed})
    CHECK(odometry_status_from_string(to_string(s)) == s);
  CHECK(to_string(OdometryStatus::PureRotation) == "pure_rotation");
  CHECK_THROWS_WITH(odometry_status_from_string("bogus"), Contains("bogus"));
}

TEST_CASE("curvature: straight path 0, constant turn (L/2-1)*delta, wrap-around, end window", "[egomotion]") {
  const auto straight = curvature(planar_path(std::vector<double>(30, 0.0)), 10);
  REQUIRE(straight.size() == 31);
  for (double c : straight) CHECK(c == Approx(0).margin(1e-9));
  // Constant heading change delta per step: chord headings advance by delta per j, so the
  // spread over j = 0..L/2-1 is (L/2 - 1) * delta at every frame (the end window shifted back).
  const auto arc = curvature(planar_path(std::vector<double>(40, 2.0)), 10);
  for (double c : arc) CHECK(c == Approx(8.0).margin(1e-6));
  const auto arc6 = curvature(planar_path(std::vector<double>(40, 3.0)), 6);
  for (double c : arc6) CHECK(c == Approx(6.0).margin(1e-6));
  // Headings around +-180 degrees (driving along -z) must not wrap into a 360 degree spread.
  std::vector<double> turns(40, 1.0);
  turns[0] = 170;
  const auto wrapped = curvature(planar_path(turns), 10);
  for (std::size_t i = 2; i < wrapped.size(); ++i) CHECK(wrapped[i] == Approx(4.0).margin(1e-6));
  // Path length scale does not matter (unit VO steps vs metres).
  const auto scaled = curvature(planar_path(std::vector<double>(40, 2.0), 13.7), 10);
  CHECK(scaled[5] == Approx(8.0).margin(1e-6));
  // Standing still: no heading, no NaN.
  std::vector<Pose> still(15);
  for (double c : curvature(still, 10)) CHECK(c == 0.0);
  CHECK(curvature(std::vector<Pose>{}, 10).empty());
  CHECK(curvature(std::vector<Pose>(3), 10).size() == 3);
  CHECK_THROWS_WITH(curvature(still, 5), Contains("window L"));
  std::vector<Eigen::Vector3d> bad(12, Eigen::Vector3d::Zero());
  bad[4].x() = NAN;
  CHECK_THROWS_WITH(curvature(bad, 10), Contains("frame 4"));
}

TEST_CASE("AnomalyEgoMotionFilter flags the turn of a straight-turn-straight path", "[egomotion]") {
  std::vector<double> turns(60, 0.0);
  for (int i = 25; i < 35; ++i) turns[i] = 9.0;  // a 90 degree turn over 10 steps
  const auto path = planar_path(turns);
  AnomalyEgoMotionFilter filter;
  CHECK(filter.window() == 10);
  CHECK(filter.threshold_deg() == 5.0);
  const auto r = filter.evaluate(path);
  REQUIRE(r.anomaly.size() == path.size());
  for (int i = 0; i < 10; ++i) CHECK_FALSE(r.anomaly[i]);
  for (int i = 50; i < 61; ++i) CHECK_FALSE(r.anomaly[i]);
  for (int i = 22; i < 32; ++i) CHECK(r.anomaly[i]);
  CHECK(r.flagged() > 10);
  CHECK(r.flagged_share() == Approx(r.flagged() / 61.0));
  // apply() on odometry frames chains them first.
  std::vector<OdometryFrame> frames(path.size());
  const auto rel = relative_motions(path);
  for (std::size_t i = 0; i < frames.size(); ++i) {
    frames[i].R = rel[i].R;
    frames[i].t = rel[i].t;
  }
  const auto r2 = filter.apply(frames);
  for (std::size_t i = 0; i < frames.size(); ++i) {
    CHECK(frames[i].anomaly == r.anomaly[i]);
    CHECK(frames[i].curvature_deg == Approx(r.curvature_deg[i]).margin(1e-6));
  }
  EgoMotionOptions strict;
  strict.curvature_threshold_deg = 100;
  CHECK(AnomalyEgoMotionFilter(strict).evaluate(path).flagged() == 0);
}

TEST_CASE("chain_poses, relative_motions, step_lengths and apply_scale agree", "[egomotion]") {
  std::vector<double> turns(20);
  for (int i = 0; i < 20; ++i) turns[i] = 3.0 * std::sin(i * 0.4);
  const auto path = planar_path(turns, 1.5);
  const auto rel = relative_motions(path);
  std::vector<OdometryFrame> frames(path.size());
  for (std::size_t i = 0; i < frames.size(); ++i) {
    frames[i].R = rel[i].R;
    frames[i].t = rel[i].t.norm() > 0 ? Eigen::Vector3d(rel[i].t.normalized()) : Eigen::Vector3d::Zero();
  }
  apply_scale(frames, step_lengths(path));
  const auto chained = chain_poses(frames, path[0]);
  for (std::size_t i = 0; i < path.size(); ++i) {
    CHECK((chained[i].t - path[i].t).norm() < 1e-9);
    CHECK((chained[i].R - path[i].R).norm() < 1e-9);
  }
  CHECK(step_lengths(path)[3] == Approx(1.5));
  CHECK_THROWS_WITH(apply_scale(frames, {1.0}), Contains("1 step lengths"));
  std::vector<double> neg(frames.size(), 1.0);
  neg[2] = -1;
  CHECK_THROWS_WITH(apply_scale(frames, neg), Contains("frame 2"));
}

TEST_CASE("KeyframeSelector: every-N baseline and track survival", "[egomotion]") {
  KeyframeSelector every;
  std::vector<int> keys;
  for (int f = 0; f < 35; ++f)
    if (every.add_frame(f, {})) keys.push_back(f);
  CHECK(keys == std::vector<int>{0, 5, 10, 15, 20, 25, 30});
  CHECK(every.keyframes() == keys);
  CHECK_THROWS_WITH(every.add_frame(30, {}), Contains("frames must increase"));

  EgoMotionOptions o;
  o.keyframe_mode = KeyframeMode::TrackSurvival;
  o.keyframe_min_survival = 0.5;
  o.keyframe_min_gap = 2;
  o.keyframe_max_gap = 8;
  o.keyframe_min_track_age = 1;
  KeyframeSelector surv(o);
  // 100 tracks; each frame 10 % die and are replaced: survival from a keyframe after k frames
  // is 0.9^k... here exact: ids [k*10, k*10+100) are visible at frame k.
  auto ids_at = [](int k) {
    std::vector<std::int64_t> v;
    for (int i = 0; i < 100; ++i) v.push_back(k * 10 + i);
    return v;
  };
  keys.clear();
  for (int f = 0; f < 20; ++f)
    if (surv.add_frame(f, ids_at(f))) keys.push_back(f);
  // survival after g frames = (100 - 10 g) / 100 < 0.5 first at g = 6.
  CHECK(keys == std::vector<int>{0, 6, 12, 18});
  // Slow turnover: the max gap bounds it.
  KeyframeSelector slow(o);
  keys.clear();
  for (int f = 0; f < 20; ++f)
    if (slow.add_frame(f, ids_at(0))) keys.push_back(f);
  CHECK(keys == std::vector<int>{0, 8, 16});
  // A keyframe without established tracks (start of a sequence, after a blank frame) takes
  // the next frame's tracks as its reference instead of firing at once.
  KeyframeSelector late(o);
  CHECK(late.add_frame(0, {}));
  CHECK_FALSE(late.add_frame(1, ids_at(1)));
  CHECK_FALSE(late.add_frame(6, ids_at(6)));  // survival 0.5
  CHECK(late.add_frame(7, ids_at(7)));        // survival 0.4
  // The rotation trigger: 3 degrees per frame with every track alive -> a keyframe after 4 frames.
  KeyframeSelector turning(o);
  keys.clear();
  for (int f = 0; f < 13; ++f)
    if (turning.add_frame(f, ids_at(0), rot_y(3.0))) keys.push_back(f);
  CHECK(keys == std::vector<int>{0, 4, 8, 12});
  CHECK_THROWS_WITH(turning.add_frame(13, {}, Eigen::Matrix3d::Constant(NAN)), Contains("non-finite rotation"));
  // select() from tracks gives the same as add_frame on the ids the tracks cover.
  std::vector<Track> tracks;
  for (int id = 0; id < 290; ++id) {
    Track t;
    t.id = id;
    t.start_frame = std::max(0, id / 10 - 9);
    const int end = std::min(19, id / 10);
    t.points.assign(end - t.start_frame + 1, cv::Point2f(1, 1));
    tracks.push_back(t);
  }
  const auto flags = KeyframeSelector(o).select(tracks, 20);
  std::vector<int> from_tracks;
  for (int f = 0; f < 20; ++f)
    if (flags[f]) from_tracks.push_back(f);
  CHECK(from_tracks == std::vector<int>{0, 6, 12, 18});
}

TEST_CASE("estimate_relative_motion recovers synthetic motion in the KITTI convention", "[egomotion]") {
  // Forward motion with a yaw of 2 degrees: camera B = A * rel.
  const Pose rel(rot_y(2.0), Eigen::Vector3d(0.1, 0.02, 1.0));
  const Synthetic s = project_pair(rel, kKitti, 300, 0.3, 7);
  const OdometryFrame f = estimate_relative_motion(s.prev, s.cur, kKitti);
  REQUIRE(f.status == OdometryStatus::Ok);
  CHECK(f.tracks == 300);
  CHECK(f.inliers > 150);  // recoverPose drops points beyond 50 baselines (z up to 60 here)
  CHECK(rot_angle_deg(f.R.transpose() * rel.R) < 0.05);
  CHECK(std::acos(std::clamp(f.t.dot(rel.t.normalized()), -1.0, 1.0)) * 180 / M_PI < 2.0);
  CHECK(f.t.norm() == Approx(1.0));
  CHECK(f.parallax > 1.0);
  // Robust to 20 % gross outliers.
  Synthetic o = s;
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> ux(0, 1240), uy(0, 375);
  for (int i = 0; i < 60; ++i) o.cur[i] = cv::Point2f(ux(rng), uy(rng));
  const OdometryFrame g = estimate_relative_motion(o.prev, o.cur, kKitti);
  REQUIRE(g.status == OdometryStatus::Ok);
  CHECK(rot_angle_deg(g.R.transpose() * rel.R) < 0.1);
  CHECK(g.inliers <= f.inliers);
}

TEST_CASE("estimate_relative_motion reports degenerate motion instead of a garbage pose", "[egomotion]") {
  // Pure rotation: every point at infinity is equivalent; use a rotation-only motion.
  const Pose turn(rot_y(3.0) * Eigen::AngleAxisd(0.01, Eigen::Vector3d::UnitX()).toRotationMatrix(),
                  Eigen::Vector3d::Zero());
  const Synthetic r = project_pair(turn, kKitti, 200, 0.2, 11);
  const OdometryFrame f = estimate_relative_motion(r.prev, r.cur, kKitti);
  CHECK(f.status == OdometryStatus::PureRotation);
  CHECK(f.t.norm() == 0.0);
  CHECK(rot_angle_deg(f.R.transpose() * turn.R) < 0.05);
  // Standing still.
  const OdometryFrame still = estimate_relative_motion(r.prev, r.prev, kKitti);
  CHECK(still.status == OdometryStatus::Standstill);
  CHECK(still.R.isIdentity(1e-12));
  CHECK(still.t.norm() == 0.0);
  // Too few correspondences.
  const std::vector<cv::Point2f> few(r.prev.begin(), r.prev.begin() + 10), few2(r.cur.begin(), r.cur.begin() + 10);
  CHECK(estimate_relative_motion(few, few2, kKitti).status == OdometryStatus::TooFewTracks);
  // Pure noise: no consistent geometry.
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> ux(0, 1240), uy(0, 375);
  std::vector<cv::Point2f> a, b;
  for (int i = 0; i < 200; ++i) {
    a.emplace_back(ux(rng), uy(rng));
    b.emplace_back(ux(rng), uy(rng));
  }
  const OdometryFrame noise = estimate_relative_motion(a, b, kKitti);
  CHECK((noise.R.allFinite() && noise.t.allFinite()));
  // Bad arguments are errors.
  CHECK_THROWS_WITH(estimate_relative_motion(few, r.cur, kKitti), Contains("10 previous points"));
  std::vector<cv::Point2f> nan = few2;
  nan[3].x = NAN;
  CHECK_THROWS_WITH(estimate_relative_motion(few, nan, kKitti), Contains("index 3"));
  CHECK_THROWS_WITH(estimate_relative_motion(few, few2, CameraIntrinsics()), Contains("fx"));
}

TEST_CASE("KltTracker on KITTI frames: long tracks with whole history, checks", "[egomotion][kitti]") {
  const std::string dir = test::shared_data(kSeq2);
  CHANGEDET_REQUIRE_DATA(dir);
  auto seq = Sequence::Open(dir);
  KltTracker tr;
  for (int i = 0; i < 15; ++i) {
    const auto st = tr.process(seq->load_image(i, cv::IMREAD_GRAYSCALE));
    CHECK(st.frame == i);
    CHECK(st.active > 300);
    CHECK_FALSE(st.blank);
    if (i > 0) CHECK(st.tracked > 200);
  }
  CHECK(tr.frames() == 15);
  CHECK(tr.stats().size() == 15);
  int long_tracks = 0;
  for (const Track& t : tr.tracks()) {
    if (t.length() >= 10) ++long_tracks;
    CHECK(t.end_frame() <= 14);
  }
  CHECK(long_tracks > 50);
  const auto ids = tr.active_ids();
  CHECK(ids.size() == tr.active().size());
  for (std::size_t k : tr.active()) CHECK(tr.tracks()[k].end_frame() == 14);
  // Ended tracks are kept at their exact size (a build holds every track of a route).
  std::vector<bool> is_active(tr.tracks().size(), false);
  for (std::size_t k : tr.active()) is_active[k] = true;
  int ended = 0;
  for (std::size_t k = 0; k < tr.tracks().size(); ++k)
    if (!is_active[k]) {
      ++ended;
      CHECK(tr.tracks()[k].points.capacity() == tr.tracks()[k].points.size());
    }
  CHECK(ended > 100);
  // Colour input works, wrong sizes and types are errors.
  CHECK_NOTHROW(tr.process(seq->load_image(15, cv::IMREAD_COLOR)));
  CHECK_THROWS_WITH(tr.process(cv::Mat(100, 100, CV_8U, cv::Scalar(0))), Contains("100x100"));
  CHECK_THROWS_WITH(tr.process(cv::Mat()), Contains("empty image"));
  CHECK_THROWS_WITH(tr.process(cv::Mat(376, 1241, CV_32F)), Contains("8-bit"));
  // A black frame ends every track.
  const auto blank = tr.process(cv::Mat(376, 1241, CV_8U, cv::Scalar(0)));
  CHECK(blank.blank);
  for (const Track& t : tr.tracks()) CHECK(t.points.capacity() == t.points.size());
  CHECK(blank.active == 0);
  CHECK(blank.tracked == 0);
  const auto after = tr.process(seq->load_image(16, cv::IMREAD_GRAYSCALE));
  CHECK(after.tracked == 0);
  CHECK(after.detected > 300);
  // Draining finished tracks keeps only the active ones.
  const std::size_t total = tr.tracks().size();
  const auto done = tr.take_finished_tracks();
  CHECK(done.size() + tr.tracks().size() == total);
  CHECK(tr.tracks().size() == tr.active().size());
  // end_all_tracks: the next frame starts afresh; reset forgets everything.
  tr.end_all_tracks();
  CHECK(tr.active().empty());
  const auto cut = tr.process(seq->load_image(17, cv::IMREAD_GRAYSCALE));
  CHECK(cut.tracked == 0);
  CHECK(cut.detected > 300);
  tr.reset();
  CHECK(tr.frames() == 0);
  CHECK(tr.tracks().empty());
  CHECK(tr.stats().empty());
  CHECK_NOTHROW(tr.process(cv::Mat(100, 100, CV_8U, cv::Scalar(0))));  // a new size after reset is fine
  // Without history of finished tracks memory stays bounded.
  EgoMotionOptions o;
  o.keep_finished_tracks = false;
  KltTracker lean(o);
  for (int i = 0; i < 6; ++i) lean.process(seq->load_image(i, cv::IMREAD_GRAYSCALE));
  CHECK(lean.tracks().size() == lean.active().size());
}

TEST_CASE("VisualOdometry: repeated frame, black frame, pure rotation and a 2-frame sequence", "[egomotion][kitti]") {
  const std::string dir = test::shared_data(kSeq2);
  CHANGEDET_REQUIRE_DATA(dir);
  auto seq = Sequence::Open(dir);
  const CameraIntrinsics K = *seq->intrinsics();
  const cv::Mat img = seq->load_image(10, cv::IMREAD_GRAYSCALE);

  SECTION("one frame repeated 10 times is standstill, never anomalous") {
    VisualOdometry vo(K);
    for (int i = 0; i < 10; ++i) vo.process(img);
    std::vector<OdometryFrame> f = vo.frames();
    REQUIRE(f.size() == 10);
    CHECK(f[0].status == OdometryStatus::FirstFrame);
    CHECK(f[0].keyframe);
    for (int i = 1; i < 10; ++i) {
      CHECK(f[i].status == OdometryStatus::Standstill);
      CHECK(f[i].t.norm() == 0.0);
      CHECK(f[i].R.isIdentity(1e-12));
      CHECK(f[i].tracks > 300);
    }
    const auto r = AnomalyEgoMotionFilter().apply(f);
    CHECK(r.flagged() == 0);
    CHECK(all_finite(f));
  }
  SECTION("a black frame is reported as blank, tracking resumes after it") {
    VisualOdometry vo(K);
    const cv::Mat black(img.size(), CV_8U, cv::Scalar(0));
    for (int i = 0; i < 12; ++i) vo.process(i == 5 ? black : seq->load_image(i, cv::IMREAD_GRAYSCALE));
    const auto& f = vo.frames();
    CHECK(f[4].status == OdometryStatus::Ok);
    CHECK(f[5].status == OdometryStatus::Blank);
    CHECK(f[6].status == OdometryStatus::Blank);  // no tracks across the cut
    CHECK(f[7].status == OdometryStatus::Ok);
    CHECK(f[11].status == OdometryStatus::Ok);
    CHECK(all_finite(f));
    VisualOdometry vo2(K);
    CHECK(vo2.process(black).status == OdometryStatus::Blank);
    CHECK(vo2.process(black).status == OdometryStatus::Blank);
  }
  SECTION("a rotation-only warp is pure rotation with the right R") {
    // Image of a camera turned by 2 degrees about y (and 0.5 about x): H = K R^T K^-1 maps
    // frame-A pixels to frame-B pixels for B = A * [R|0].
    const Eigen::Matrix3d R = rot_y(2.0) * Eigen::AngleAxisd(0.5 * M_PI / 180, Eigen::Vector3d::UnitX()).toRotationMatrix();
    const Eigen::Matrix3d H = K.K() * R.transpose() * K.K().inverse();
    cv::Mat Hcv(3, 3, CV_64F);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) Hcv.at<double>(r, c) = H(r, c);
    cv::Mat warped;
    cv::warpPerspective(img, warped, Hcv, img.size(), cv::INTER_LINEAR);
    VisualOdometry vo(K);
    vo.process(img);
    const OdometryFrame f = vo.process(warped);
    CHECK(f.status == OdometryStatus::PureRotation);
    CHECK(f.t.norm() == 0.0);
    CHECK(rot_angle_deg(f.R.transpose() * R) < 0.1);
  }
  SECTION("a 2-frame sequence through run()") {
    const std::string tmp = test::temp_dir("egomotion_two_frames");
    std::filesystem::create_directories(tmp + "/images");
    cv::imwrite(tmp + "/images/000000.png", seq->load_image(0, cv::IMREAD_GRAYSCALE));
    cv::imwrite(tmp + "/images/000001.png", seq->load_image(1, cv::IMREAD_GRAYSCALE));
    std::ofstream(tmp + "/calib.txt") << K.fx << " " << K.fy << " " << K.cx << " " << K.cy << "\n";
    auto two = Sequence::Open(tmp);
    VisualOdometry vo(*two->intrinsics());
    const auto f = vo.run(*two);
    REQUIRE(f.size() == 2);
    CHECK(f[0].status == OdometryStatus::FirstFrame);
    CHECK(f[1].status == OdometryStatus::Ok);
    CHECK(f[1].t.norm() == Approx(1.0));  // unit step without poses
    CHECK(f[0].curvature_deg == 0.0);
    CHECK_FALSE(f[1].anomaly);
    CHECK(all_finite(f));
    // A speed gives metric steps (time stamps are the frame index here: 1 s per frame).
    EgoMotionOptions o;
    o.speed = 7.5;
    const auto g = VisualOdometry(*two->intrinsics(), o).run(*two);
    CHECK(g[1].t.norm() == Approx(7.5));
    CHECK_THROWS_WITH(vo.run(*two, 5), Contains("first frame 5"));
  }
}

TEST_CASE("VisualOdometry::run on KITTI: metric scale, keyframes, chained path", "[egomotion][kitti]") {
  const std::string dir = test::shared_data(kSeq2);
  CHANGEDET_REQUIRE_DATA(dir);
  auto seq = Sequence::Open(dir);
  EgoMotionOptions o;
  VisualOdometry vo(*seq->intrinsics(), o);
  const auto f = vo.run(*seq, 0, 21);
  REQUIRE(f.size() == 21);
  CHECK(vo.frames().size() == 21);
  std::vector<Pose> gt;
  for (int i = 0; i < 21; ++i) gt.push_back(*seq->frame(i).pose);
  const auto path = chain_poses(f, gt[0]);
  // Metric steps from the poses: the chained end point lands near the GT end point.
  CHECK((path.back().t - gt.back().t).norm() < 0.05 * seq->path_length());
  for (int i = 0; i < 21; ++i) CHECK(f[i].keyframe == (i % o.keyframe_step == 0));
  // Content-based keyframes: fewer on the straight start than in the turn.
  o.keyframe_mode = KeyframeMode::TrackSurvival;
  const auto all = VisualOdometry(*seq->intrinsics(), o).run(*seq);
  std::vector<int> keys;
  for (const auto& x : all)
    if (x.keyframe) keys.push_back(x.index);
  CHECK(keys.front() == 0);
  // Sequence 2 turns by ~98 degrees over frames 0..33: the rotation trigger gives a keyframe
  // at least every ~4 frames there, while sequence 1 (straight) gets far fewer.
  const auto in_turn = std::count_if(keys.begin(), keys.end(), [](int k) { return k <= 33; });
  CHECK(in_turn >= 7);
  auto seq1 = Sequence::Open(test::shared_data("kitti-vo-mini/KITTI_sequence_1"));
  const auto straight = VisualOdometry(*seq1->intrinsics(), o).run(*seq1);
  const auto straight_keys =
      std::count_if(straight.begin(), straight.end(), [](const OdometryFrame& x) { return x.keyframe; });
  CHECK(straight_keys <= 8);
  CHECK(straight_keys < static_cast<long>(keys.size()));
  // Plain RANSAC instead of USAC_ACCURATE is an option (ransac_method = cv::RANSAC = 8).
  EgoMotionOptions plain;
  plain.ransac_method = 8;
  const auto pr = VisualOdometry(*seq->intrinsics(), plain).run(*seq, 0, 4);
  for (int i = 1; i < 4; ++i) CHECK(pr[i].status == OdometryStatus::Ok);
  // Unit steps when poses are not used.
  o.metric_from_poses = false;
  const auto unit = VisualOdometry(*seq->intrinsics(), o).run(*seq, 0, 5);
  for (int i = 1; i < 5; ++i) CHECK(unit[i].t.norm() == Approx(1.0));
}

TEST_CASE("save_odometry / load_odometry round-trip through a map file", "[egomotion]") {
  std::vector<OdometryFrame> frames(3);
  frames[1].R = rot_y(4.0);
  frames[1].t = Eigen::Vector3d(0, 0, 1);
  frames[1].status = OdometryStatus::Ok;
  frames[1].inliers = 321;
  frames[1].tracks = 400;
  frames[2].status = OdometryStatus::PureRotation;
  frames[2].anomaly = true;
  frames[2].keyframe = true;
  frames[2].curvature_deg = 12.5;
  for (int i = 0; i < 3; ++i) frames[i].index = i;
  const std::string file = test::temp_dir("egomotion_io") + "/odo.map";
  MapFileWriter w;
  save_odometry(w, frames);
  w.write(file);
  MapFileReader r(file);
  const auto back = load_odometry(r);
  REQUIRE(back.size() == 3);
  CHECK((back[1].R - frames[1].R).norm() == 0.0);
  CHECK(back[1].inliers == 321);
  CHECK(back[2].status == OdometryStatus::PureRotation);
  CHECK(back[2].anomaly);
  CHECK(back[2].keyframe);
  CHECK(back[2].curvature_deg == 12.5);
  CHECK(!back[1].anomaly);
  CHECK(!back[1].keyframe);
  CHECK(back[1].status == OdometryStatus::Ok);
  // Layout 2: 125 bytes a frame (no milliseconds; status and flags in one byte).
  CHECK(r.info("egomotion.odometry").size == 12 + 3 * 125);
  const std::vector<std::uint8_t> bytes2 = r.read("egomotion.odometry");
  // Layout 1, as builds before layout 2 wrote it, still loads (with its milliseconds).
  {
    ByteWriter b;
    b.put_u32(1);
    b.put_u64(frames.size());
    for (const OdometryFrame& f : frames) {
      b.put_i32(f.index);
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) b.put_f64(f.R(i, j));
      for (int k = 0; k < 3; ++k) b.put_f64(f.t(k));
      b.put_i32(f.inliers);
      b.put_i32(f.tracks);
      b.put_f64(f.parallax);
      b.put_u8(static_cast<std::uint8_t>(f.status));
      b.put_f64(f.curvature_deg);
      b.put_u8(f.anomaly ? 1 : 0);
      b.put_u8(f.keyframe ? 1 : 0);
      b.put_f64(f.index * 1.5);
    }
    MapFileWriter w1;
    w1.add_section("egomotion.odometry", b.take());
    const std::string file1 = test::temp_dir("egomotion_io_v1") + "/odo.map";
    w1.write(file1);
    const auto v1 = load_odometry(MapFileReader(file1));
    REQUIRE(v1.size() == 3);
    CHECK((v1[1].R - frames[1].R).norm() == 0.0);
    CHECK(v1[1].tracks == 400);
    CHECK(v1[2].status == OdometryStatus::PureRotation);
    CHECK(v1[2].anomaly);
    CHECK(v1[2].keyframe);
    CHECK(!v1[1].anomaly);
    CHECK(v1[2].curvature_deg == 12.5);
    CHECK(v1[2].ms == 3.0);
  }
  // Damaged layout 2: flags beyond status | anomaly | keyframe, a status past the last, a newer layout.
  const auto error_of = [&](std::size_t at, std::uint8_t value) -> std::string {
    std::vector<std::uint8_t> b = bytes2;
    b.at(at) = value;
    MapFileWriter wb;
    wb.add_section("egomotion.odometry", b);
    const std::string fb = test::temp_dir("egomotion_io_bad") + "/odo.map";
    wb.write(fb);
    try {
      load_odometry(MapFileReader(fb));
    } catch (const IoError& e) {
      return e.what();
    }
    return "(no error)";
  };
  const std::size_t flags1 = 12 + 125 + 4 + 96 + 4 + 4 + 8;  // frame 1's status byte
  CHECK_THAT(error_of(flags1, 32), Contains("frame 1 has invalid flags 32"));
  CHECK_THAT(error_of(flags1, 7), Contains("frame 1 has invalid status 7"));
  CHECK_THAT(error_of(0, 3), Contains("version 3 (a newer changedet wrote it)"));
  CHECK_THAT(error_of(flags1, 0 | 8 | 16), Equals("(no error)"));
  MapFileWriter w2;
  w2.add_section("other", {1, 2, 3});
  w2.write(file);
  MapFileReader r2(file);
  CHECK_THROWS_AS(load_odometry(r2), IoError);
  CHECK_THROWS_WITH(load_odometry(r2), Contains("egomotion.odometry"));
  MapFileWriter w3;
  w3.add_section("egomotion.odometry", {1, 0, 0, 0, 255, 255, 255, 255, 0, 0, 0, 0});
  w3.write(file);
  MapFileReader r3(file);
  CHECK_THROWS_WITH(load_odometry(r3), Contains("exceeds"));
}
