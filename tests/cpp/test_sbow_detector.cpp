// Harris-Laplace detector and the repeatability protocol.
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/sbow.hpp"
#include "test_util.hpp"

using namespace changedet;
using namespace changedet::sbow;

namespace {

cv::Matx33d read_h13(const std::string& path) {
  cv::FileStorage fs(path, cv::FileStorage::READ);
  cv::Mat H;
  fs["H13"] >> H;
  H.convertTo(H, CV_64F);
  return cv::Matx33d(H);
}

// A synthetic image with blobs and corners of several sizes.
cv::Mat synthetic(int w = 320, int h = 240) {
  cv::Mat img(h, w, CV_8U, cv::Scalar(40));
  cv::RNG rng(7);
  for (int i = 0; i < 40; ++i) {
    const int x = rng.uniform(10, w - 40), y = rng.uniform(10, h - 40), s = rng.uniform(4, 30);
    cv::rectangle(img, cv::Rect(x, y, s, s), cv::Scalar(rng.uniform(120, 255)), cv::FILLED);
  }
  cv::GaussianBlur(img, img, cv::Size(3, 3), 0.8);
  return img;
}

}  // namespace

TEST_CASE("HarrisLaplaceOptions::check names the bad field", "[sbow]") {
  HarrisLaplaceOptions o;
  REQUIRE_NOTHROW(o.check());
  o.sigma0 = 0.1;
  REQUIRE_THROWS_WITH(o.check(), Catch::Contains("sigma0"));
  o = HarrisLaplaceOptions();
  o.alpha = 0.3;
  REQUIRE_THROWS_AS(HarrisLaplace::create(o), std::invalid_argument);
  o = HarrisLaplaceOptions();
  o.scales_per_octave = 0;
  REQUIRE_THROWS_WITH(o.check(), Catch::Contains("scales_per_octave"));
  o = HarrisLaplaceOptions();
  o.max_features = -1;
  REQUIRE_THROWS_WITH(o.check(), Catch::Contains("max_features"));
}

TEST_CASE("HarrisLaplace detects multi-scale corners with SIFT-packed keypoints", "[sbow]") {
  const cv::Mat img = synthetic();
  auto det = HarrisLaplace::create();
  std::vector<cv::KeyPoint> kps;
  det->detect(img, kps);
  REQUIRE(kps.size() > 20);
  float smin = 1e9f, smax = 0;
  for (const auto& k : kps) {
    REQUIRE(k.pt.x >= 0);
    REQUIRE(k.pt.y >= 0);
    REQUIRE(k.pt.x < img.cols);
    REQUIRE(k.pt.y < img.rows);
    REQUIRE(k.size > 0);
    REQUIRE(k.response > 0);
    REQUIRE((k.octave & 255) < 8);
    REQUIRE(((k.octave >> 8) & 255) <= 2);
    smin = std::min(smin, k.size);
    smax = std::max(smax, k.size);
  }
  REQUIRE(smax > 3 * smin);  // several scales found
  // Strongest first, deterministic.
  for (std::size_t i = 1; i < kps.size(); ++i) REQUIRE(kps[i - 1].response >= kps[i].response);
  std::vector<cv::KeyPoint> again;
  det->detect(img, again);
  REQUIRE(again.size() == kps.size());
  for (std::size_t i = 0; i < kps.size(); ++i) REQUIRE(again[i].pt == kps[i].pt);

  // max_features caps the count.
  HarrisLaplaceOptions o;
  o.max_features = 10;
  std::vector<cv::KeyPoint> few;
  HarrisLaplace(o).detect(img, few);
  REQUIRE(few.size() == 10);
  for (int i = 0; i < 10; ++i) REQUIRE(few[i].pt == kps[i].pt);
}

TEST_CASE("HarrisLaplace finds the characteristic scale of a blob-corner at two zooms", "[sbow]") {
  // The same square at two sizes: the corner's characteristic scale must follow the zoom.
  auto one = [](int side) {
    cv::Mat img(256, 256, CV_8U, cv::Scalar(0));
    cv::rectangle(img, cv::Rect(128 - side / 2, 128 - side / 2, side, side), cv::Scalar(255), cv::FILLED);
    cv::GaussianBlur(img, img, cv::Size(0, 0), 1.0);
    std::vector<cv::KeyPoint> kps;
    HarrisLaplace().detect(img, kps);
    REQUIRE(!kps.empty());
    return kps[0].size;
  };
  const float s1 = one(24), s2 = one(48);
  REQUIRE(s2 / s1 == Approx(2.0).epsilon(0.3));
}

