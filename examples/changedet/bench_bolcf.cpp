// `bolcf_query` row of changedet bench: NBNN query latency against map size (1k, 10k,
// 50k images of synthetic 20-bit codes over a 65,536-word vocabulary of 128-D exemplars),
// fast search (defaults: vocabulary-tree word search) vs exact brute force on the same
// queries, recall of the exact top-10, and bytes per map image for the codes. The note also
// gives the previous default (FLANN word search, 32 words, 512 checks) on the same queries.
#include <chrono>
#include <filesystem>
#include <iostream>
#include <numeric>
#include <sstream>

#include <stdlib.h>

#include "changedet/bolcf.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

std::string make_temp_dir(const std::string& name) {
  std::string t = (std::filesystem::temp_directory_path() / (name + ".XXXXXX")).string();
  CHANGEDET_RUNTIME(::mkdtemp(t.data()) != nullptr, "cannot make a temporary folder " << t);
  return t;
}

// Synthetic scene words: `groups` coarse centres, each with `per_group` nearby sub-centres,
// and a training set of two noisy samples of every scene word.
struct Scene {
  int dim = 128;
  cv::Mat centres, train;
  cv::RNG rng{2024};
  Scene(int groups, int per_group) {
    const int true_words = groups * per_group;
    cv::Mat coarse(groups, dim, CV_32F);
    centres.create(true_words, dim, CV_32F);
    rng.fill(coarse, cv::RNG::UNIFORM, 0, 1);
    for (int w = 0; w < true_words; ++w) {
      cv::Mat n(1, dim, CV_32F);
      rng.fill(n, cv::RNG::NORMAL, 0, 0.08);
      centres.row(w) = coarse.row(w / per_group) + n;
    }
    train.create(2 * true_words, dim, CV_32F);
    for (int i = 0; i < train.rows; ++i) noisy(i % true_words, 0.01f).copyTo(train.row(i));
  }
  int words() const { return centres.rows; }
  cv::Mat noisy(int w, float sigma) {
    cv::Mat n(1, dim, CV_32F);
    rng.fill(n, cv::RNG::NORMAL, 0, sigma);
    return cv::Mat(centres.row(w) + n);
  }
  // A query near route image `at`: its scene words with noise, 20 % replaced by clutter.
  cv::Mat query(const std::vector<int>& route, int at, int per_image, int step) {
    cv::Mat q(per_image, dim, CV_32F);
    for (int j = 0; j < per_image; ++j) {
      const int w = rng.uniform(0.f, 1.f) < 0.2f ? rng.uniform(0, words()) : route[static_cast<std::size_t>(at) * step + j];
      noisy(w, 0.03f).copyTo(q.row(j));
    }
    return q;
  }
};

