// Tests of the street-scene simulator: geometry against the ground truth (facade corners,
// KLT and five-point relative pose on rendered frames), change boxes against rendered
// object pixels, determinism, the dataset folder, bad input.
#include "test_util.hpp"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>

#include <opencv2/calib3d.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "changedet/sim.hpp"

using namespace changedet;

namespace {

sim::Options small_options(int w = 320, int h = 240, int frames = 40) {
  sim::Options o;
  o.width = w;
  o.height = h;
  o.fx = o.fy = 795.0 * w / 1024.0;
  o.frames = frames;
  return o;
}

// Pixel of a world point through a camera-to-world pose; z in metres.
Eigen::Vector3d to_pixel(const CameraIntrinsics& K, const Pose& cam_to_world, const Eigen::Vector3d& X) {
  const Eigen::Vector3d c = cam_to_world.inverse() * X;
  return {K.fx * c.x() / c.z() + K.cx, K.fy * c.y() / c.z() + K.cy, c.z()};
}

// Whether a pixel lies on a static surface: no object, finite depth and, over the KLT
// window (21 x 21), no depth discontinuity (all depths within 5 % of its depth), so that
// the window sees one rigid surface, not an occluding edge (e.g. a tree in front of a wall).
bool smooth_static(const sim::RenderedFrame& f, int x, int y) {
  const int r = 10;
  if (x < r || y < r || x >= f.depth.cols - r || y >= f.depth.rows - r) return false;
  const float z = f.depth.at<float>(y, x);
  if (!std::isfinite(z)) return false;
  for (int dy = -r; dy <= r; ++dy)
    for (int dx = -r; dx <= r; ++dx) {
      if (f.object_ids.at<int>(y + dy, x + dx) >= 0) return false;
      const float zz = f.depth.at<float>(y + dy, x + dx);
      if (!std::isfinite(zz) || std::abs(zz - z) > 0.05f * z) return false;
    }
  return true;
}

double rotation_angle_deg(const Eigen::Matrix3d& R) {
  const double c = std::clamp((R.trace() - 1) / 2, -1.0, 1.0);
  return std::acos(c) * 180.0 / 3.14159265358979323846;
}

}  // namespace

TEST_CASE("a facade corner projects onto the rendered corner within 1 px", "[sim]") {
  sim::Simulator s(small_options(640, 480, 400));
  const CameraIntrinsics K = s.intrinsics();
  int checked = 0;
  double worst = 0;
  for (int frame : {0, 60, 150, 260, 330}) {
    const sim::RenderedFrame f = s.render(0, frame);
    for (const sim::Surface& srf : s.surfaces()) {
      if (srf.kind != "facade") continue;
      // the two top corners: O (top-left as seen) and O + U (top-right); edges along U and V
      for (int c = 0; c < 2; ++c) {
        const Eigen::Vector3d X = c == 0 ? srf.corner : Eigen::Vector3d(srf.corner + srf.U);
        const Eigen::Vector3d Xu = c == 0 ? Eigen::Vector3d(srf.corner + srf.U) : srf.corner;  // along the top edge
        const Eigen::Vector3d Xv = X + srf.V;                                                // down the side edge
        const Eigen::Vector3d p = to_pixel(K, f.pose, X), pu = to_pixel(K, f.pose, Xu), pv = to_pixel(K, f.pose, Xv);
        if (p.z() < 2 || pu.z() < 0.5 || pv.z() < 0.5) continue;
        if (p.x() < 12 || p.y() < 12 || p.x() > K.width - 13 || p.y() > K.height - 13) continue;
        // Edge lines through the projected corner; inward normals point into the face.
        const Eigen::Vector2d P(p.x(), p.y());
        Eigen::Vector2d eu = (Eigen::Vector2d(pu.x(), pu.y()) - P).normalized();
        Eigen::Vector2d ev = (Eigen::Vector2d(pv.x(), pv.y()) - P).normalized();
        Eigen::Vector2d nu(-eu.y(), eu.x()), nv(-ev.y(), ev.x());
        if (nu.dot(ev) < 0) nu = -nu;  // inward of the top edge points towards the side edge
        if (nv.dot(eu) < 0) nv = -nv;
        if (std::abs(eu.dot(ev)) > 0.7) continue;  // acute wedge: pixel centres cannot pin the apex to 1 px
        // The wedge must be visible: pixels well inside it (>= 1.5 px from both edges) show the facade.
        int inside = 0, inside_face = 0, outside_face_far = 0, near_face = 0;
        const int x0 = static_cast<int>(std::round(p.x())), y0 = static_cast<int>(std::round(p.y()));
        for (int dy = -8; dy <= 8; ++dy)
          for (int dx = -8; dx <= 8; ++dx) {
            const Eigen::Vector2d q(x0 + dx, y0 + dy);
            const double du = (q - P).dot(nu), dv = (q - P).dot(nv);
            const bool face = f.surface_ids.at<int>(y0 + dy, x0 + dx) == srf.id;
            if (du >= 1.5 && dv >= 1.5) {
              ++inside;
              inside_face += face;
            }
            if (face && (du < -1.0 || dv < -1.0)) ++outside_face_far;
            if (face && (q - P).norm() <= 1.5) ++near_face;
          }
        if (inside < 10 || inside_face < 0.95 * inside) continue;  // occluded or too thin
        // No pixel of the face lies more than 1 px outside the projected edges, and the face
        // reaches to within 1.5 px of the projected apex (a pixel centre of a >= 45 degree
        // wedge lies that close): the rendered corner is the projected one within 1 px.
        CHECK(outside_face_far == 0);
        CHECK(near_face > 0);
        worst = std::max(worst, static_cast<double>(outside_face_far));
        ++checked;
      }
    }
  }
  INFO("corners checked: " << checked);
  CHECK(checked >= 5);
}

