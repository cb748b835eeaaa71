// BoLCF local feature extractors: the built-in dense RootSIFT grid, OpenCV dnn networks
// (checked against an ONNX model's stored reference output) and the ONNX tensor reader.
#include <cmath>
#include <filesystem>
#include <fstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/bolcf.hpp"
#include "test_util.hpp"

using namespace changedet;

namespace {
const std::string kConv = "pytorch-converted/test_Conv2d";
}

TEST_CASE("LocalFeatureOptions: checks name the bad field, JSON round trip") {
  LocalFeatureOptions o;
  REQUIRE_NOTHROW(o.check());
  o.grid_cols = 0;
  REQUIRE_THROWS_WITH(o.check(), Catch::Contains("grid_cols"));
  o = LocalFeatureOptions();
  o.patch_scales = {0.2, 1.5};
  REQUIRE_THROWS_WITH(o.check(), Catch::Contains("patch_scales"));
  o = LocalFeatureOptions();
  o.type = "sift";
  REQUIRE_THROWS_AS(LocalFeatureExtractor::Create(o), std::invalid_argument);
  o.type = "dnn";
  REQUIRE_THROWS_WITH(o.check(), Catch::Contains("model"));

  LocalFeatureOptions a;
  a.grid_cols = 7;
  a.patch_scales = {0.3};
  a.equalize = true;
  a.mean = cv::Scalar(1, 2, 3);
  const LocalFeatureOptions b = LocalFeatureOptions::from_json(Json::parse(a.to_json().dump()));
  CHECK(b.grid_cols == 7);
  CHECK(b.patch_scales == std::vector<double>{0.3});
  CHECK(b.equalize);
  CHECK(b.mean[2] == 3);
  Json bad = a.to_json();
  bad["gird_cols"] = 3;
  REQUIRE_THROWS_WITH(LocalFeatureOptions::from_json(bad), Catch::Contains("gird_cols"));
}

TEST_CASE("DenseRootSiftExtractor: a 13x13 grid of unit RootSIFT blocks on a real image") {
  const std::string path = test::opencv_data("graf1.png");
  CHANGEDET_REQUIRE_DATA(path);
  const cv::Mat img = cv::imread(path);
  auto ex = LocalFeatureExtractor::Create(LocalFeatureOptions{});
  REQUIRE(ex->dimension() == 128);  // one RootSIFT block (patch 0.25 of the width)
  const LocalFeatures f = ex->extract(img);
  REQUIRE(f.size() == 169);
  REQUIRE(f.descriptors.rows == 169);
  REQUIRE(f.descriptors.cols == 128);
  CHECK(f.image_size == img.size());
  for (int i = 0; i < 169; ++i) {
    for (int b = 0; b < ex->dimension() / 128; ++b) {
      const double n = cv::norm(f.descriptors.row(i).colRange(128 * b, 128 * b + 128));
      CHECK(n == Approx(1.0).margin(1e-4));  // graf1 has texture everywhere
    }
    double mn, mx;
    cv::minMaxLoc(f.descriptors.row(i), &mn, &mx);
    CHECK(mn >= 0);
    CHECK(f.positions[i].x > 0);
    CHECK(f.positions[i].x < img.cols);
    CHECK(f.positions[i].y < img.rows);
  }
  // Row-major grid, first cell centred in the first grid cell.
  CHECK(f.positions[0].x == Approx(img.cols / 26.0).epsilon(0.01));
  CHECK(f.positions[13].y == Approx(3 * img.rows / 26.0).epsilon(0.01));
  // Gray input gives the same descriptors as BGR of the same gray; deterministic.
  cv::Mat gray;
  cv::cvtColor(img, gray, cv::COLOR_BGR2GRAY);
  const LocalFeatures g1 = ex->extract(gray);
  cv::Mat bgr;
  cv::cvtColor(gray, bgr, cv::COLOR_GRAY2BGR);
  const LocalFeatures g2 = ex->extract(bgr);
  CHECK(cv::norm(g1.descriptors, g2.descriptors, cv::NORM_INF) < 1e-6);
  // A different image gives different descriptors; a brightness change barely matters.
  cv::Mat darker;
  img.convertTo(darker, -1, 0.6, 0);
  const LocalFeatures d = ex->extract(darker);
  double same = 0;
  for (int i = 0; i < 169; ++i) same += cv::norm(d.descriptors.row(i), f.descriptors.row(i));
  CHECK(same / 169 < 0.1);
  // A flat image has zero descriptors (no gradients), not NaN.
  const LocalFeatures flat = ex->extract(cv::Mat(100, 120, CV_8UC3, cv::Scalar(50, 50, 50)));
  // Two scales and both block kinds concatenate: 2 x (128 + 64).
  LocalFeatureOptions two;
  two.patch_scales = {0.125, 0.25};
  two.descriptor = "both";
  const LocalFeatures t = DenseRootSiftExtractor(two).extract(img);
  REQUIRE(t.descriptors.cols == 384);
  CHECK(cv::norm(t.descriptors.row(40).colRange(192, 320), f.descriptors.row(40)) < 1e-5);  // same 0.25 RootSIFT block
  CHECK(cv::norm(t.descriptors.row(40).colRange(128, 192)) == Approx(1.0).margin(1e-4));    // unit patchnorm block
  CHECK(std::abs(cv::sum(t.descriptors.row(40).colRange(128, 192))[0]) < 1e-3);              // zero mean
  CHECK(cv::checkRange(flat.descriptors));
  CHECK(cv::norm(flat.descriptors) == 0);
}

