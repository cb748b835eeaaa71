// Tests of the street-scene simulator: geometry against the ground truth (facade corners,
// KLT and five-point relative pose on rendered frames), change boxes against rendered
// object pixels, determinism, the dataset folder, bad input.
#include "test_util.hpp"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <thread>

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

// ---- shadow geometry, computed here from the world's surfaces -----------------------------
constexpr double kPi = 3.14159265358979323846;

// Unit vector towards the sun (world: y down), as Lighting defines azimuth and elevation.
Eigen::Vector3d towards_sun(const sim::Lighting& l) {
  const double az = l.sun_azimuth_deg * kPi / 180, el = l.sun_elevation_deg * kPi / 180;
  return {std::cos(el) * std::sin(az), -std::sin(el), std::cos(el) * std::cos(az)};
}

// World point of a pixel from the rendered depth.
Eigen::Vector3d world_point(const CameraIntrinsics& K, const sim::RenderedFrame& f, int x, int y) {
  const double z = f.depth.at<float>(y, x);
  return f.pose * Eigen::Vector3d((x - K.cx) / K.fx * z, (y - K.cy) / K.fy * z, z);
}

// An oriented box: centre + half-axis vectors (orthogonal).
struct OBox {
  Eigen::Vector3d c, a[3];
};

// Whether the ray P + t L (t > t_min) passes through the box.
bool ray_hits(const OBox& b, const Eigen::Vector3d& P, const Eigen::Vector3d& L, double t_min = 1e-3) {
  double tin = -1e300, tout = 1e300;
  for (const Eigen::Vector3d& ax : b.a) {
    const double aa = ax.squaredNorm(), pc = (P - b.c).dot(ax), lc = L.dot(ax);
    if (std::abs(lc) < 1e-12) {
      if (std::abs(pc) > aa) return false;
      continue;
    }
    double t1 = (-aa - pc) / lc, t2 = (aa - pc) / lc;
    if (t1 > t2) std::swap(t1, t2);
    tin = std::max(tin, t1);
    tout = std::min(tout, t2);
  }
  return tin <= tout && tout > t_min;
}

// A parallelogram (corner O, edges U, V) thickened by m on every side: a box containing every
// point within m of it.
OBox thickened(const Eigen::Vector3d& O, const Eigen::Vector3d& U, const Eigen::Vector3d& V, double m) {
  const Eigen::Vector3d n = U.cross(V).normalized();
  OBox b;
  b.c = O + U / 2 + V / 2;
  b.a[0] = U / 2 + m * U.normalized();
  b.a[1] = V / 2 + m * V.normalized();
  // U and V of the world's quads are orthogonal (walls, poles, foliage, signs, kerbs)
  b.a[2] = m * n;
  return b;
}

// Static solids that may shade the road, as thickened boxes (every non-horizontal surface,
// and each building's roof, which is not a surface).
std::vector<OBox> static_occluders(const std::vector<sim::Surface>& surfaces, double m) {
  std::vector<OBox> out;
  for (const sim::Surface& s : surfaces) {
    const Eigen::Vector3d n = s.U.cross(s.V).normalized();
    if (std::abs(n.y()) > 0.99) continue;  // road, pavement tops, ground: below every ray from the road
    out.push_back(thickened(s.corner, s.U, s.V, m));
    if (s.kind != "facade") continue;
    // the roof: the facade's top edge times the top edge of the side wall at its corner
    for (const sim::Surface& t : surfaces) {
      if (t.kind != "building_side" || t.owner != s.owner) continue;
      for (const Eigen::Vector3d& end : {t.corner, Eigen::Vector3d(t.corner + t.U)}) {
        const Eigen::Vector3d other = end == t.corner ? Eigen::Vector3d(t.corner + t.U) : t.corner;
        if ((end - s.corner).norm() < 1e-6 && (other - (s.corner + s.U)).norm() > 1e-6) {
          out.push_back(thickened(s.corner, s.U, other - s.corner, m));
        }
      }
    }
  }
  return out;
}

