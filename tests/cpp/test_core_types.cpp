#include <cmath>

#include "changedet/core.hpp"
#include "changedet/version.hpp"
#include "test_util.hpp"

using namespace changedet;

TEST_CASE("version() matches the configured version", "[core]") {
  REQUIRE(version() == CHANGEDET_VERSION_STRING);
  REQUIRE(!version().empty());
}

TEST_CASE("Pose composes, inverts and round-trips through 12 numbers", "[core]") {
  const Eigen::Matrix3d R = Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  const Pose a(R, Eigen::Vector3d(1, -2, 3));
  const Pose id = a * a.inverse();
  REQUIRE(id.R.isIdentity(1e-12));
  REQUIRE(id.t.norm() < 1e-12);
  const Pose b = Pose::from_row_major(a.to_row_major());
  REQUIRE((b.R - a.R).norm() < 1e-15);
  REQUIRE(a.rotation_deg() == Approx(0.3 * 180 / M_PI));
  const Eigen::Vector3d p(0.5, 0.1, 2);
  REQUIRE(((a * b.inverse()) * p - p).norm() < 1e-12);
  std::array<double, 12> bad = a.to_row_major();
  bad[5] = NAN;
  REQUIRE_THROWS_AS(Pose::from_row_major(bad), std::invalid_argument);
}

TEST_CASE("CameraIntrinsics projects, scales and checks", "[core]") {
  CameraIntrinsics k(700, 710, 320, 240, 640, 480);
  const Eigen::Vector2d uv = k.project(Eigen::Vector3d(0.1, -0.2, 2));
  REQUIRE(uv.x() == Approx(355));
  REQUIRE(uv.y() == Approx(169));
  const CameraIntrinsics h = k.scaled(0.5, 0.5);
  REQUIRE(h.fx == Approx(350));
  REQUIRE(h.width == 320);
  REQUIRE(h.cx == Approx(159.75));
  REQUIRE_THROWS_AS(CameraIntrinsics(0, 1, 0, 0).check(), std::invalid_argument);
  REQUIRE_THROWS_WITH(CameraIntrinsics(NAN, 1, 0, 0).check(), Catch::Contains("fx"));
  REQUIRE_NOTHROW(k.check());
}

TEST_CASE("Box intersection, IoU and clipping", "[core]") {
  const Box a(0, 0, 10, 10), b(5, 5, 15, 15);
  REQUIRE(a.intersect(b).area() == Approx(25));
  REQUIRE(a.iou(b) == Approx(25.0 / 175.0));
  REQUIRE(a.contains(0, 0));
  REQUIRE_FALSE(a.contains(10, 5));
  REQUIRE(Box(-5, -5, 20, 3).clipped(8, 8).area() == Approx(24));
  REQUIRE(Box(3, 3, 1, 1).empty());
}

TEST_CASE("FeatureSet::check rejects mismatched rows and NaN descriptors", "[core]") {
  FeatureSet fs;
  fs.keypoints.resize(2);
  fs.descriptors = cv::Mat::zeros(2, 4, CV_32F);
  REQUIRE_NOTHROW(fs.check());
  fs.descriptors.at<float>(1, 2) = NAN;
  REQUIRE_THROWS_WITH(fs.check(), Catch::Contains("NaN"));
  fs.descriptors = cv::Mat::zeros(3, 4, CV_32F);
  REQUIRE_THROWS_AS(fs.check(), std::invalid_argument);
}

TEST_CASE("Track frame bookkeeping", "[core]") {
  Track t;
  t.start_frame = 5;
  t.points = {{1, 1}, {2, 2}, {3, 3}};
  REQUIRE(t.end_frame() == 7);
  REQUIRE(t.covers(6));
  REQUIRE_FALSE(t.covers(8));
  REQUIRE(t.at_frame(7).x == 3);
}

TEST_CASE("ByteWriter/ByteReader round-trip and bound every read", "[core]") {
  ByteWriter w;
  w.put_u32(7);
  w.put_f64(-1.5);
  w.put_string("hello");
  w.put_vector(std::vector<float>{1, 2, 3});
  cv::Mat m(3, 4, CV_32FC2);
  cv::randu(m, -1, 1);
  w.put_mat(m);
  const auto bytes = w.take();
  ByteReader r(bytes, "test");
  REQUIRE(r.get_u32() == 7);
  REQUIRE(r.get_f64() == -1.5);
  REQUIRE(r.get_string() == "hello");
  REQUIRE(r.get_vector<float>() == std::vector<float>{1, 2, 3});
  const cv::Mat m2 = r.get_mat();
  REQUIRE(cv::norm(m, m2, cv::NORM_INF) == 0);
  REQUIRE(r.at_end());
  REQUIRE_NOTHROW(r.expect_end());
  // A count larger than the bytes left is refused before allocating.
  ByteWriter huge;
  huge.put_u64(~0ull);
  const auto hb = huge.take();
  ByteReader hr(hb, "huge");
  REQUIRE_THROWS_WITH(hr.get_vector<double>(), Catch::Contains("huge") && Catch::Contains("count"));
  ByteReader tr(bytes.data(), 2, "short");
  REQUIRE_THROWS_AS(tr.get_u32(), IoError);
}