namespace {
// The dense RootSIFT block written straight from its definition (docs/bolcf.md): every pixel
// of the patch adds magnitude x Gaussian window (sigma = half the patch) to the 4x4 spatial
// cells and 8 orientation bins around it, shared bilinearly in x, y and orientation; SIFT
// normalisation (unit length, clip 0.2, unit length), then RootSIFT (L1, square root). The
// extractor computes the same with tables; this is the oracle it is checked against.
std::vector<float> reference_rootsift_block(const cv::Mat& mag, const cv::Mat& ori, double cx, double cy, double patch) {
  std::vector<double> h(128, 0.0);
  const double cell = patch / 4, half = patch / 2;
  for (int y = 0; y < mag.rows; ++y)
    for (int x = 0; x < mag.cols; ++x) {
      if (x < std::floor(cx - half) || x > std::ceil(cx + half) || y < std::floor(cy - half) || y > std::ceil(cy + half))
        continue;
      const double fx = (x - (cx - half)) / cell - 0.5, fy = (y - (cy - half)) / cell - 0.5;
      const double fo = ori.at<float>(y, x) / 45.0;
      const double w = mag.at<float>(y, x) * std::exp(-((x - cx) * (x - cx) + (y - cy) * (y - cy)) / (2 * half * half));
      for (int yy = 0; yy < 4; ++yy)
        for (int xx = 0; xx < 4; ++xx)
          for (int o = 0; o < 9; ++o) {
            const double wx = 1 - std::abs(fx - xx), wy = 1 - std::abs(fy - yy), wo = 1 - std::abs(fo - o);
            if (wx > 0 && wy > 0 && wo > 0) h[(yy * 4 + xx) * 8 + o % 8] += w * wx * wy * wo;
          }
    }
  auto unit = [&] {
    double n = 0;
    for (double v : h) n += v * v;
    for (double& v : h) v /= std::sqrt(n);
  };
  unit();
  for (double& v : h) v = std::min(v, 0.2);
  unit();
  double l1 = 0;
  for (double v : h) l1 += v;
  std::vector<float> out;
  for (double v : h) out.push_back(static_cast<float>(std::sqrt(v / l1)));
  return out;
}
}  // namespace