// Whether the ray from P towards the sun enters a facade, building side or wall at least m
// inside its edges, where the sun meets the face at least at cos_min (not grazing).
bool surely_shadowed(const std::vector<sim::Surface>& surfaces, const Eigen::Vector3d& P, const Eigen::Vector3d& L, double m,
                     double cos_min) {
  for (const sim::Surface& s : surfaces) {
    if (s.kind != "facade" && s.kind != "building_side" && s.kind != "wall") continue;
    const Eigen::Vector3d N = s.U.cross(s.V);
    const double den = L.dot(N);
    if (std::abs(den) < cos_min * N.norm()) continue;
    const double t = (s.corner - P).dot(N) / den;
    if (t <= 0.1) continue;
    const Eigen::Vector3d X = P + t * L - s.corner;
    const double u = X.dot(s.U) / s.U.squaredNorm() * s.U.norm(), v = X.dot(s.V) / s.V.squaredNorm() * s.V.norm();
    if (u >= m && u <= s.U.norm() - m && v >= m && v <= s.V.norm() - m) return true;
  }
  return false;
}

int brightness(const cv::Mat& img, int x, int y) {
  const cv::Vec3b& p = img.at<cv::Vec3b>(y, x);
  return p[0] + p[1] + p[2];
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
    REQUIRE(s.lighting(0, frame).shadows);  // the default first lap: clear day with cast shadows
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
  // default: the map traversal (clear day) has cast shadows, the overcast query not
  CHECK(s.lighting(0, 2).shadows);
  CHECK_FALSE(s.lighting(1, 2).shadows);
  CHECK(sim::default_lighting().size() == 4);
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
  o.lighting[0].sun_elevation_deg = 95;
  CHECK_THROWS_WITH(sim::Simulator(o), Catch::Contains("sun_elevation_deg"));
  o.lighting[0].sun_elevation_deg = 40;
  o.lighting[0].shadows = true;
  CHECK_NOTHROW(sim::Simulator(o));
  CHECK_THROWS_AS(sim::mode_from_string("circle"), std::invalid_argument);
  sim::Simulator s(small_options(64, 48, 3));
  CHECK_THROWS_WITH(s.render(0, 3), Catch::Contains("frame 3"));
  CHECK_THROWS_WITH(s.render(1, 0), Catch::Contains("traversal 1"));
  CHECK_THROWS_WITH(s.object_position(100000, 0, 0), Catch::Contains("100000"));
  CHECK_THROWS_AS(s.write(""), std::invalid_argument);
}

// ---- cast shadows ------------------------------------------------------------------------------

TEST_CASE("cast shadows: road points the world hides from the sun get the ambient share, sun-lit ones are unchanged", "[sim][shadows]") {
  sim::Options o = small_options(640, 480, 400);
  o.parked_cars = o.moving_cars = o.pedestrians = 0;  // the static world: occluders are its surfaces
  o.noise_sigma = 0;
  sim::Lighting l;  // linear tone curve: pixel values are proportional to the shading
  l.gain = 1;
  l.gamma = 1;
  l.ambient = 0.6;
  l.sun_elevation_deg = 40;
  const double lam = std::sin(l.sun_elevation_deg * kPi / 180);  // the road's Lambert term
  const double expected = l.ambient / (l.ambient + (1 - l.ambient) * lam);
  std::vector<double> shares;
  for (double az : {35.0, 215.0, 120.0}) {
    l.sun_azimuth_deg = az;
    l.shadows = false;
    o.lighting = {l};
    const sim::Simulator off(o);
    l.shadows = true;
    o.lighting = {l};
    const sim::Simulator on(o);
    const CameraIntrinsics K = on.intrinsics();
    const Eigen::Vector3d L = towards_sun(l);
    int shadowed = 0, lit = 0, lit_changed = 0, ratio_bad = 0;
    double ratio_sum = 0, ratio_min = 1e9, ratio_max = 0;
    for (int frame : {10, 120, 330}) {
      const sim::RenderedFrame a = off.render(0, frame), b = on.render(0, frame);
      // Surfaces that can shade road points within 20 m: the tallest building is < 22 m, so at
      // 40 deg elevation a sun ray from the road passes its top within 27 m.
      std::vector<sim::Surface> local;
      for (const sim::Surface& srf : on.surfaces()) {
        const Eigen::Vector3d c = srf.corner + srf.U / 2 + srf.V / 2;
        if ((c - a.pose.t).norm() - (srf.U.norm() + srf.V.norm()) / 2 < 60) local.push_back(srf);
      }
      const std::vector<OBox> near = static_occluders(local, 1.5);
      for (int y = 0; y < K.height; y += 4)
        for (int x = 0; x < K.width; x += 4) {
          const int sid = a.surface_ids.at<int>(y, x);
          if (sid < 0 || on.surfaces()[sid].kind != "road" || a.depth.at<float>(y, x) > 20) continue;
          const Eigen::Vector3d P = world_point(K, a, x, y);
          if (surely_shadowed(local, P, L, 1.5, 0.4)) {
            const int va = brightness(a.image, x, y), vb = brightness(b.image, x, y);
            if (va < 90) continue;  // too dark for a precise ratio
            const double r = static_cast<double>(vb) / va;
            ++shadowed;
            ratio_sum += r;
            ratio_min = std::min(ratio_min, r);
            ratio_max = std::max(ratio_max, r);
            ratio_bad += std::abs(r - expected) > 0.03;
          } else if (std::none_of(near.begin(), near.end(), [&](const OBox& bx) { return ray_hits(bx, P, L); })) {
            ++lit;
            lit_changed += cv::norm(a.image.at<cv::Vec3b>(y, x), b.image.at<cv::Vec3b>(y, x), cv::NORM_INF) > 0;
          }
        }
    }
    const double mean = shadowed ? ratio_sum / shadowed : 0;
    INFO("sun azimuth " << az << ": " << shadowed << " surely shadowed road samples, brightness ratio mean " << mean << " (min "
                        << ratio_min << ", max " << ratio_max << ", expected " << expected << "), " << lit << " surely lit, "
                        << lit_changed << " of them changed");
    CHECK(shadowed >= 100);
    CHECK(lit >= 100);
    CHECK(std::abs(mean - expected) < 0.01);
    CHECK(ratio_bad == 0);
    CHECK(lit_changed == 0);
    shares.push_back(static_cast<double>(shadowed) / std::max(1, shadowed + lit));
  }
  INFO("shadowed share of the classified road samples: sun at 35 deg " << shares[0] << ", 215 deg " << shares[1] << ", 120 deg " << shares[2]);
  CHECK(std::abs(shares[0] - shares[1]) > 0.05);
  CHECK(std::abs(shares[0] - shares[2]) > 0.05);
}