TEST_CASE("HarrisLaplace honours the mask and rejects bad input", "[sbow]") {
  const cv::Mat img = synthetic();
  cv::Mat mask(img.size(), CV_8U, cv::Scalar(0));
  mask(cv::Rect(0, 0, img.cols / 2, img.rows)).setTo(255);
  std::vector<cv::KeyPoint> kps;
  auto det = HarrisLaplace::create();
  det->detect(img, kps, mask);
  REQUIRE(!kps.empty());
  for (const auto& k : kps) REQUIRE(k.pt.x < img.cols / 2 + 1);
  REQUIRE_THROWS_AS(det->detect(cv::Mat(), kps), std::invalid_argument);
  REQUIRE_THROWS_WITH(det->detect(cv::Mat(100, 100, CV_32F, cv::Scalar(0)), kps), Catch::Contains("8-bit"));
  REQUIRE_THROWS_WITH(det->detect(img, kps, cv::Mat(10, 10, CV_8U)), Catch::Contains("mask"));
  REQUIRE_THROWS_WITH(det->detect(cv::Mat(8, 8, CV_8U, cv::Scalar(0)), kps), Catch::Contains("too small"));
}

TEST_CASE("HarrisLaplace::compute gives one SIFT descriptor per keypoint", "[sbow]") {
  const cv::Mat img = synthetic();
  auto det = HarrisLaplace::create();
  std::vector<cv::KeyPoint> kps;
  cv::Mat desc;
  det->detectAndCompute(img, cv::noArray(), kps, desc);
  REQUIRE(desc.rows == static_cast<int>(kps.size()));
  REQUIRE(desc.cols == 128);
  REQUIRE(desc.type() == CV_32F);
  REQUIRE(cv::norm(desc.row(0)) > 0);
  // compute on the provided keypoints equals detectAndCompute.
  cv::Mat desc2;
  det->compute(img, kps, desc2);
  REQUIRE(cv::norm(desc, desc2, cv::NORM_INF) == 0);
  std::vector<cv::KeyPoint> bad = {cv::KeyPoint(10, 10, -1)};
  REQUIRE_THROWS_WITH(det->compute(img, bad, desc2), Catch::Contains("size"));
  std::vector<cv::KeyPoint> none;
  det->compute(img, none, desc2);
  REQUIRE(desc2.rows == 0);
}

TEST_CASE("HarrisLaplace::keypoint packs the SIFT level nearest to sigma", "[sbow]") {
  auto oct = [](const cv::KeyPoint& k) { return std::make_pair(k.octave & 255, (k.octave >> 8) & 255); };
  const cv::KeyPoint a = HarrisLaplace::keypoint(10, 20, 1.6f, 0.5f);
  REQUIRE(a.size == 3.2f);
  REQUIRE(a.pt == cv::Point2f(10, 20));
  REQUIRE(a.response == 0.5f);
  REQUIRE(a.angle == 0.0f);
  REQUIRE(oct(a) == std::make_pair(0, 0));
  REQUIRE(oct(HarrisLaplace::keypoint(0, 0, 3.2f)) == std::make_pair(1, 0));
  REQUIRE(oct(HarrisLaplace::keypoint(0, 0, 2.54f)) == std::make_pair(0, 2));
  REQUIRE(oct(HarrisLaplace::keypoint(0, 0, 12.0f)) == std::make_pair(3, 0));
  REQUIRE(oct(HarrisLaplace::keypoint(0, 0, 0.7f)) == std::make_pair(0, 0));
  REQUIRE_THROWS_WITH(HarrisLaplace::keypoint(0, 0, -1.0f), Catch::Contains("sigma"));
  // Huge keypoints on a small image still get descriptors (octave clamped for SIFT).
  cv::Mat img = synthetic();
  std::vector<cv::KeyPoint> kps = {HarrisLaplace::keypoint(160, 120, 400.0f)};
  cv::Mat d;
  HarrisLaplace().compute(img, kps, d);
  REQUIRE(d.rows == 1);
}