TEST_CASE("KLT between adjacent frames keeps >= 300 tracks, >= 95 % consistent with the GT motion", "[sim]") {
  sim::Simulator s(small_options(1024, 768, 400));  // the default camera
  const CameraIntrinsics K = s.intrinsics();
  for (int frame : {10, 200, 275}) {  // a straight, the first corner, after it
    const sim::RenderedFrame a = s.render(0, frame), b = s.render(0, frame + 1);
    cv::Mat ga, gb;
    cv::cvtColor(a.image, ga, cv::COLOR_BGR2GRAY);
    cv::cvtColor(b.image, gb, cv::COLOR_BGR2GRAY);
    std::vector<cv::Point2f> pa, pb;
    cv::goodFeaturesToTrack(ga, pa, 1000, 0.01, 10);
    std::vector<uchar> status;
    std::vector<float> err;
    cv::calcOpticalFlowPyrLK(ga, gb, pa, pb, status, err);
    int tracks = 0, on_static = 0, consistent = 0;
    for (std::size_t i = 0; i < pa.size(); ++i) {
      if (!status[i]) continue;
      ++tracks;
      const int x = static_cast<int>(std::lround(pa[i].x)), y = static_cast<int>(std::lround(pa[i].y));
      if (!smooth_static(a, x, y)) continue;
      ++on_static;
      // GT: back-project with the depth of the (sub-pixel) point's plane, move to frame b
      const double z = a.depth.at<float>(y, x);
      const Eigen::Vector3d Xc((pa[i].x - K.cx) / K.fx * z, (pa[i].y - K.cy) / K.fy * z, z);
      const Eigen::Vector3d p = to_pixel(K, b.pose, a.pose * Xc);
      const double e = std::hypot(p.x() - pb[i].x, p.y() - pb[i].y);
      if (e < 1.0) ++consistent;
    }
    INFO("frame " << frame << ": " << tracks << " tracks, " << on_static << " on static surfaces, " << consistent << " consistent");
    CHECK(tracks >= 300);
    REQUIRE(on_static >= 100);
    CHECK(consistent >= 0.95 * on_static);
  }
}

