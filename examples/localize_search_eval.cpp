// Fast NBNN search settings against the exact search on a built map: for the task queries
// of a dataset (loop-closure exclusion applied), the ms per query (wall and process CPU) of
// the nearest-word search and of the whole index query, the recall of the exact top-10 and
// how often the top-1 is the exact one. The settings run on the same queries in the same
// process, one after the other, so their times are comparable even on a busy machine.
//
// usage: localize_search_eval --map MAP --dataset DIR [--queries N] [--json FILE]
#include <chrono>
#include <cstdio>
#include <ctime>
#include <iostream>
#include <string>

#include <opencv2/imgcodecs.hpp>

#include "changedet/changedet.hpp"

using namespace changedet;

namespace {

double wall_ms() {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now().time_since_epoch()).count();
}
double cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

struct Setting {
  std::string name;
  QueryOptions options;
  double words_ms = 0, words_cpu = 0, query_ms = 0, query_cpu = 0, recall = 0, same_top1 = 0, reranked = 0,
         bound_stops = 0;
};

QueryOptions make(WordSearch m, int checks, int knn, int rerank) {
  QueryOptions q;
  q.word_search = m;
  (m == WordSearch::Flann ? q.flann_checks : q.tree_checks) = checks;
  q.knn_words = knn;
  q.max_rerank = rerank;
  return q;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    std::string map, dataset, json_out;
    int max_queries = 0;
    for (int i = 1; i < argc; ++i) {
      const std::string a = argv[i];
      auto next = [&]() -> std::string {
        if (i + 1 >= argc) throw std::invalid_argument(a + " needs a value");
        return argv[++i];
      };
      if (a == "--map") map = next();
      else if (a == "--dataset") dataset = next();
      else if (a == "--queries") max_queries = std::stoi(next());
      else if (a == "--json") json_out = next();
      else {
        std::cerr << "usage: localize_search_eval --map MAP --dataset DIR [--queries N] [--json FILE]\n";
        return 2;
      }
    }
    CHANGEDET_CHECK(!map.empty() && !dataset.empty(), "--map and --dataset are required");
    const ChangeDetector det = ChangeDetector::load(map);
    const eval::TaskSet tasks = eval::TaskSet::Read(dataset + "/tasks.json");
    const BolcfLocalizer& loc = det.localizer();
    const Vocabulary& voc = loc.vocabulary();
    std::vector<Setting> settings = {
        {"FLANN 512 checks, 32 words, rerank 50 (the default before the tree search)", make(WordSearch::Flann, 512, 32, 50)},
        {"tree 512 checks, 128 words, rerank 50 (the default before 2026-12-22)", make(WordSearch::VocabularyTree, 512, 128, 50)},
        {"tree 256 checks, 64 words, rerank 50", make(WordSearch::VocabularyTree, 256, 64, 50)},
        {"tree 192 checks, 48 words, rerank 50 (default)", make(WordSearch::VocabularyTree, 192, 48, 50)},
        {"tree 128 checks, 32 words, rerank 50", make(WordSearch::VocabularyTree, 128, 32, 50)},
        {"tree 512 checks, 32 words, rerank 50", make(WordSearch::VocabularyTree, 512, 32, 50)},
        {"tree 1024 checks, 128 words, rerank 50", make(WordSearch::VocabularyTree, 1024, 128, 50)},
    };
    // One-time costs: FLANN's kd-trees and the lower-bound projection are built on first use.
    double t0 = wall_ms();
    voc.bound_projection();
    const double bound_ms = wall_ms() - t0;
    const cv::Mat first = cv::imread(dataset + "/" + tasks.tasks.at(0).query);
    CHANGEDET_IO_CHECK(!first.empty(), dataset << "/" << tasks.tasks[0].query << ": cannot read the query");
    std::vector<std::uint32_t> w;
    std::vector<float> d;
    t0 = wall_ms();
    voc.nearest_words(loc.extractor().extract(first).descriptors, 32, 512, w, d, WordSearch::Flann);
    const double flann_build_ms = wall_ms() - t0;
    std::printf("map %s: %zu frames, %d words; first use: lower-bound projection %.0f ms, FLANN trees %.0f ms\n",
                map.c_str(), det.size(), voc.size(), bound_ms, flann_build_ms);

    std::size_t n = tasks.tasks.size();
    if (max_queries > 0) n = std::min<std::size_t>(n, static_cast<std::size_t>(max_queries));
    double extract_ms = 0, extract_cpu = 0, exact_ms = 0;
    for (std::size_t t = 0; t < n; ++t) {
      const eval::Task& task = tasks.tasks[t * tasks.tasks.size() / n];
      const cv::Mat img = cv::imread(dataset + "/" + task.query);
      CHANGEDET_IO_CHECK(!img.empty(), dataset << "/" << task.query << ": cannot read the query");
      double w0 = wall_ms(), c0 = cpu_ms();
      const LocalFeatures lf = loc.extractor().extract(img);
      extract_ms += wall_ms() - w0, extract_cpu += cpu_ms() - c0;
      QueryOptions exact;
      exact.exact = true;
      exact.exclude_frame = task.query_frame;
      exact.exclusion = tasks.exclusion;
      w0 = wall_ms();
      const auto ref = loc.index().query(lf.descriptors, exact);
      exact_ms += wall_ms() - w0;
      for (Setting& s : settings) {
        QueryOptions q = s.options;
        q.exclude_frame = task.query_frame;
        q.exclusion = tasks.exclusion;
        const bool tree = q.word_search == WordSearch::VocabularyTree;
        w0 = wall_ms(), c0 = cpu_ms();
        voc.nearest_words(lf.descriptors, q.knn_words, tree ? q.tree_checks : q.flann_checks, w, d, q.word_search);
        s.words_ms += wall_ms() - w0, s.words_cpu += cpu_ms() - c0;
        QueryStats st;
        w0 = wall_ms(), c0 = cpu_ms();
        const auto fast = loc.index().query(lf.descriptors, q, &st);
        s.query_ms += wall_ms() - w0, s.query_cpu += cpu_ms() - c0;
        s.recall += BolcfIndex::recall(ref, fast);
        s.same_top1 += !fast.empty() && !ref.empty() && fast[0].frame == ref[0].frame;
        s.reranked += st.reranked;
        s.bound_stops += st.bound_stop;
      }
    }
    std::printf("%zu queries: BoLCF features %.1f ms (CPU %.1f ms), exact NBNN %.0f ms per query\n\n", n,
                extract_ms / n, extract_cpu / n, exact_ms / n);
    std::printf("| setting | word search ms (CPU) | index query ms (CPU) | recall of exact top-10 | same top-1 | "
                "re-ranked | bound stops |\n|---|---|---|---|---|---|---|\n");
    Json rows = Json::array();
    for (const Setting& s : settings) {
      std::printf("| %s | %.1f (%.1f) | %.1f (%.1f) | %.3f | %.3f | %.1f | %.2f |\n", s.name.c_str(), s.words_ms / n,
                  s.words_cpu / n, s.query_ms / n, s.query_cpu / n, s.recall / n, s.same_top1 / n, s.reranked / n,
                  s.bound_stops / n);
      Json j = Json::object();
      j["setting"] = s.name;
      j["word_search_ms"] = s.words_ms / n;
      j["word_search_cpu_ms"] = s.words_cpu / n;
      j["query_ms"] = s.query_ms / n;
      j["query_cpu_ms"] = s.query_cpu / n;
      j["recall_exact_top10"] = s.recall / n;
      j["same_top1"] = s.same_top1 / n;
      rows.push_back(j);
    }
    if (!json_out.empty()) {
      Json out = Json::object();
      out["queries"] = n;
      out["features_ms"] = extract_ms / n;
      out["features_cpu_ms"] = extract_cpu / n;
      out["exact_ms"] = exact_ms / n;
      out["rows"] = rows;
      out.write_file(json_out);
    }
    return 0;
  } catch (const std::invalid_argument& e) {
    std::cerr << "localize_search_eval: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "localize_search_eval: " << e.what() << "\n";
    return 1;
  }
}
