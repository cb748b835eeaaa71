// Size, memory and speed of a vocabulary file in use (issue #16: 2^20 words in <= 32 MB).
//   vocab_memory make OUT_PREFIX [WORDS] [ENCODINGS]
//       trains a vocabulary on WORDS (default 1048576) synthetic RootSIFT-like 128-D
//       descriptors (sqrt of an L1-normalised cubed uniform vector: unit length, non-negative;
//       every descriptor its own word) and writes OUT_PREFIX.<encoding>.vocab for each of
//       ENCODINGS (comma-separated, default pq16,uint8,float32).
//   vocab_memory use FILE [IMAGES] [QUERIES]
//       opens FILE as maps do (open_vocabulary_file), indexes IMAGES (default 2000) map images
//       of 169 training descriptors each (encoded with FILE's words), then localizes QUERIES
//       (default 30) noisy views of map images (20 % clutter) with the default fast search.
//       Prints the file's bytes, the process's RssAnon / RssFile / VmHWM (/proc/self/status)
//       before, after opening and after the queries, the ms per query and the top-1 hits.
// Run each `use` in its own process so that its memory is its own.
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <sstream>

#include "changedet/bolcf.hpp"

using namespace changedet;

namespace {

constexpr int kDim = 128;

// Training descriptor i, regenerated from its own seed (no need to keep the training set).
void descriptor(std::uint64_t i, float* out) {
  cv::RNG rng(0x9e3779b97f4a7c15ull ^ (i * 1000003ull + 17));
  double sum = 0;
  for (int d = 0; d < kDim; ++d) {
    const double u = rng.uniform(0.0, 1.0);
    out[d] = static_cast<float>(u * u * u);
    sum += out[d];
  }
  for (int d = 0; d < kDim; ++d) out[d] = static_cast<float>(std::sqrt(out[d] / sum));
}

std::string status_line(const std::string& key) {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind(key + ":", 0) == 0) {
      std::istringstream s(line.substr(key.size() + 1));
      long kb = 0;
      s >> kb;
      std::ostringstream o;
      o << std::fixed << std::setprecision(1) << kb / 1024.0 << " MB";
      return o.str();
    }
  return "?";
}

void memory(const std::string& when) {
  std::cout << when << ": RssAnon " << status_line("RssAnon") << ", RssFile " << status_line("RssFile") << ", VmHWM "
            << status_line("VmHWM") << std::endl;
}

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

int make(const std::string& prefix, int words, const std::string& encodings) {
  cv::Mat train(words, kDim, CV_32F);
  cv::parallel_for_(cv::Range(0, words), [&](const cv::Range& r) {
    for (int i = r.start; i < r.end; ++i) descriptor(static_cast<std::uint64_t>(i), train.ptr<float>(i));
  });
  VocabularyOptions o;
  o.words = words;
  VocabularyStats st;
  const Vocabulary v = Vocabulary::train(train, o, &st);
  std::cout << v.size() << " words, " << st.nodes << " nodes, depth " << st.depth << ", trained in " << st.ms / 1000
            << " s" << std::endl;
  std::stringstream list(encodings);
  std::string e;
  while (std::getline(list, e, ',')) {
    const std::string path = prefix + "." + e + ".vocab";
    const auto t0 = std::chrono::steady_clock::now();
    const std::uint64_t hash = save_vocabulary_file(path, v, LocalFeatureOptions{}, vocabulary_encoding_from_string(e));
    std::cout << path << ": " << std::filesystem::file_size(path) << " bytes, hash " << hash_hex(hash) << ", written in "
              << ms_since(t0) / 1000 << " s" << std::endl;
  }
  return 0;
}

int use(const std::string& path, int images, int queries) {
  memory("before opening");
  auto t0 = std::chrono::steady_clock::now();
  const auto vocab = open_vocabulary_file(path);
  const double open_ms = ms_since(t0);
  std::cout << path << ": " << std::filesystem::file_size(path) << " bytes, " << vocab->size() << " words, "
            << to_string(vocab->encoding()) << ", opened in " << open_ms << " ms" << std::endl;
  memory("after opening");
  const int per_image = 169, step = 17;
  const std::uint64_t words = static_cast<std::uint64_t>(vocab->size());
  // Map image i shows training descriptors (i * step + j) * 7919 mod W, j < 169.
  const auto source = [&](int i, int j) { return ((static_cast<std::uint64_t>(i) * step + j) * 7919ull) % words; };
  BolcfIndex index(vocab);
  cv::Mat d(per_image, kDim, CV_32F);
  t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < images; ++i) {
    for (int j = 0; j < per_image; ++j) descriptor(source(i, j), d.ptr<float>(j));
    index.add_descriptors(i, d);
  }
  std::cout << images << " map images indexed in " << ms_since(t0) / 1000 << " s" << std::endl;
  memory("after indexing");
  cv::RNG rng(7);
  double ms = 0;
  int top1 = 0;
  for (int qi = 0; qi < queries; ++qi) {
    const int at = (qi * 7919 + 13) % images;
    cv::Mat q(per_image, kDim, CV_32F);
    for (int j = 0; j < per_image; ++j) {
      const bool clutter = rng.uniform(0.f, 1.f) < 0.2f;
      descriptor(clutter ? static_cast<std::uint64_t>(rng.uniform(0, static_cast<int>(words))) : source(at, j), q.ptr<float>(j));
      cv::Mat noise(1, kDim, CV_32F);
      rng.fill(noise, cv::RNG::NORMAL, 0, 0.01);
      q.row(j) += noise;
    }
    t0 = std::chrono::steady_clock::now();
    const auto r = index.query(q);
    if (qi > 0) ms += ms_since(t0);  // the first one pays for the lower-bound projection
    top1 += !r.empty() && r[0].frame == at;
  }
  std::cout << queries << " queries: " << ms / std::max(1, queries - 1) << " ms each (after the first), top-1 " << top1
            << "/" << queries << std::endl;
  memory("after the queries");
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    const std::string mode = argc > 1 ? argv[1] : "";
    if (mode == "make" && argc >= 3)
      return make(argv[2], argc > 3 ? std::stoi(argv[3]) : (1 << 20), argc > 4 ? argv[4] : "pq16,uint8,float32");
    if (mode == "use" && argc >= 3)
      return use(argv[2], argc > 3 ? std::stoi(argv[3]) : 2000, argc > 4 ? std::stoi(argv[4]) : 30);
    std::cerr << "usage: vocab_memory make OUT_PREFIX [WORDS] [ENCODINGS] | vocab_memory use FILE [IMAGES] [QUERIES]\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "vocab_memory: " << e.what() << "\n";
    return 1;
  }
}