TEST_CASE("DenseRootSiftExtractor: every block equals the definition on a real image") {
  const std::string path = test::opencv_data("graf1.png");
  CHANGEDET_REQUIRE_DATA(path);
  const cv::Mat img = cv::imread(path, cv::IMREAD_GRAYSCALE);
  const LocalFeatureOptions options;  // 320 px wide, patch 0.25 of it, 13 x 13
  const LocalFeatures f = DenseRootSiftExtractor(options).extract(img);
  // The gradients as the extractor takes them (resized, smoothed by a quarter cell).
  cv::Mat small, gf, sm, gx, gy, mag, ori;
  cv::resize(img, small, cv::Size(320, static_cast<int>(std::lround(img.rows * 320.0 / img.cols))), 0, 0, cv::INTER_AREA);
  small.convertTo(gf, CV_32F, 1.0 / 255.0);
  const double patch = 0.25 * 320, sigma = std::max(0.5, patch / 4.0 / 6.0);
  cv::GaussianBlur(gf, sm, cv::Size(), sigma, sigma, cv::BORDER_REPLICATE);
  cv::Sobel(sm, gx, CV_32F, 1, 0, 1);
  cv::Sobel(sm, gy, CV_32F, 0, 1, 1);
  cv::cartToPolar(gx, gy, mag, ori, true);
  double worst = 0;
  for (int i = 0; i < 169; ++i) {
    const double cx = (i % 13 + 0.5) * gf.cols / 13.0, cy = (i / 13 + 0.5) * gf.rows / 13.0;
    const std::vector<float> want = reference_rootsift_block(mag, ori, cx, cy, patch);
    for (int k = 0; k < 128; ++k) worst = std::max(worst, std::abs(double(f.descriptors.at<float>(i, k)) - want[k]));
  }
  CHECK(worst < 1e-4);
}

TEST_CASE("DenseRootSiftExtractor: options change the layout; bad images throw") {
  LocalFeatureOptions o;
  o.grid_cols = 4;
  o.grid_rows = 3;
  o.patch_scales = {0.3};
  o.root = false;
  o.equalize = true;
  DenseRootSiftExtractor ex(o);
  CHECK(ex.dimension() == 128);
  cv::Mat img(60, 80, CV_8UC1);
  cv::randu(img, 0, 255);
  const LocalFeatures f = ex.extract(img);
  CHECK(f.size() == 12);
  CHECK(f.descriptors.cols == 128);
  CHECK(cv::norm(f.descriptors.row(5)) == Approx(1.0).margin(1e-4));  // plain SIFT: unit L2
  double l1 = cv::norm(f.descriptors.row(5), cv::NORM_L1);
  CHECK(l1 > 1.5);  // not RootSIFT (whose squares sum to 1, i.e. L1 of squares = 1)
  REQUIRE_THROWS_AS(ex.extract(cv::Mat()), std::invalid_argument);
  REQUIRE_THROWS_WITH(ex.extract(cv::Mat(10, 10, CV_32F, cv::Scalar(0))), Catch::Contains("8-bit"));
  REQUIRE_THROWS_WITH(ex.extract(cv::Mat(10, 10, CV_8UC2, cv::Scalar(0))), Catch::Contains("channels"));
  o.type = "dnn";
  REQUIRE_THROWS_AS(DenseRootSiftExtractor(o), std::invalid_argument);
}

TEST_CASE("read_onnx_tensor: reads the ONNX test tensors; rejects bad files") {
  const std::string in = test::onnx_data(kConv + "/test_data_set_0/input_0.pb");
  CHANGEDET_REQUIRE_DATA(in);
  const cv::Mat t = read_onnx_tensor(in);
  REQUIRE(t.dims == 4);
  CHECK(t.size[0] == 2);
  CHECK(t.size[1] == 3);
  CHECK(t.size[2] == 7);
  CHECK(t.size[3] == 5);
  CHECK(t.type() == CV_32F);
  CHECK(cv::checkRange(t));
  REQUIRE_THROWS_AS(read_onnx_tensor(test::temp_dir("bolcf_onnx") + "/missing.pb"), IoError);
  const std::string junk = test::temp_dir("bolcf_onnx") + "/junk.pb";
  {
    std::ofstream o(junk, std::ios::binary);
    o << "\x0a\xff\xff\xff\x0f garbage";
  }
  REQUIRE_THROWS_AS(read_onnx_tensor(junk), IoError);
  // A model file is not a float tensor.
  REQUIRE_THROWS_AS(read_onnx_tensor(test::onnx_data(kConv + "/model.onnx")), IoError);
}

