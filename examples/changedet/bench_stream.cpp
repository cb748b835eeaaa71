// `stream_filter` row of changedet bench: what the online detector's filter over the map
// position (MapPositionFilter: motion update + update from the top-50 NBNN distances) costs
// per frame on a 10,000-frame map, against the single-frame BoLCF localization of the same
// frames on the same map (a synthetic route: 10,000 images of 169 words from a 4,096-word
// vocabulary of 128-D exemplars, queries near known images).
#include <algorithm>
#include <chrono>
#include <iomanip>
#include <sstream>

#include "changedet/bolcf.hpp"
#include "changedet/localization.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

BenchRow bench_stream(bool quick) {
  const int dim = 128, words = quick ? 256 : 4096, images = quick ? 500 : 10000, per_image = 169, step = 17;
  const int frames = quick ? 5 : 40;
  cv::RNG rng(11);
  cv::Mat centres(words, dim, CV_32F);
  rng.fill(centres, cv::RNG::UNIFORM, 0, 1);
  const auto noisy = [&](int w, float sigma) {
    cv::Mat n(1, dim, CV_32F);
    rng.fill(n, cv::RNG::NORMAL, 0, sigma);
    return cv::Mat(centres.row(w) + n);
  };
  cv::Mat train(2 * words, dim, CV_32F);
  for (int i = 0; i < train.rows; ++i) noisy(i % words, 0.01f).copyTo(train.row(i));
  VocabularyOptions vo;
  vo.words = words;
  auto vocab = std::make_shared<const Vocabulary>(Vocabulary::train(train, vo));
  const std::vector<std::uint32_t> word_of = vocab->encode(centres);
  std::vector<int> route(static_cast<std::size_t>(images) * step + per_image);
  for (auto& w : route) w = rng.uniform(0, words);
  BolcfIndex index(vocab);
  for (int i = 0; i < images; ++i) {
    std::vector<std::uint32_t> c(per_image);
    for (int j = 0; j < per_image; ++j) c[j] = word_of[route[static_cast<std::size_t>(i) * step + j]];
    index.add(i, c);
  }
  std::vector<double> positions(images);
  for (int i = 0; i < images; ++i) positions[i] = i;  // the stream's unit: one map step
  MapPositionFilter filter(positions);
  QueryOptions q50;
  q50.top_r = 50;  // what the stream observes per frame
  double localize_ms = 0;
  std::vector<double> filter_ms;
  int right = 0;
  for (int k = 0; k < frames; ++k) {
    const int at = 1000 % images + k;  // a robot driving along the route, one image per frame
    cv::Mat q(per_image, dim, CV_32F);
    for (int j = 0; j < per_image; ++j) {
      const int w = rng.uniform(0.f, 1.f) < 0.3f ? rng.uniform(0, words) : route[static_cast<std::size_t>(at) * step + j];
      noisy(w, 0.03f).copyTo(q.row(j));
    }
    auto t0 = Clock::now();
    const auto top = index.query(q, q50);
    localize_ms += ms_since(t0);
    std::vector<std::pair<int, double>> obs;
    for (const auto& r : top) obs.push_back({r.frame, r.distance});
    t0 = Clock::now();
    if (k > 0) filter.predict(1.0);
    filter.update(obs);
    const MapPositionEstimate e = filter.estimate();
    filter_ms.push_back(ms_since(t0));
    right += std::abs(e.best_frame - at) <= 1;
  }
  BenchRow row;
  row.name = "stream_filter";
  // The median frame: the first frames, while the belief is still spread over the whole map,
  // cost more (reported in the note).
  std::vector<double> sorted = filter_ms;
  std::sort(sorted.begin(), sorted.end());
  row.ms = sorted[sorted.size() / 2];
  row.baseline = "single-frame BoLCF localize (top 50)";
  row.baseline_ms = localize_ms / frames;
  std::ostringstream note;
  note << std::fixed << std::setprecision(3) << images << "-frame map, " << frames
       << " frames of a drive: filter (predict + update + estimate), median frame, vs the NBNN query it filters; "
       << "first frame " << filter_ms.front() << " ms, worst " << sorted.back() << " ms (belief still spread); "
       << "stream top-1 within 1 frame on " << right << "/" << frames;
  row.note = note.str();
  return row;
}

const RegisterBench reg_stream("stream_filter", bench_stream);

}  // namespace
}  // namespace changedet::cli
