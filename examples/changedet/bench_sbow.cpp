// `changedet bench` rows of the SBoW scorer:
//   harris_laplace  our detector vs cv::SIFT's detector, per 1024x768 frame
//   hamming_knn     our exact K = 10 Hamming search vs cv::BFMatcher(NORM_HAMMING).knnMatch,
//                   with FLANN LSH (cv::flann, multi-probe) reported in the note
// Data: Gardens Point day queries / night references (../shared/data), else graf1 / random codes.
#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <iomanip>
#include <sstream>

#include <opencv2/flann.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/sbow.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}


// Gray frames at 1024x768: Gardens Point day queries, else opencv-doc's graf1, else noise.
std::vector<cv::Mat> bench_frames(int n, std::string& source) {
  std::vector<cv::Mat> out;
  const std::string gp = shared_data_dir() + "/gardenspoint-mini/query";
  for (int i = 0; i < n; ++i) {
    cv::Mat g = cv::imread(gp + "/" + std::to_string(i) + ".jpg", cv::IMREAD_GRAYSCALE);
    if (g.empty()) break;
    cv::resize(g, g, cv::Size(1024, 768), 0, 0, cv::INTER_LINEAR);
    out.push_back(g);
  }
  if (!out.empty()) {
    source = "Gardens Point day queries resized to 1024x768";
    return out;
  }
  cv::Mat g = cv::imread("/usr/share/doc/opencv-doc/examples/data/graf1.png", cv::IMREAD_GRAYSCALE);
  if (!g.empty()) {
    cv::resize(g, g, cv::Size(1024, 768), 0, 0, cv::INTER_LINEAR);
    source = "graf1 resized to 1024x768";
  } else {
    g.create(768, 1024, CV_8U);
    cv::RNG rng(3);
    rng.fill(g, cv::RNG::UNIFORM, 0, 255);
    cv::GaussianBlur(g, g, cv::Size(0, 0), 2.0);
    source = "blurred noise 1024x768 (no data found)";
  }
  out.push_back(g);
  return out;
}

BenchRow bench_detector(bool quick) {
  std::string source;
  const std::vector<cv::Mat> frames = bench_frames(quick ? 1 : 5, source);
  const int reps = quick ? 1 : 3;
  auto ours = sbow::HarrisLaplace::create();
  auto sift = cv::SIFT::create();
  double best = 1e300, best_base = 1e300, cpu = 1e300, cpu_base = 1e300;
  std::size_t n_ours = 0, n_sift = 0;
  auto cpu_ms = [](std::clock_t c0) { return 1000.0 * static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC; };
  for (int r = 0; r < reps; ++r) {
    std::vector<cv::KeyPoint> k;
    n_ours = n_sift = 0;
    auto t0 = Clock::now();
    std::clock_t c0 = std::clock();
    for (const auto& f : frames) {
      ours->detect(f, k);
      n_ours += k.size();
    }
    best = std::min(best, ms_since(t0));
    cpu = std::min(cpu, cpu_ms(c0));
    t0 = Clock::now();
    c0 = std::clock();
    for (const auto& f : frames) {
      sift->detect(f, k);
      n_sift += k.size();
    }
    best_base = std::min(best_base, ms_since(t0));
    cpu_base = std::min(cpu_base, cpu_ms(c0));
  }
  const double n = static_cast<double>(frames.size());
  BenchRow row;
  row.name = "harris_laplace";
  row.ms = best / n;
  row.baseline = "cv::SIFT detect";
  row.baseline_ms = best_base / n;
  std::ostringstream note;
  note << "ms per frame, " << source << " (" << frames.size() << " frames, best of " << reps << "), "
       << cv::getNumThreads() << " threads; keypoints/frame ours " << static_cast<int>(n_ours / n) << ", SIFT "
       << static_cast<int>(n_sift / n) << "; CPU ms/frame (all threads, robust to a loaded machine) ours "
       << std::fixed << std::setprecision(1) << cpu / n << ", SIFT " << cpu_base / n;
  row.note = note.str();
  return row;
}

struct KnnData {
  sbow::BinaryCodes queries, references;
  std::string source;
};

