// `bolcf_query` row of changedet bench: NBNN query latency against map size (1k, 10k,
// 50k images of synthetic 20-bit codes over a 65,536-word vocabulary of 128-D exemplars),
// fast search (defaults: vocabulary-tree word search) vs exact brute force on the same
// queries, recall of the exact top-10, and bytes per map image for the codes. The note also
// gives the previous default (FLANN word search, 32 words, 512 checks) on the same queries.
#include <chrono>
#include <iostream>
#include <numeric>
#include <sstream>

#include "changedet/bolcf.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

BenchRow run(bool quick) {
  const int dim = 128, groups = quick ? 32 : 256, per_group = quick ? 64 : 256;
  const int true_words = groups * per_group;
  const int per_image = 169, step = 17;
  const std::vector<int> sizes = quick ? std::vector<int>{500} : std::vector<int>{1000, 10000, 50000};
  const std::vector<int> exact_queries = quick ? std::vector<int>{2} : std::vector<int>{10, 4, 3};
  cv::RNG rng(2024);
  // Scene words: `groups` coarse centres, each with `per_group` nearby sub-centres.
  cv::Mat coarse(groups, dim, CV_32F), centres(true_words, dim, CV_32F);
  rng.fill(coarse, cv::RNG::UNIFORM, 0, 1);
  for (int w = 0; w < true_words; ++w) {
    cv::Mat n(1, dim, CV_32F);
    rng.fill(n, cv::RNG::NORMAL, 0, 0.08);
    centres.row(w) = coarse.row(w / per_group) + n;
  }
  auto noisy = [&](int w, float sigma) {
    cv::Mat n(1, dim, CV_32F);
    rng.fill(n, cv::RNG::NORMAL, 0, sigma);
    return cv::Mat(centres.row(w) + n);
  };
  // Vocabulary trained on two noisy samples of every scene word.
  cv::Mat train(2 * true_words, dim, CV_32F);
  for (int i = 0; i < train.rows; ++i) noisy(i % true_words, 0.01f).copyTo(train.row(i));
  VocabularyOptions vo;
  vo.words = true_words;
  auto t0 = std::chrono::steady_clock::now();
  auto vocab = std::make_shared<const Vocabulary>(Vocabulary::train(train, vo));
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
      // A query near map image `at`: its scene words with noise, 20 % replaced by clutter.
      const int at = (qi * 7919 + 13) % sizes[s];
      cv::Mat q(per_image, dim, CV_32F);
      for (int j = 0; j < per_image; ++j) {
        const int w = rng.uniform(0.f, 1.f) < 0.2f ? rng.uniform(0, true_words)
                                                   : route[static_cast<std::size_t>(at) * step + j];
        noisy(w, 0.03f).copyTo(q.row(j));
      }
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

}  // namespace
}  // namespace changedet::cli