TEST_CASE("cast shadows do not change the ground truth, are deterministic, and darken the image", "[sim][shadows]") {
  sim::Options o = small_options(320, 240, 300);
  o.moving_cars = 30;  // many objects: their shadows on each other and on the street
  o.pedestrians = 80;
  o.lighting = sim::default_lighting();
  for (auto& l : o.lighting) l.shadows = false;
  const sim::Simulator off(o);
  o.lighting = sim::default_lighting();
  const sim::Simulator on(o), on2(o);
  const int threads = cv::getNumThreads();
  for (int frame : {0, 100, 250}) {
    REQUIRE(on.lighting(0, frame).shadows);
    const sim::RenderedFrame a = off.render(0, frame), b = on.render(0, frame);
    CHECK(cv::norm(a.depth, b.depth, cv::NORM_INF) == 0);
    CHECK(cv::norm(a.object_ids, b.object_ids, cv::NORM_INF) == 0);
    CHECK(cv::norm(a.surface_ids, b.surface_ids, cv::NORM_INF) == 0);
    CHECK((a.pose.t - b.pose.t).norm() == 0);
    CHECK((a.pose.R - b.pose.R).norm() == 0);
    REQUIRE(a.objects.size() == b.objects.size());
    for (std::size_t k = 0; k < a.objects.size(); ++k) {
      CHECK(a.objects[k].id == b.objects[k].id);
      CHECK(a.objects[k].pixels == b.objects[k].pixels);
      CHECK(a.objects[k].occlusion == b.objects[k].occlusion);
      CHECK(a.objects[k].box.x0 == b.objects[k].box.x0);
      CHECK(a.objects[k].box.y1 == b.objects[k].box.y1);
      CHECK(a.objects[k].full_box.x1 == b.objects[k].full_box.x1);
    }
    // shadows only remove light
    cv::Mat ga, gb;
    cv::cvtColor(a.image, ga, cv::COLOR_BGR2GRAY);
    cv::cvtColor(b.image, gb, cv::COLOR_BGR2GRAY);
    const double darker = cv::countNonZero(gb < ga - 8) / static_cast<double>(ga.total());
    const double brighter = cv::countNonZero(gb > ga + 8) / static_cast<double>(ga.total());
    INFO("frame " << frame << ": " << 100 * darker << " % of the pixels darker with shadows, " << 100 * brighter << " % brighter");
    CHECK(darker > 0.02);
    CHECK(brighter == 0);
    // deterministic: the same frame again, another simulator, one thread
    CHECK(cv::norm(b.image, on.render(0, frame).image, cv::NORM_INF) == 0);
    cv::setNumThreads(1);
    const sim::RenderedFrame c = on2.render(0, frame);
    cv::setNumThreads(threads);
    CHECK(cv::norm(b.image, c.image, cv::NORM_INF) == 0);
  }
}