TEST_CASE("DnnFeatureExtractor: ONNX Conv2d output equals the model's stored reference") {
  const std::string dir = test::onnx_data(kConv);
  CHANGEDET_REQUIRE_DATA(dir + "/model.onnx");
  const cv::Mat input = read_onnx_tensor(dir + "/test_data_set_0/input_0.pb");
  const cv::Mat expected = read_onnx_tensor(dir + "/test_data_set_0/output_0.pb");
  LocalFeatureOptions o;
  o.type = "dnn";
  o.model = dir + "/model.onnx";
  o.input_width = input.size[3];
  o.input_height = input.size[2];
  o.mean = cv::Scalar(0, 0, 0);
  o.scale = 1.0 / 255;
  o.l2_normalize = false;
  auto base = LocalFeatureExtractor::Create(o);
  auto* ex = dynamic_cast<DnnFeatureExtractor*>(base.get());
  REQUIRE(ex != nullptr);
  CHECK(ex->dimension() == expected.size[1]);
  const cv::Mat out = ex->forward_blob(input);
  REQUIRE(out.dims == 4);
  for (int d = 0; d < 4; ++d) REQUIRE(out.size[d] == expected.size[d]);
  const cv::Mat a(1, static_cast<int>(out.total()), CV_32F, const_cast<float*>(out.ptr<float>()));
  const cv::Mat b(1, static_cast<int>(expected.total()), CV_32F, const_cast<float*>(expected.ptr<float>()));
  CHECK(cv::norm(a, b, cv::NORM_INF) < 1e-4);
  CHECK(cv::norm(b, cv::NORM_INF) > 0.1);  // a real, non-zero reference

  // The first batch item as grid descriptors: row y*W + x holds the C channel values.
  const int C = out.size[1], H = out.size[2], W = out.size[3];
  const int sz[4] = {1, C, H, W};
  const cv::Mat first(4, sz, CV_32F, const_cast<float*>(expected.ptr<float>()));
  const LocalFeatures f = ex->features_from_blob(first, cv::Size(50, 70));
  REQUIRE(f.size() == static_cast<std::size_t>(H * W));
  REQUIRE(f.descriptors.cols == C);
  for (int c = 0; c < C; ++c)
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x)
        CHECK(f.descriptors.at<float>(y * W + x, c) == expected.ptr<float>()[(c * H + y) * W + x]);
  CHECK(f.positions[0].x == Approx(50.0 / W / 2));
  CHECK(f.positions[W].y == Approx(70.0 / H * 1.5));

  // From an image: same grid size, descriptors unit length when asked.
  o.l2_normalize = true;
  DnnFeatureExtractor ex2(o);
  cv::Mat img(40, 30, CV_8UC3);
  cv::randu(img, 0, 255);
  const LocalFeatures g = ex2.extract(img);
  CHECK(g.size() == static_cast<std::size_t>(H * W));
  CHECK(cv::norm(g.descriptors.row(0)) == Approx(1.0).margin(1e-4));
  REQUIRE_THROWS_AS(ex2.forward_blob(cv::Mat()), std::invalid_argument);
}

TEST_CASE("DnnFeatureExtractor: missing model and unknown layer are reported") {
  LocalFeatureOptions o;
  o.type = "dnn";
  o.model = test::temp_dir("bolcf_dnn") + "/nope.onnx";
  REQUIRE_THROWS_AS(DnnFeatureExtractor(o), IoError);
  const std::string model = test::onnx_data(kConv + "/model.onnx");
  CHANGEDET_REQUIRE_DATA(model);
  o.model = model;
  o.layer = "conv5_does_not_exist";
  REQUIRE_THROWS_WITH(DnnFeatureExtractor(o), Catch::Contains("conv5_does_not_exist"));
}
