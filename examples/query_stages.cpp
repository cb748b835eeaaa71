// Where a query's time goes: each stage of ChangeDetector::detect timed on its own (BoLCF
// dense features, BoLCF index query, Harris-Laplace keypoints, their SIFT descriptors) and
// detect end to end with concurrent_stages off and on, mean ms over the queries.
//
//   example_query_stages MAP VOCABULARY QUERY_FOLDER [THREADS] [QUERIES]
//
// THREADS (default: OpenCV's) sets cv::setNumThreads; QUERY_FOLDER's images are taken in
// name order, QUERIES (default 30) of them spread over the folder.
#include <algorithm>
#include <chrono>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <map>

#include <opencv2/core/utility.hpp>
#include <opencv2/imgcodecs.hpp>

#include "changedet/changedet.hpp"

using namespace changedet;
using Clock = std::chrono::steady_clock;

namespace {
double ms_since(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }
}  // namespace

int main(int argc, char** argv) {
  try {
    if (argc < 4) {
      std::cerr << "usage: example_query_stages MAP VOCABULARY QUERY_FOLDER [THREADS] [QUERIES]\n";
      return 2;
    }
    if (argc > 4) cv::setNumThreads(std::stoi(argv[4]));
    const int wanted = argc > 5 ? std::stoi(argv[5]) : 30;
    ChangeDetector det = ChangeDetector::load(argv[1], argv[2]);
    std::vector<std::string> files;
    for (const auto& e : std::filesystem::directory_iterator(argv[3]))
      if (e.is_regular_file()) files.push_back(e.path().string());
    std::sort(files.begin(), files.end());
    std::vector<cv::Mat> images;
    for (int i = 0; i < wanted && !files.empty(); ++i) {
      cv::Mat g = cv::imread(files[static_cast<std::size_t>(i) * files.size() / wanted], cv::IMREAD_GRAYSCALE);
      if (!g.empty()) images.push_back(g);
    }
    if (images.empty()) throw std::runtime_error(std::string("no images in ") + argv[3]);
    det.detect(images.front());  // warm-up: lazily built search structures
    const auto detector = sbow::HarrisLaplace::create(det.options().detector);
    std::map<std::string, double> sum;
    for (const cv::Mat& im : images) {
      auto t = Clock::now();
      const LocalFeatures lf = det.localizer().extractor().extract(im);
      sum["1 bolcf features"] += ms_since(t);
      t = Clock::now();
      det.localizer().index().query(lf.descriptors, det.options().localization);
      sum["2 bolcf index query"] += ms_since(t);
      t = Clock::now();
      std::vector<cv::KeyPoint> kps;
      detector->detect(im, kps);
      sum["3 harris-laplace keypoints"] += ms_since(t);
      t = Clock::now();
      cv::Mat desc;
      detector->compute(im, kps, desc);
      sum["4 their sift descriptors"] += ms_since(t);
      for (const bool concurrent : {false, true}) {
        det.mutable_options().concurrent_stages = concurrent;
        t = Clock::now();
        const DetectionResult r = det.detect(im);
        const std::string k = concurrent ? "6 detect, concurrent stages: " : "5 detect, one stage after another: ";
        sum[k + "total"] += ms_since(t);
        for (const char* stage : {"localize", "extract", "score"}) sum[k + stage] += r.ms.at(stage);
      }
    }
    std::cout << images.size() << " queries, " << cv::getNumThreads() << " OpenCV threads, map of " << det.size()
              << " frames; mean ms:\n";
    for (const auto& [k, v] : sum) std::cout << "  " << std::left << std::setw(44) << k.substr(2) << std::fixed
                                             << std::setprecision(1) << v / images.size() << "\n";
    return 0;
  } catch (const std::exception& e) {
    std::cerr << "example_query_stages: " << e.what() << "\n";
    return 1;
  }
}