KnnData knn_data(bool quick) {
  KnnData d;
  const std::string gp = shared_data_dir() + "/gardenspoint-mini";
  const sbow::FeatureExtractor ex;  // B = 128
  const int n_ref = quick ? 2 : 10;
  d.references = sbow::BinaryCodes(128, 0);
  int refs = 0;
  for (int i = 0; i < n_ref; ++i) {
    const cv::Mat img = cv::imread(gp + "/ref/" + std::to_string(i) + ".jpg", cv::IMREAD_GRAYSCALE);
    if (img.empty()) break;
    d.references.append(ex.extract(img).codes);
    ++refs;
  }
  const cv::Mat q = cv::imread(gp + "/query/0.jpg", cv::IMREAD_GRAYSCALE);
  if (refs > 0 && !q.empty()) {
    d.queries = ex.extract(q).codes;
    // Several queries' features, as a map query with R = 10 references scores one image.
    if (!quick)
      for (int i = 1; i < 3; ++i) {
        const cv::Mat qi = cv::imread(gp + "/query/" + std::to_string(i) + ".jpg", cv::IMREAD_GRAYSCALE);
        if (!qi.empty()) d.queries.append(ex.extract(qi).codes);
      }
    std::ostringstream s;
    s << "Gardens Point: " << d.queries.size() << " day-query features vs " << d.references.size()
      << " features of " << refs << " night references, B = 128";
    d.source = s.str();
    return d;
  }
  const sbow::RandomProjection p(128);
  cv::Mat a(quick ? 300 : 3000, 128, CV_32F), b(quick ? 3000 : 20000, 128, CV_32F);
  cv::RNG rng(5);
  rng.fill(a, cv::RNG::NORMAL, 0, 1);
  rng.fill(b, cv::RNG::NORMAL, 0, 1);
  d.queries = p.project(a);
  d.references = p.project(b);
  d.source = "random 128-bit codes (no data found)";
  return d;
}

BenchRow bench_knn(bool quick) {
  const KnnData d = knn_data(quick);
  const int k = 10, reps = quick ? 1 : 5;
  const cv::Mat qm = d.queries.to_mat(), rm = d.references.to_mat();
  double best = 1e300, best_base = 1e300;
  sbow::KnnResult ours;
  std::vector<std::vector<cv::DMatch>> bf;
  for (int r = 0; r < reps; ++r) {
    auto t0 = Clock::now();
    ours = sbow::hamming_knn(d.queries, d.references, k);
    best = std::min(best, ms_since(t0));
    t0 = Clock::now();
    cv::BFMatcher matcher(cv::NORM_HAMMING);
    bf.clear();  // knnMatch appends
    matcher.knnMatch(qm, rm, bf, k);
    best_base = std::min(best_base, ms_since(t0));
  }
  std::size_t same = 0, same_dist = 0, total = 0;
  for (std::size_t i = 0; i < bf.size(); ++i)
    for (std::size_t j = 0; j < bf[i].size(); ++j) {
      ++total;
      same += bf[i][j].trainIdx == ours.index[i * k + j];
      same_dist += static_cast<int>(bf[i][j].distance) == ours.distance[i * k + j];
    }
  // FLANN LSH (approximate): build + query time and recall of the exact top-10.
  double lsh_build = 0, lsh_query = 1e300, lsh_recall = 0;
  {
    auto t0 = Clock::now();
    cv::flann::Index lsh(rm, cv::flann::LshIndexParams(12, 20, 2), cvflann::FLANN_DIST_HAMMING);
    lsh_build = ms_since(t0);
    cv::Mat idx, dist;
    for (int r = 0; r < reps; ++r) {
      t0 = Clock::now();
      lsh.knnSearch(qm, idx, dist, k, cv::flann::SearchParams(32));
      lsh_query = std::min(lsh_query, ms_since(t0));
    }
    std::size_t hit = 0;
    for (int i = 0; i < idx.rows; ++i) {
      // Recall by distance: a returned neighbour within the exact K-th distance is a hit
      // (equal-distance substitutes are as good as the exact ones).
      const int kth = ours.distance[static_cast<std::size_t>(i) * k + k - 1];
      for (int j = 0; j < k; ++j)
        if (idx.at<int>(i, j) >= 0 && dist.at<int>(i, j) <= kth) ++hit;
    }
    lsh_recall = idx.rows ? static_cast<double>(hit) / (static_cast<double>(idx.rows) * k) : 0;
  }
  BenchRow row;
  row.name = "hamming_knn";
  row.ms = best;
  row.baseline = "BFMatcher(HAMMING).knn";
  row.baseline_ms = best_base;
  std::ostringstream note;
  note << std::fixed << std::setprecision(1) << d.source << ", K = 10, " << cv::getNumThreads()
       << " threads, best of " << reps << "; identical neighbours " << same << "/" << total << " (distances "
       << same_dist << "/" << total << "); FLANN LSH(12 tables, key 20, probe 2, checks 32): query "
       << lsh_query << " ms + build " << lsh_build << " ms, recall@10 " << std::setprecision(3) << lsh_recall;
  row.note = note.str();
  return row;
}

const RegisterBench reg_detector("harris_laplace", bench_detector);
const RegisterBench reg_knn("hamming_knn", bench_knn);

}  // namespace
}  // namespace changedet::cli
