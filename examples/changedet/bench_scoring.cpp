// `changedet bench` row of the change scorers:
//   verified_scoring  changedet's default scorer (geometry, probe points, verified costs, pooling,
//                     the paper term, regions) vs the paper's L, per 1024x768 query against two
//                     reference keyframes; the note gives the time without probe points and the
//                     time the default adds to the paper's.
// Data: KITTI mini frames (../shared/data) resized to 1024x768 (query frame 3, references 0
// and 6), else two crops of one textured synthetic scene.
#include <chrono>
#include <iomanip>
#include <sstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/sbow.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

using namespace changedet::sbow;
using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

// Query and two references at 1024x768, and where they came from.
std::vector<cv::Mat> scoring_frames(std::string& source) {
  const std::string dir = shared_data_dir() + "/kitti-vo-mini/KITTI_sequence_1/image_l/";
  std::vector<cv::Mat> out;
  for (const char* name : {"000003.png", "000000.png", "000006.png"}) {
    cv::Mat g = cv::imread(dir + name, cv::IMREAD_GRAYSCALE);
    if (g.empty()) break;
    cv::resize(g, g, cv::Size(1024, 768), 0, 0, cv::INTER_LINEAR);
    out.push_back(g);
  }
  if (out.size() == 3) {
    source = "KITTI mini seq 1 frames 3 (query), 0 and 6, resized to 1024x768";
    return out;
  }
  out.clear();
  cv::Mat big(900, 1200, CV_8U);
  cv::RNG rng(3);
  rng.fill(big, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(big, big, cv::Size(), 3.0);
  cv::normalize(big, big, 0, 255, cv::NORM_MINMAX);
  for (int k = 0; k < 600; ++k)
    cv::rectangle(big, cv::Rect(rng.uniform(0, 1150), rng.uniform(0, 850), rng.uniform(6, 40), rng.uniform(6, 40)),
                  cv::Scalar(rng.uniform(0, 255)), cv::FILLED);
  for (const cv::Point o : {cv::Point(60, 50), cv::Point(40, 40), cv::Point(80, 60)})
    out.push_back(big(cv::Rect(o, cv::Size(1024, 768))).clone());
  source = "crops of a synthetic textured scene, 1024x768 (no KITTI data found)";
  return out;
}

BenchRow bench_scoring(bool quick) {
  std::string source;
  const std::vector<cv::Mat> frames = scoring_frames(source);
  const FeatureExtractor extractor;
  const ImageFeatures query = extractor.extract(frames[0]);
  std::vector<ImageFeatures> refs;
  for (std::size_t r = 1; r < frames.size(); ++r) {
    refs.push_back(extractor.extract(frames[r]));
    refs.back().frame = static_cast<int>(r);
  }
  std::vector<const ImageFeatures*> rp;
  for (const auto& r : refs) rp.push_back(&r);
  const int reps = quick ? 1 : 7;
  double best = 1e30, best_paper = 1e30, best_noprobes = 1e30;
  VerifiedDetection vd;
  VerifiedScorerOptions no_probes;
  no_probes.probes = false;
  for (int k = 0; k < reps; ++k) {
    auto t0 = Clock::now();
    vd = detect_verified(frames[0], query, rp, extractor, nullptr);
    const auto regions = group_regions(vd.scores, frames[0].size());
    best = std::min(best, ms_since(t0));
    t0 = Clock::now();
    const auto plain = detect_verified(frames[0], query, rp, extractor, nullptr, {}, no_probes);
    best_noprobes = std::min(best_noprobes, ms_since(t0));
    t0 = Clock::now();
    const auto l = score(query, rp, nullptr);
    best_paper = std::min(best_paper, ms_since(t0));
    (void)regions, (void)plain, (void)l;
  }
  BenchRow row;
  row.name = "verified_scoring";
  row.ms = best;
  row.baseline = "paper L (sbow::score)";
  row.baseline_ms = best_paper;
  std::ostringstream note;
  note << std::fixed << std::setprecision(1) << source << "; " << query.size() << " query features + " << vd.probes
       << " probe points, 2 references; adds " << best - best_paper << " ms to the paper's L; without probe points "
       << best_noprobes << " ms (geometry " << vd.stats.ms_geometry << " ms, probes " << vd.stats.ms_probes
       << " ms in the last run); best of " << reps;
  row.note = note.str();
  return row;
}

const RegisterBench reg_scoring("verified_scoring", bench_scoring);

}  // namespace
}  // namespace changedet::cli