BenchRow run(bool quick) {
  const int groups = quick ? 32 : 256, per_group = quick ? 64 : 256;
  Scene scene(groups, per_group);
  const int dim = scene.dim, true_words = scene.words();
  const int per_image = 169, step = 17;
  const std::vector<int> sizes = quick ? std::vector<int>{500} : std::vector<int>{1000, 10000, 50000};
  const std::vector<int> exact_queries = quick ? std::vector<int>{2} : std::vector<int>{10, 4, 3};
  cv::RNG& rng = scene.rng;
  const cv::Mat& centres = scene.centres;
  VocabularyOptions vo;
  vo.words = true_words;
  auto t0 = std::chrono::steady_clock::now();
  auto vocab = std::make_shared<const Vocabulary>(Vocabulary::train(scene.train, vo));
  const double train_ms = ms_since(t0);
  const std::vector<std::uint32_t> word_of = vocab->encode(centres);
  // Map images along a route: image i sees scene words L[i*step .. i*step+169).
  const int max_images = sizes.back();
  std::vector<int> route(static_cast<std::size_t>(max_images) * step + per_image);
  for (auto& w : route) w = rng.uniform(0, true_words);

  std::ostringstream note;
  note << vocab->size() << " words x " << dim << "-D (trained " << train_ms / 1000 << " s);";
  BenchRow row;
  row.name = "bolcf_query";
  row.baseline = "exact NBNN brute force";
  for (std::size_t s = 0; s < sizes.size(); ++s) {
    BolcfIndex index(vocab);
    for (int i = 0; i < sizes[s]; ++i) {
      std::vector<std::uint32_t> c(per_image);
      for (int j = 0; j < per_image; ++j) c[j] = word_of[route[static_cast<std::size_t>(i) * step + j]];
      index.add(i, c);
    }
    double fast_ms = 0, exact_ms = 0, recall = 0, reranked = 0, flann_ms = 0, flann_recall = 0;
    int top1 = 0;
    const int nq = exact_queries[s];
    for (int qi = 0; qi < nq; ++qi) {
      const int at = (qi * 7919 + 13) % sizes[s];
      const cv::Mat q = scene.query(route, at, per_image, step);
      QueryOptions eo;
      eo.exact = true;
      t0 = std::chrono::steady_clock::now();
      const auto ex = index.query(q, eo);
      exact_ms += ms_since(t0);
      QueryStats st;
      QueryOptions previous;  // the default before the vocabulary-tree search
      previous.word_search = WordSearch::Flann;
      previous.knn_words = 32;
      previous.flann_checks = 512;
      index.query(q, previous, &st);  // warm-up (FLANN trees are built on first use)
      t0 = std::chrono::steady_clock::now();
      const auto fl = index.query(q, previous, &st);
      flann_ms += ms_since(t0);
      flann_recall += BolcfIndex::recall(ex, fl);
      t0 = std::chrono::steady_clock::now();
      const auto fa = index.query(q, QueryOptions{}, &st);
      fast_ms += ms_since(t0);
      recall += BolcfIndex::recall(ex, fa);
      reranked += st.reranked;
      top1 += !fa.empty() && std::abs(fa[0].frame - at) <= 1;
    }
    fast_ms /= nq, exact_ms /= nq, recall /= nq, reranked /= nq, flann_ms /= nq, flann_recall /= nq;
    note << " " << sizes[s] << " images: fast " << fast_ms << " ms, exact " << exact_ms << " ms (x"
         << exact_ms / fast_ms << "), recall@10 " << recall << " over " << nq << " queries, reranked " << reranked
         << ", top-1 " << top1 << "/" << nq << ", " << index.bytes_per_image() << " B/image; previous default (FLANN) "
         << flann_ms << " ms, recall@10 " << flann_recall << ";";
    std::cerr << "bolcf_query: " << sizes[s] << " images: fast " << fast_ms << " ms, exact " << exact_ms
              << " ms, recall@10 " << recall << ", " << index.bytes_per_image() << " bytes/image; previous default "
              << "(FLANN word search) " << flann_ms << " ms, recall@10 " << flann_recall << std::endl;
    row.ms = fast_ms;
    row.baseline_ms = exact_ms;
  }
  row.note = note.str();
  return row;
}

const RegisterBench reg("bolcf_query", run);

