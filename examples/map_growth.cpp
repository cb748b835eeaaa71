// How a map grows with its length: the BoLCF index (bytes, resident memory, time to add a
// frame, query latency) at 1k, 10k and 100k frames, and the map file's bytes.
//
//   example_map_growth MAP [VOCABULARY] [--sizes 1000,10000,100000] [--queries 20]
//                      [--knn-words W] [--tree-checks C]   (the search's, default the map's)
//
// The frames beyond the real map's are synthetic: copies of its route whose word codes go
// through a random permutation of the vocabulary per copy (the same number of words per
// frame and the same word-frequency profile, different places). A map holds no images, so
// the queries are revisits of real frames of the first copy: their words' exemplars plus
// noise. The map file
// bytes are measured on the real map per section kind and scaled per frame (every section
// but the constant ones grows one record per frame or keyframe).
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <numeric>
#include <random>
#include <sstream>

#include "changedet/changedet.hpp"

using namespace changedet;
using Clock = std::chrono::steady_clock;

namespace {

double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

double resident_mb() {
  std::ifstream in("/proc/self/statm");
  double pages_total = 0, pages_resident = 0;
  in >> pages_total >> pages_resident;
  return pages_resident * 4096.0 / 1e6;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[v.size() / 2];
}

std::vector<int> parse_sizes(const std::string& s) {
  std::vector<int> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) out.push_back(std::stoi(item));
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    if (argc < 2) {
      std::cerr << "usage: example_map_growth MAP [VOCABULARY] [--sizes 1000,10000,100000] [--queries 20] "
                   "[--knn-words W] [--tree-checks C]\n";
      return 2;
    }
    std::string map_path = argv[1], vocab_path;
    std::vector<int> sizes{1000, 10000, 100000};
    int queries = 20, knn_words = 0, tree_checks = 0;
    for (int i = 2; i < argc; ++i) {
      const std::string a = argv[i];
      if (a == "--sizes" && i + 1 < argc) sizes = parse_sizes(argv[++i]);
      else if (a == "--queries" && i + 1 < argc) queries = std::stoi(argv[++i]);
      else if (a == "--knn-words" && i + 1 < argc) knn_words = std::stoi(argv[++i]);
      else if (a == "--tree-checks" && i + 1 < argc) tree_checks = std::stoi(argv[++i]);
      else vocab_path = a;
    }
    ChangeDetector det = ChangeDetector::load(map_path, vocab_path);
    if (knn_words > 0) det.mutable_options().localization.knn_words = knn_words;
    if (tree_checks > 0) det.mutable_options().localization.tree_checks = tree_checks;
    det.options().localization.check();
    const BolcfIndex& real = det.localizer().index();
    const auto vocab = real.vocabulary_ptr();
    const std::size_t route = real.size();
    const MapFileReader reader(map_path);
    // Per-frame bytes of the real map by what grows: everything but the constant sections.
    std::uint64_t file_bytes = reader.file_size(), constant_bytes = 0, index_bytes = 0;
    for (const auto& s : reader.sections()) {
      if (s.name == "bolcf.index") index_bytes += s.size;
      else if (s.name == "meta" || s.name == "bolcf.extractor" || s.name == "bolcf.vocabulary_ref" ||
               s.name == "sbow.projection" || s.name == "motion_prior.vocabulary" || s.name.rfind("sbow.calibration", 0) == 0 ||
               s.name.rfind("image_difference", 0) == 0)
        constant_bytes += s.size;
    }
    // The file header and section table grow with the section count (one per keyframe too).
    const double other_per_frame = static_cast<double>(file_bytes - constant_bytes - index_bytes) / route;
    std::cout << "real map: " << route << " frames, " << file_bytes << " B (constant sections " << constant_bytes
              << " B, bolcf.index " << index_bytes << " B, the rest " << std::fixed << std::setprecision(1)
              << other_per_frame << " B/frame); vocabulary " << vocab->size() << " words\n";

