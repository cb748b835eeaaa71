// The image-difference baselines on synthetic images with a known change.
#include <opencv2/imgproc.hpp>

#include "changedet/image_difference.hpp"
#include "test_util.hpp"

using namespace changedet;

namespace {
// A textured scene (smooth random blobs), shifted by (dx, dy) pixels.
cv::Mat scene(int dx, int dy) {
  cv::Mat big(300, 400, CV_8U);
  cv::RNG rng(7);
  rng.fill(big, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(big, big, cv::Size(), 4.0);
  cv::normalize(big, big, 0, 255, cv::NORM_MINMAX);
  return big(cv::Rect(40 + dx, 40 + dy, 240, 180)).clone();
}
}  // namespace

TEST_CASE("flow_difference registers the reference and finds the pasted square", "[image_difference]") {
  cv::Mat query = scene(0, 0);
  const cv::Mat reference = scene(3, 2);  // the camera moved by a few pixels
  query(cv::Rect(100, 70, 30, 30)).setTo(cv::Scalar(255));
  const cv::Mat d = imgdiff::flow_difference(query, {reference});
  REQUIRE(d.type() == CV_32F);
  REQUIRE(d.size() == query.size());
  const auto v = imgdiff::sample(d, {{115, 85}, {40, 40}, {200, 150}});
  INFO("inside " << v[0] << ", outside " << v[1] << " / " << v[2]);
  REQUIRE(v[0] > 4 * std::max(v[1], v[2]));
  // Without registration the shifted scene itself differs everywhere.
  const cv::Mat plain = imgdiff::background_difference(query, reference);
  REQUIRE(imgdiff::sample(plain, {{40, 40}})[0] > v[1]);
  REQUIRE_THROWS_WITH(imgdiff::flow_difference(query, {}), Catch::Contains("no reference"));
}

TEST_CASE("median_background removes an object that moves through a static view", "[image_difference]") {
  const cv::Mat clean = scene(0, 0);
  std::vector<cv::Mat> frames;
  for (int k = 0; k < 7; ++k) {
    cv::Mat f = clean.clone();
    f(cv::Rect(10 + 30 * k, 60, 20, 20)).setTo(cv::Scalar(0));  // an object at another place each frame
    frames.push_back(f);
  }
  const cv::Mat median = imgdiff::median_background(frames);
  REQUIRE(cv::norm(median, clean, cv::NORM_INF) == 0);
  double mean = -1;
  REQUIRE(imgdiff::is_static_viewpoint(frames, median, 12.0, &mean));
  REQUIRE(mean < 12.0);
  std::vector<cv::Mat> moving;
  for (int k = 0; k < 5; ++k) moving.push_back(scene(8 * k, 5 * k));
  REQUIRE_FALSE(imgdiff::is_static_viewpoint(moving, imgdiff::median_background(moving)));
  cv::Mat query = clean.clone();
  query(cv::Rect(150, 100, 20, 20)).setTo(cv::Scalar(255));
  const cv::Mat d = imgdiff::background_difference(query, median);
  REQUIRE(imgdiff::sample(d, {{160, 110}})[0] > 50);
  REQUIRE(imgdiff::sample(d, {{30, 30}})[0] < 1);
  REQUIRE_THROWS_WITH(imgdiff::median_background({clean, cv::Mat(10, 10, CV_8U, cv::Scalar(0))}),
                      Catch::Contains("frames of"));
}

TEST_CASE("sample reads bilinearly and clamps to the border", "[image_difference]") {
  cv::Mat m = (cv::Mat_<float>(2, 2) << 0, 10, 20, 30);
  const auto v = imgdiff::sample(m, {{0.5f, 0.5f}, {1, 0}, {-5, 7}});
  REQUIRE(v[0] == Approx(15));
  REQUIRE(v[1] == Approx(10));
  REQUIRE(v[2] == Approx(20));
  REQUIRE_THROWS(imgdiff::sample(cv::Mat(2, 2, CV_8U), {{0, 0}}));
  REQUIRE_THROWS(imgdiff::sample(m, {{NAN, 0}}));
  imgdiff::DifferenceOptions bad;
  bad.sigma = -1;
  REQUIRE_THROWS_WITH(bad.check(), Catch::Contains("sigma"));
}