TEST_CASE("cast shadows: concurrent first renders (the lazily built caster table) agree", "[sim][shadows]") {
  sim::Options o = small_options(160, 120, 50);
  o.lighting = {sim::default_lighting()[0], sim::default_lighting()[2]};
  const sim::Simulator s(o);  // fresh: the first renders race to build the table
  std::vector<cv::Mat> images(4);
  std::vector<std::thread> threads;
  for (int k = 0; k < 4; ++k) threads.emplace_back([&, k] { images[k] = s.render(0, 10 + k % 2).image; });
  for (auto& t : threads) t.join();
  CHECK(cv::norm(images[0], images[2], cv::NORM_INF) == 0);
  CHECK(cv::norm(images[1], images[3], cv::NORM_INF) == 0);
  CHECK(cv::norm(images[0], s.render(0, 10).image, cv::NORM_INF) == 0);
}

TEST_CASE("a moving car's shadow falls where the sun rays through its body hit the road, and moves with it", "[sim][shadows]") {
  sim::Options o = small_options(640, 480, 400);
  o.parked_cars = 0;
  o.pedestrians = 0;
  o.noise_sigma = 0;
  sim::Lighting l;
  l.gain = 1;
  l.gamma = 1;
  l.sun_azimuth_deg = 35;
  l.sun_elevation_deg = 40;
  l.shadows = true;
  o.lighting = {l};
  o.moving_cars = 1;
  const sim::Simulator with_car(o);
  o.moving_cars = 0;
  const sim::Simulator without(o);  // the same static world (objects are drawn after it)
  const CameraIntrinsics K = with_car.intrinsics();
  const Eigen::Vector3d L = towards_sun(l);
  const int car = o.parked_cars;  // the moving car's id
  const double t0 = 3.0, dt = 0.8;
  const auto p0 = with_car.object_position(car, t0, 0), p0b = with_car.object_position(car, t0 + 0.05, 0);
  REQUIRE(p0);
  REQUIRE(p0b);
  Eigen::Vector3d fwd = *p0b - *p0;
  fwd.y() = 0;
  fwd.normalize();
  // A camera 9 m behind the car and 2.5 m up, looking down the car's lane.
  const Eigen::Vector3d down(0, 1, 0);
  const Eigen::Vector3d z = (fwd + Eigen::Vector3d(0, 0.25, 0)).normalized();
  const Eigen::Vector3d x = down.cross(z).normalized();
  Pose cam;
  cam.R.col(0) = x;
  cam.R.col(1) = z.cross(x);
  cam.R.col(2) = z;
  cam.t = *p0 - 9 * fwd - Eigen::Vector3d(0, 2.5, 0);
  std::vector<Eigen::Vector3d> centroids;
  std::vector<OBox> outer_at;  // the car's (widened) box at each time
  for (double t : {t0, t0 + dt}) {
    const auto p = with_car.object_position(car, t, 0), pb = with_car.object_position(car, t + 0.05, 0);
    REQUIRE(p);
    Eigen::Vector3d f = *pb - *p;
    f.y() = 0;
    f.normalize();
    // the car's solids: the body (0.25..0.95 m above the road, 4.2 m x 1.75 m) and cabin
    const Eigen::Vector3d right = down.cross(f).normalized();
    const OBox body{*p + Eigen::Vector3d(0, -0.6, 0), {2.1 * f, 0.875 * right, Eigen::Vector3d(0, 0.35, 0)}};
    const OBox outer{*p + Eigen::Vector3d(0, -0.725, 0), {2.4 * f, 1.175 * right, Eigen::Vector3d(0, 1.0, 0)}};
    const OBox inner{body.c, {1.9 * f, 0.675 * right, Eigen::Vector3d(0, 0.25, 0)}};
    outer_at.push_back(outer);
    const sim::RenderedFrame a = with_car.render_at(cam, t, 0), b = without.render_at(cam, t, 0);
    REQUIRE(std::any_of(a.objects.begin(), a.objects.end(), [&](const sim::ObjectView& v) { return v.id == car && v.pixels > 2000; }));
    int mask = 0, mask_explained = 0, mask_at_start = 0, expected = 0, expected_found = 0;
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    for (int y = 0; y < K.height; ++y)
      for (int xx = 0; xx < K.width; ++xx) {
        if (a.object_ids.at<int>(y, xx) >= 0 || !std::isfinite(a.depth.at<float>(y, xx))) continue;
        const Eigen::Vector3d X = world_point(K, a, xx, y);
        const bool dark = brightness(a.image, xx, y) < 0.93 * brightness(b.image, xx, y);
        if (dark) {
          ++mask;
          sum += X;
          mask_explained += ray_hits(outer, X, L);
          mask_at_start += ray_hits(outer_at.front(), X, L);  // where the car was at t0
        }
        if (ray_hits(inner, X, L)) {
          ++expected;
          expected_found += dark;
        }
      }
    INFO("t = " << t << ": " << mask << " pixels shaded by the car, " << mask_explained << " of them on a sun ray through its box; "
                << expected << " pixels whose sun ray crosses its body, " << expected_found << " of them shaded; "
                << mask_at_start << " shaded pixels on a sun ray through its box at t0");
    REQUIRE(mask >= 300);
    CHECK(mask_explained >= 0.97 * mask);
    REQUIRE(expected >= 200);
    CHECK(expected_found >= 0.97 * expected);
    if (t > t0) CHECK(mask_at_start < 0.5 * mask);  // the shadow left the car's old place
    centroids.push_back(sum / mask);
  }
  const Eigen::Vector3d moved = *with_car.object_position(car, t0 + dt, 0) - *p0;
  const Eigen::Vector3d shadow_moved = centroids[1] - centroids[0];
  INFO("car moved " << moved.norm() << " m, its shadow's centroid " << shadow_moved.norm() << " m; difference "
                    << (moved - shadow_moved).norm() << " m");
  CHECK(moved.norm() > 2);
  CHECK((moved - shadow_moved).norm() < 0.5);  // the visible part of the shadow changes a little
}