    // Queries: revisits of frames spread over the first copy, as word exemplars plus noise.
    std::mt19937 rng(7);
    std::normal_distribution<float> noise(0.f, 0.02f);
    const cv::Mat& ex = vocab->exemplars();
    std::vector<cv::Mat> query_desc;
    std::vector<int> query_frame;
    for (int q = 0; q < queries; ++q) {
      const std::size_t e = (q * 7919u) % std::min<std::size_t>(route, static_cast<std::size_t>(sizes.front()));
      const auto& codes = real.codes(e);
      cv::Mat d(static_cast<int>(codes.size()), vocab->dimension(), CV_32F);
      for (int r = 0; r < d.rows; ++r) {
        const float* w = ex.ptr<float>(static_cast<int>(codes[r]));
        float* o = d.ptr<float>(r);
        for (int c = 0; c < d.cols; ++c) o[c] = std::max(0.f, w[c] + noise(rng));
      }
      query_desc.push_back(d);
      query_frame.push_back(real.frames()[e]);
    }

    std::cout << "\n| frames | map file (MB) | B/frame | index B/frame | index resident (MB) | add (us/frame) | query median (ms) | query top-1 right |\n"
              << "|---|---|---|---|---|---|---|---|\n";
    std::vector<double> query_ms_at;
    for (const int n : sizes) {
      const double rss0 = resident_mb();
      BolcfIndex index(vocab);
      std::vector<std::uint32_t> perm(static_cast<std::size_t>(vocab->size()));
      double add_ms = 0;
      for (int f = 0; f < n; ++f) {
        const std::size_t copy = static_cast<std::size_t>(f) / route, e = static_cast<std::size_t>(f) % route;
        if (e == 0 && copy > 0) {
          std::iota(perm.begin(), perm.end(), 0u);
          std::shuffle(perm.begin(), perm.end(), std::mt19937(static_cast<unsigned>(copy)));
        }
        std::vector<std::uint32_t> codes = real.codes(e);
        if (copy > 0)
          for (auto& c : codes) c = perm[c];
        const auto ta = Clock::now();
        index.add(f, codes);
        add_ms += ms_since(ta);
      }
      const double rss1 = resident_mb();
      const std::size_t bytes = index.to_bytes().size();
      std::vector<double> ms;
      int right = 0;
      index.query(query_desc.front(), det.options().localization);  // warm-up
      for (std::size_t q = 0; q < query_desc.size(); ++q) {
        const auto tq = Clock::now();
        const auto top = index.query(query_desc[q], det.options().localization);
        ms.push_back(ms_since(tq));
        right += !top.empty() && top.front().frame == query_frame[q];
      }
      query_ms_at.push_back(median(ms));
      const double map_bytes = constant_bytes + other_per_frame * n + static_cast<double>(bytes);
      std::cout << "| " << n << " | " << std::setprecision(2) << map_bytes / 1e6 << " | " << std::setprecision(0)
                << map_bytes / n << " | " << std::setprecision(1) << static_cast<double>(bytes) / n << " | "
                << std::setprecision(1) << rss1 - rss0 << " | " << std::setprecision(2) << 1000.0 * add_ms / n << " | "
                << median(ms) << " | " << right << "/" << query_desc.size() << " |\n";
    }
    if (sizes.size() >= 2 && query_ms_at.front() > 0) {
      const double ratio = query_ms_at.back() / query_ms_at.front();
      const double exponent = std::log(ratio) / std::log(static_cast<double>(sizes.back()) / sizes.front());
      std::cout << "\nquery latency " << sizes.back() << " / " << sizes.front() << " frames: x" << std::setprecision(2)
                << ratio << " (fitted growth n^" << exponent << ")\n";
    }
    return 0;
  } catch (const std::exception& e) {
    std::cerr << "example_map_growth: " << e.what() << "\n";
    return 1;
  }
}