TEST_CASE("five-point relative pose from SIFT matches is within 0.5 deg of the GT rotation", "[sim]") {
  sim::Simulator s(small_options(640, 480, 400));
  const CameraIntrinsics K = s.intrinsics();
  cv::Mat Kc = (cv::Mat_<double>(3, 3) << K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1);
  auto sift = cv::SIFT::create();
  for (int frame : {20, 215, 290}) {
    const sim::RenderedFrame a = s.render(0, frame), b = s.render(0, frame + 1);
    std::vector<cv::KeyPoint> ka, kb;
    cv::Mat da, db;
    sift->detectAndCompute(a.image, cv::noArray(), ka, da);
    sift->detectAndCompute(b.image, cv::noArray(), kb, db);
    cv::BFMatcher matcher(cv::NORM_L2);
    std::vector<std::vector<cv::DMatch>> knn;
    matcher.knnMatch(da, db, knn, 2);
    std::vector<cv::Point2f> pa, pb;
    for (const auto& m : knn)
      if (m.size() == 2 && m[0].distance < 0.8f * m[1].distance) {
        pa.push_back(ka[m[0].queryIdx].pt);
        pb.push_back(kb[m[0].trainIdx].pt);
      }
    REQUIRE(pa.size() >= 100);
    cv::Mat mask;
    // rendered frames are sub-pixel accurate: RANSAC threshold 0.5 px
    const cv::Mat E = cv::findEssentialMat(pa, pb, Kc, cv::RANSAC, 0.999, 0.5, mask);
    REQUIRE(E.rows == 3);
    cv::Mat R, t;
    cv::recoverPose(E.rowRange(0, 3), pa, pb, Kc, R, t, mask);
    Eigen::Matrix3d Re;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) Re(r, c) = R.at<double>(r, c);
    const Eigen::Matrix3d Rgt = b.pose.R.transpose() * a.pose.R;  // frame a -> frame b camera coordinates
    const double err = rotation_angle_deg(Re.transpose() * Rgt);
    INFO("frame " << frame << ": " << pa.size() << " matches, GT rotation " << rotation_angle_deg(Rgt) << " deg, error " << err << " deg");
    CHECK(err < 0.5);
  }
}

TEST_CASE("every change box is mostly covered by its object's rendered pixels (pair mode dataset)", "[sim]") {
  sim::Options o = small_options(320, 240, 90);
  o.mode = sim::Mode::Pair;
  o.image_format = "png";
  o.task_step = 10;
  const std::string dir = test::temp_dir("sim_pair");
  sim::Simulator s(o);
  const sim::SimulationStats st = s.write(dir);
  CHECK(st.traversals == 2);
  CHECK(st.frames == 180);
  REQUIRE(st.tasks >= 2);
  const Json tasks = Json::parse_file(dir + "/tasks.json");
  CHECK(tasks.at("exclusion").as_int() == 0);
  int boxes = 0;
  for (const Json& t : tasks.at("tasks").as_array()) {
    const std::string q = t.at("query").as_string();
    REQUIRE(q.rfind("query/", 0) == 0);
    REQUIRE(std::filesystem::exists(dir + "/" + q));
    const int idx = std::stoi(q.substr(6, 6));
    // the query image on disk is the rendered frame (PNG is lossless)
    const sim::RenderedFrame f = s.render(1, idx);
    const cv::Mat disk = cv::imread(dir + "/" + q);
    REQUIRE(cv::norm(disk, f.image, cv::NORM_INF) == 0);
    // query_pose matches the traversal's pose; query_frame is the nearest map frame
    const auto& qp = t.at("query_pose").as_array();
    REQUIRE(qp.size() == 12);
    CHECK(std::abs(qp[3].as_number() - f.pose.t.x()) < 1e-6);
    const int qf = static_cast<int>(t.at("query_frame").as_int());
    CHECK((s.pose(0, qf).t - f.pose.t).norm() < 1.0);
    const auto& ch = t.at("changes").as_array();
    const auto& ids = t.at("change_ids").as_array();
    REQUIRE(ch.size() == ids.size());
    for (std::size_t k = 0; k < ch.size(); ++k) {
      const int x0 = static_cast<int>(ch[k].at(0).as_number()), y0 = static_cast<int>(ch[k].at(1).as_number());
      const int x1 = static_cast<int>(ch[k].at(2).as_number()), y1 = static_cast<int>(ch[k].at(3).as_number());
      REQUIRE(x1 > x0);
      REQUIRE(y1 > y0);
      const cv::Mat m = f.object_ids(cv::Rect(x0, y0, x1 - x0, y1 - y0)) == static_cast<int>(ids[k].as_int());
      const double cover = cv::countNonZero(m) / static_cast<double>((x1 - x0) * (y1 - y0));
      INFO(q << " box " << k << " object " << ids[k].as_int() << " coverage " << cover);
      CHECK(cover >= 0.5);
      ++boxes;
    }
  }
  CHECK(boxes == st.change_boxes);
  // The folder opens as a sequence with poses and intrinsics.
  auto seq = Sequence::Open(dir);
  CHECK(seq->size() == 90);
  CHECK(seq->has_poses());
  REQUIRE(seq->intrinsics());
  CHECK(seq->intrinsics()->fx == Approx(o.fx));
  CHECK(std::filesystem::exists(dir + "/query_poses.txt"));
  CHECK(read_poses_file(dir + "/query_poses.txt").size() == 90);
  const Json objects = Json::parse_file(dir + "/objects.json");
  CHECK(objects.at("frames").size() == 90);
  CHECK(objects.at("query_frames").size() == 90);
}