TEST_CASE("repeatability: exact on known geometry", "[sbow]") {
  std::vector<cv::KeyPoint> a = {cv::KeyPoint(50, 50, 4), cv::KeyPoint(100, 80, 8), cv::KeyPoint(150, 30, 3)};
  const cv::Size sz(200, 120);
  auto r = repeatability(a, a, cv::Matx33d::eye(), sz, sz);
  REQUIRE(r.correspondences == 3);
  REQUIRE(r.repeatability == Approx(1.0));
  // A zoom by 2 with keypoints following it: every region corresponds.
  std::vector<cv::KeyPoint> b;
  for (auto k : a) b.emplace_back(2 * k.pt.x, 2 * k.pt.y, 2 * k.size);
  r = repeatability(a, b, cv::Matx33d(2, 0, 0, 0, 2, 0, 0, 0, 1), sz, cv::Size(400, 240));
  REQUIRE(r.correspondences == 3);
  // ... but not when the scale is wrong (area ratio 4 -> overlap error 75 %).
  std::vector<cv::KeyPoint> c;
  for (auto k : a) c.emplace_back(2 * k.pt.x, 2 * k.pt.y, k.size);
  r = repeatability(a, c, cv::Matx33d(2, 0, 0, 0, 2, 0, 0, 0, 1), sz, cv::Size(400, 240));
  REQUIRE(r.correspondences == 0);
  // A shift of half the region radius: overlap error of two equal circles at d = r/2
  // is about 47 %, above 40 %; at d = r/4 about 24 %.
  std::vector<cv::KeyPoint> d1 = {cv::KeyPoint(50 + 3, 50, 4)}, d2 = {cv::KeyPoint(50 + 1.5f, 50, 4)};
  REQUIRE(repeatability({a[0]}, d1, cv::Matx33d::eye(), sz, sz).correspondences == 0);
  REQUIRE(repeatability({a[0]}, d2, cv::Matx33d::eye(), sz, sz).correspondences == 1);
  // One-to-one: two copies of a keypoint match once.
  r = repeatability({a[0], a[0]}, {a[0]}, cv::Matx33d::eye(), sz, sz);
  REQUIRE(r.correspondences == 1);
  REQUIRE(r.repeatability == Approx(1.0));
  // Keypoints outside the common part are not counted.
  r = repeatability(a, a, cv::Matx33d(1, 0, 120, 0, 1, 0, 0, 0, 1), sz, sz);
  REQUIRE(r.common1 == 1);  // only (50, 50) maps into image 2
  REQUIRE_THROWS_WITH(repeatability(a, a, cv::Matx33d::zeros(), sz, sz), Catch::Contains("singular"));
  REQUIRE_THROWS_AS(repeatability(a, a, cv::Matx33d::eye(), sz, sz, 1.5), std::invalid_argument);
}

TEST_CASE("Harris-Laplace repeatability on graf 1->3 is at least SIFT's", "[sbow][data]") {
  const std::string g1p = test::opencv_data("graf1.png"), g3p = test::opencv_data("graf3.png");
  CHANGEDET_REQUIRE_DATA(g1p);
  CHANGEDET_REQUIRE_DATA(test::opencv_data("H1to3p.xml"));
  const cv::Mat g1 = cv::imread(g1p, cv::IMREAD_GRAYSCALE), g3 = cv::imread(g3p, cv::IMREAD_GRAYSCALE);
  const cv::Matx33d H = read_h13(test::opencv_data("H1to3p.xml"));
  std::vector<cv::KeyPoint> k1, k3, s1, s3;
  auto det = HarrisLaplace::create();
  det->detect(g1, k1);
  det->detect(g3, k3);
  const auto ours = repeatability(k1, k3, H, g1.size(), g3.size(), 0.4);
  auto sift = cv::SIFT::create();
  sift->detect(g1, s1);
  sift->detect(g3, s3);
  const auto theirs = repeatability(s1, s3, H, g1.size(), g3.size(), 0.4);
  INFO("ours " << ours.repeatability << " (" << ours.correspondences << " of " << k1.size() << "/" << k3.size()
               << "), SIFT " << theirs.repeatability);
  // Floor 0.33: SIFT's own repeatability on this pair under the same protocol is 33.1 %
  // (docs/sbow.md); the target is "at least SIFT's". Ours measured 38.2 %.
  REQUIRE(ours.repeatability >= 0.33);
  REQUIRE(ours.repeatability >= theirs.repeatability);
  REQUIRE(ours.correspondences >= 150);
}
