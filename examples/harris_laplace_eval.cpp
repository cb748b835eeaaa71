// Repeatability and speed of our Harris-Laplace against cv::SIFT's detector and single-scale
// Harris (cv::GFTTDetector) on opencv-doc's graf1 -> graf3 (H1to3p.xml) and leuvenA -> leuvenB
// (homography estimated from SIFT matches with RANSAC: a rotating camera, no file ships one).
// Protocol: changedet::sbow::repeatability (overlap error < 40 %, regions normalised to 30 px).
// Time: median of --runs detections per image, scaled to a 1024x768 frame by pixel count,
// plus one direct measurement on graf1 resized to 1024x768.
//
// usage: harris_laplace_eval [--data DIR] [--runs N] [--max-features N] [--harris-threshold T]
//                            [--laplacian-threshold T] [--scales S]
#include <algorithm>
#include <chrono>
#include <ctime>
#include <cstdio>
#include <iostream>
#include <string>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/sbow.hpp"

using namespace changedet;

namespace {

// Median wall time of `runs` detections; `cpu_ms` gets the median process CPU time (all
// threads), which a loaded machine inflates far less than wall time.
double median_ms(cv::Feature2D& det, const cv::Mat& img, int runs, std::vector<cv::KeyPoint>& kps,
                 double* cpu_ms = nullptr) {
  std::vector<double> t, c;
  for (int r = 0; r < runs; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    const std::clock_t c0 = std::clock();
    det.detect(img, kps);
    c.push_back(1000.0 * static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC);
    t.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(t.begin(), t.end());
  std::sort(c.begin(), c.end());
  if (cpu_ms) *cpu_ms = c[c.size() / 2];
  return t[t.size() / 2];
}

cv::Mat load_gray(const std::string& p) {
  cv::Mat m = cv::imread(p, cv::IMREAD_GRAYSCALE);
  CHANGEDET_IO_CHECK(!m.empty(), p << ": cannot read image");
  return m;
}

cv::Matx33d estimate_homography(const cv::Mat& a, const cv::Mat& b) {
  auto sift = cv::SIFT::create();
  std::vector<cv::KeyPoint> ka, kb;
  cv::Mat da, db;
  sift->detectAndCompute(a, cv::noArray(), ka, da);
  sift->detectAndCompute(b, cv::noArray(), kb, db);
  cv::BFMatcher m(cv::NORM_L2);
  std::vector<std::vector<cv::DMatch>> knn;
  m.knnMatch(da, db, knn, 2);
  std::vector<cv::Point2f> pa, pb;
  for (const auto& v : knn)
    if (v.size() == 2 && v[0].distance < 0.75f * v[1].distance) {
      pa.push_back(ka[v[0].queryIdx].pt);
      pb.push_back(kb[v[0].trainIdx].pt);
    }
  std::vector<unsigned char> inl;
  cv::Mat H = cv::findHomography(pa, pb, cv::RANSAC, 2.0, inl, 5000, 0.999);
  CHANGEDET_RUNTIME(!H.empty(), "homography estimation failed");
  int n = 0;
  for (auto v : inl) n += v;
  std::printf("leuven A->B homography from %d/%zu SIFT ratio-test matches (RANSAC 2 px)\n", n, pa.size());
  return cv::Matx33d(H);
}

}  // namespace

int main(int argc, char** argv) {
  try {
    std::string data = "/usr/share/doc/opencv-doc/examples/data";
    int runs = 7, max_features = sbow::HarrisLaplaceOptions().max_features;
    sbow::HarrisLaplaceOptions ho;
    for (int i = 1; i < argc; ++i) {
      const std::string a = argv[i];
      if (a == "--data" && i + 1 < argc)
        data = argv[++i];
      else if (a == "--runs" && i + 1 < argc)
        runs = std::max(1, std::stoi(argv[++i]));
      else if (a == "--max-features" && i + 1 < argc)
        max_features = std::stoi(argv[++i]);
      else if (a == "--harris-threshold" && i + 1 < argc)
        ho.harris_threshold = std::stod(argv[++i]);
      else if (a == "--laplacian-threshold" && i + 1 < argc)
        ho.laplacian_threshold = std::stod(argv[++i]);
      else if (a == "--scales" && i + 1 < argc)
        ho.scales_per_octave = std::stoi(argv[++i]);
      else {
        std::cerr << "usage: harris_laplace_eval [--data DIR] [--runs N] [--max-features N] [--harris-threshold T] [--laplacian-threshold T] [--scales S]\n";
        return 2;
      }
    }
    const cv::Mat g1 = load_gray(data + "/graf1.png"), g3 = load_gray(data + "/graf3.png");
    const cv::Mat la = load_gray(data + "/leuvenA.jpg"), lb = load_gray(data + "/leuvenB.jpg");
    cv::Matx33d H13;
    {
      cv::FileStorage fs(data + "/H1to3p.xml", cv::FileStorage::READ);
      CHANGEDET_IO_CHECK(fs.isOpened(), data << "/H1to3p.xml: cannot open");
      cv::Mat H;
      fs["H13"] >> H;
      CHANGEDET_IO_CHECK(H.rows == 3 && H.cols == 3, data << "/H1to3p.xml: no 3x3 matrix H13");
      H.convertTo(H, CV_64F);
      H13 = cv::Matx33d(H);
    }
    const cv::Matx33d Hab = estimate_homography(la, lb);

    ho.max_features = max_features;
    struct Det {
      std::string name;
      cv::Ptr<cv::Feature2D> det;
    };
    std::vector<Det> dets = {{"changedet HarrisLaplace", sbow::HarrisLaplace::create(ho)},
                             {"cv::SIFT detector", cv::SIFT::create()},
                             {"cv::GFTTDetector Harris", cv::GFTTDetector::create(3000, 0.01, 1, 3, true, 0.04)}};
    cv::Mat big;
    cv::resize(g1, big, cv::Size(1024, 768), 0, 0, cv::INTER_AREA);
    std::printf("threads: %d\n\n", cv::getNumThreads());
    std::printf("| detector | graf 1->3 rep. | corr. | kp (1/3) | leuven A->B rep. | corr. | kp (A/B) | ms/frame 1024x768 (scaled) | ms 1024x768 (direct) | CPU ms 1024x768 (all threads) |\n");
    std::printf("|---|---|---|---|---|---|---|---|---|---|\n");
    for (auto& d : dets) {
      std::vector<cv::KeyPoint> k1, k3, ka, kb, kbig;
      const double t1 = median_ms(*d.det, g1, runs, k1), t3 = median_ms(*d.det, g3, runs, k3);
      const double ta = median_ms(*d.det, la, runs, ka), tb = median_ms(*d.det, lb, runs, kb);
      double cpu_big = 0;
      const double tbig = median_ms(*d.det, big, runs, kbig, &cpu_big);
      const double scale_g = 1024.0 * 768.0 / g1.total(), scale_l = 1024.0 * 768.0 / la.total();
      const double scaled = 0.25 * ((t1 + t3) * scale_g + (ta + tb) * scale_l);
      const auto rg = sbow::repeatability(k1, k3, H13, g1.size(), g3.size(), 0.4);
      const auto rl = sbow::repeatability(ka, kb, Hab, la.size(), lb.size(), 0.4);
      std::printf("| %s | %.1f %% | %d | %zu/%zu | %.1f %% | %d | %zu/%zu | %.1f | %.1f | %.1f |\n", d.name.c_str(),
                  100 * rg.repeatability, rg.correspondences, k1.size(), k3.size(), 100 * rl.repeatability,
                  rl.correspondences, ka.size(), kb.size(), scaled, tbig, cpu_big);
    }
    return 0;
  } catch (const std::exception& e) {
    std::cerr << "harris_laplace_eval: " << e.what() << "\n";
    return 1;
  }
}