// `bolcf_vocabulary_uint8` and `bolcf_vocabulary_pq` rows: localize (index query) on one
// map of 10,000 images with the same vocabulary read from two files of different encodings
// (uint8 vs float32; pq16 vs uint8), both opened shared (open_vocabulary_file), the same
// queries in the same run; the note gives the file sizes, the open times and how often the
// tested encoding's top-1 / top-10 agree with the baseline's.
BenchRow compare_encodings(bool quick, const char* name, VocabularyEncoding tested, VocabularyEncoding base) {
  Scene scene(quick ? 32 : 256, quick ? 64 : 256);
  const int per_image = 169, step = 17, images = quick ? 500 : 10000, queries = quick ? 3 : 30;
  VocabularyOptions vo;
  vo.words = scene.words();
  const Vocabulary trained = Vocabulary::train(scene.train, vo);
  const std::string dir = make_temp_dir("bench_vocabulary");
  const std::string ft = dir + "/" + to_string(tested) + ".vocab", fb = dir + "/" + to_string(base) + ".vocab";
  auto t0 = std::chrono::steady_clock::now();
  save_vocabulary_file(ft, trained, LocalFeatureOptions{}, tested);
  const double save_t = ms_since(t0);
  save_vocabulary_file(fb, trained, LocalFeatureOptions{}, base);
  t0 = std::chrono::steady_clock::now();
  const auto vt = open_vocabulary_file(ft);
  const double open_t = ms_since(t0);
  t0 = std::chrono::steady_clock::now();
  const auto vb = open_vocabulary_file(fb);
  const double open_b = ms_since(t0);
  std::vector<int> route(static_cast<std::size_t>(images) * step + per_image);
  for (auto& w : route) w = scene.rng.uniform(0, scene.words());
  // Each map is indexed with its own vocabulary's words.
  BolcfIndex it(vt), ib(vb);
  const std::vector<std::uint32_t> wt = vt->encode(scene.centres), wb = vb->encode(scene.centres);
  for (int i = 0; i < images; ++i) {
    std::vector<std::uint32_t> ct(per_image), cb(per_image);
    for (int j = 0; j < per_image; ++j) {
      const int w = route[static_cast<std::size_t>(i) * step + j];
      ct[j] = wt[w];
      cb[j] = wb[w];
    }
    it.add(i, ct);
    ib.add(i, cb);
  }
  double ms_t = 0, ms_b = 0, overlap = 0;
  int same_top1 = 0, top1_t = 0, top1_b = 0;
  for (int qi = 0; qi < queries; ++qi) {
    const int at = (qi * 7919 + 13) % images;
    const cv::Mat q = scene.query(route, at, per_image, step);
    if (qi == 0) it.query(q), ib.query(q);  // warm-up: the lower-bound projections
    t0 = std::chrono::steady_clock::now();
    const auto a = it.query(q);
    ms_t += ms_since(t0);
    t0 = std::chrono::steady_clock::now();
    const auto b = ib.query(q);
    ms_b += ms_since(t0);
    same_top1 += !a.empty() && !b.empty() && a[0].frame == b[0].frame;
    top1_t += !a.empty() && std::abs(a[0].frame - at) <= 1;
    top1_b += !b.empty() && std::abs(b[0].frame - at) <= 1;
    overlap += BolcfIndex::recall(b, a);
  }
  std::error_code ec;
  const auto bt = std::filesystem::file_size(ft, ec), bb = std::filesystem::file_size(fb, ec);
  std::filesystem::remove_all(dir, ec);
  BenchRow row;
  row.name = name;
  row.ms = ms_t / queries;
  row.baseline = std::string("the same vocabulary as ") + to_string(base);
  row.baseline_ms = ms_b / queries;
  std::ostringstream note;
  note << trained.size() << " words x 128-D, " << images << " map images, " << queries << " queries: " << to_string(tested)
       << " file " << bt << " B (" << double(bt) / trained.size() << " B/word) vs " << to_string(base) << " " << bb << " B ("
       << double(bb) / trained.size() << " B/word); written in " << save_t << " ms; open " << open_t << " ms vs " << open_b
       << " ms; same top-1 " << same_top1 << "/" << queries << ", top-1 correct " << top1_t << " vs " << top1_b
       << ", top-10 overlap " << overlap / queries;
  row.note = note.str();
  std::cerr << name << ": " << note.str() << std::endl;
  return row;
}

BenchRow run_uint8(bool quick) {
  return compare_encodings(quick, "bolcf_vocabulary_uint8", VocabularyEncoding::Uint8, VocabularyEncoding::Float32);
}
BenchRow run_pq(bool quick) {
  return compare_encodings(quick, "bolcf_vocabulary_pq", VocabularyEncoding::Pq16, VocabularyEncoding::Uint8);
}

const RegisterBench reg_uint8("bolcf_vocabulary_uint8", run_uint8);
const RegisterBench reg_pq("bolcf_vocabulary_pq", run_pq);

}  // namespace
}  // namespace changedet::cli