TEST_CASE("loop mode: laps blend: shadows fade into a lap without them, and turn with the sun between sunny laps", "[sim][shadows]") {
  sim::Options o = small_options(160, 120, 1700);
  o.noise_sigma = 0;
  sim::Lighting a;
  a.gain = 1;
  a.gamma = 1;
  a.shadows = true;
  sim::Lighting b = a;
  b.shadows = false;
  // find a frame half-way through the blend at the end of the first lap (gain 1 -> 2 shows it)
  sim::Lighting g = b;
  g.gain = 2;
  o.lighting = {b, g};
  int frame = -1;
  double w = 0;
  {
    const sim::Simulator probe(o);
    for (int f = 0; f < o.frames && frame < 0; ++f) {
      w = probe.lighting(0, f).gain - 1;
      if (w > 0.45 && w < 0.55) frame = f;
    }
  }
  REQUIRE(frame > 0);
  o.lighting = {a, b};
  const sim::Simulator fade(o);
  o.lighting = {a, a};
  const sim::Simulator all_on(o);
  o.lighting = {b, b};
  const sim::Simulator all_off(o);
  const cv::Mat x = fade.render(0, frame).image, y = all_on.render(0, frame).image, z = all_off.render(0, frame).image;
  int shaded = 0, bad = 0;
  double worst = 0;
  for (int r = 0; r < x.rows; ++r)
    for (int c = 0; c < x.cols; ++c) {
      const double full = brightness(z, c, r) - brightness(y, c, r);  // what the shadows take at full weight
      if (full < 30) continue;
      ++shaded;
      const double taken = brightness(z, c, r) - brightness(x, c, r);
      const double err = std::abs(taken - (1 - w) * full);
      worst = std::max(worst, err);
      bad += err > 4;
    }
  INFO("frame " << frame << " (blend weight " << w << "): " << shaded << " shaded pixels, worst deviation from the "
                << "weighted fade " << worst << " grey levels (sum of 3 channels)");
  CHECK(shaded >= 100);
  CHECK(bad == 0);
  // Between two laps with shadows, the shadows turn with the blended sun: the frame equals
  // one rendered under that sun throughout.
  sim::Lighting noon = a;
  noon.sun_azimuth_deg = 120;
  noon.sun_elevation_deg = 60;
  o.lighting = {a, noon};
  const sim::Simulator turning(o);
  const sim::Lighting mid = turning.lighting(0, frame);
  CHECK(mid.sun_azimuth_deg > 40);
  CHECK(mid.sun_azimuth_deg < 115);
  o.lighting = {mid};
  const sim::Simulator fixed(o);
  const cv::Mat t = turning.render(0, frame).image;
  CHECK(cv::norm(t, fixed.render(0, frame).image, cv::NORM_INF) == 0);
  CHECK(cv::norm(t, y, cv::NORM_L1) > 0);  // and differs from the first lap's shadows
}