TEST_CASE("loop mode revisits places after more than 400 frames", "[sim]") {
  sim::Options o = small_options(64, 48, 2000);
  sim::Simulator s(o);
  CHECK(s.route_length() > 400);
  // the first frame whose place was seen > 400 frames before
  int first = -1;
  for (int q = 401; q < o.frames && first < 0; ++q)
    for (int r = 0; r < q - 400; ++r)
      if ((s.pose(0, r).t - s.pose(0, q).t).norm() < 5) {
        first = q;
        break;
      }
  INFO("first revisit at frame " << first);
  REQUIRE(first > 400);
  // car-like motion: 0.2 .. 0.5 m per frame at 20 Hz, heading changes smooth
  double max_step = 0, min_step = 1e9, max_turn = 0, total_turn = 0;
  for (int f = 1; f < o.frames; ++f) {
    const double d = (s.pose(0, f).t - s.pose(0, f - 1).t).norm();
    max_step = std::max(max_step, d);
    min_step = std::min(min_step, d);
    const double turn = rotation_angle_deg(s.pose(0, f - 1).R.transpose() * s.pose(0, f).R);
    max_turn = std::max(max_turn, turn);
    if (f < first) total_turn += turn;
  }
  CHECK(max_step < 0.5);
  CHECK(min_step > 0.15);  // tight corners: ~4 m/s on the inner lane
  CHECK(max_turn < 3.0);
  CHECK(total_turn > 300);  // a whole loop of corners (360 degrees of heading, plus jitter)
}

TEST_CASE("rendering is deterministic for a seed, also across thread counts", "[sim]") {
  sim::Options o = small_options(160, 120, 20);
  sim::Simulator a(o), b(o);
  const int threads = cv::getNumThreads();
  const sim::RenderedFrame fa = a.render(0, 7);
  cv::setNumThreads(1);
  const sim::RenderedFrame fb = b.render(0, 7);
  cv::setNumThreads(threads);
  CHECK(cv::norm(fa.image, fb.image, cv::NORM_INF) == 0);
  CHECK(cv::norm(fa.object_ids, fb.object_ids, cv::NORM_INF) == 0);
  REQUIRE(fa.objects.size() == fb.objects.size());
  o.seed = 2;
  sim::Simulator c(o);
  CHECK(cv::norm(fa.image, c.render(0, 7).image, cv::NORM_L1) > 0);
}

TEST_CASE("objects carry ids, classes, boxes and occlusion consistent with the id image", "[sim]") {
  sim::Simulator s(small_options(320, 240, 200));
  std::set<std::string> classes;
  for (int frame = 0; frame < 200; frame += 25) {
    const sim::RenderedFrame f = s.render(0, frame);
    for (const sim::ObjectView& v : f.objects) {
      classes.insert(v.class_name);
      const cv::Mat m = f.object_ids == v.id;
      CHECK(cv::countNonZero(m) == v.pixels);
      const cv::Rect r = cv::boundingRect(m);
      CHECK(r.x == v.box.x0);
      CHECK(r.y == v.box.y0);
      CHECK(r.x + r.width == v.box.x1);
      CHECK(r.y + r.height == v.box.y1);
      CHECK(v.occlusion >= 0);
      CHECK(v.occlusion <= 1);
      CHECK(v.full_box.x0 <= v.box.x0);
      CHECK(v.full_box.x1 >= v.box.x1);
      CHECK(v.dynamic == (v.class_name != "parked_car"));
    }
  }
  CHECK(classes.count("parked_car"));
  CHECK(classes.count("pedestrian"));
  // moving objects move in the world; parked cars stay
  const sim::Options& o = s.options();
  const int parked = 0, car = o.parked_cars, walker = o.parked_cars + o.moving_cars;
  const auto c0 = s.object_position(car, 0.0, 0), c1 = s.object_position(car, 1.0, 0);
  REQUIRE(c0);
  REQUIRE(c1);
  CHECK((*c0 - *c1).norm() > 5);
  const auto w0 = s.object_position(walker, 0.0, 0), w1 = s.object_position(walker, 1.0, 0);
  CHECK((*w0 - *w1).norm() > 0.9);
  CHECK((*w0 - *w1).norm() < 1.7);
  const auto p0 = s.object_position(parked, 0.0, 0), p1 = s.object_position(parked, 1.0, 0);
  CHECK(p0.has_value() == p1.has_value());
  if (p0) CHECK((*p0 - *p1).norm() < 1e-9);
}

TEST_CASE("lighting differs between the traversals of pair mode", "[sim]") {
  sim::Options o = small_options(160, 120, 5);
  o.mode = sim::Mode::Pair;
  sim::Simulator s(o);
  const cv::Scalar m0 = cv::mean(s.render(0, 2).image), m1 = cv::mean(s.render(1, 2).image);
  CHECK(std::abs((m0[0] + m0[1] + m0[2]) - (m1[0] + m1[1] + m1[2])) > 15);
  sim::Lighting l;
  l.gain = 0.5;
  o.lighting = {l, l};
  sim::Simulator dark(o);
  CHECK(cv::mean(dark.render(0, 2).image)[1] < 0.75 * m0[1]);
}

TEST_CASE("bad options and arguments throw naming the value", "[sim]") {
  sim::Options o = small_options();
  o.frames = 0;
  CHECK_THROWS_WITH(sim::Simulator(o), Catch::Contains("frames"));
  o = small_options();
  o.width = 4;
  CHECK_THROWS_WITH(sim::Simulator(o), Catch::Contains("size"));
  o = small_options();
  o.image_format = "bmp";
  CHECK_THROWS_WITH(sim::Simulator(o), Catch::Contains("bmp"));
  o = small_options();
  o.lighting = {sim::Lighting{}};
  o.lighting[0].gamma = 0;
  CHECK_THROWS_WITH(sim::Simulator(o), Catch::Contains("gamma"));
  o.lighting[0].gamma = 1;
  o.lighting[0].shadows = true;
  CHECK_THROWS_WITH(sim::Simulator(o), Catch::Contains("shadows"));
  CHECK_THROWS_AS(sim::mode_from_string("circle"), std::invalid_argument);
  sim::Simulator s(small_options(64, 48, 3));
  CHECK_THROWS_WITH(s.render(0, 3), Catch::Contains("frame 3"));
  CHECK_THROWS_WITH(s.render(1, 0), Catch::Contains("traversal 1"));
  CHECK_THROWS_WITH(s.object_position(100000, 0, 0), Catch::Contains("100000"));
  CHECK_THROWS_AS(s.write(""), std::invalid_argument);
}
