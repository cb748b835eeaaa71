// Many threads querying one loaded map (issue #9): localize, detect and score calls mixed,
// on several queries, repeated, on a map freshly loaded from its file (memory-mapped, every
// lazy part -- section CRC checks, keyframe loads, FLANN indices -- first touched by the
// threads at once) give exactly the serial results. scripts/ci-tsan.sh runs this file under
// ThreadSanitizer.
#include <atomic>
#include <thread>

#include <opencv2/core/utility.hpp>
#include <opencv2/imgcodecs.hpp>

#include "changedet/changedet.hpp"
#include "facade_fixture.hpp"
#include "test_util.hpp"

using namespace changedet;

namespace {

int env_int(const char* name, int fallback) {
  const char* v = std::getenv(name);
  return v && *v ? std::atoi(v) : fallback;
}

// CHANGEDET_OPENCV_THREADS=N calls cv::setNumThreads(N) before any test; scripts/ci-tsan.sh
// sets 1, so that OpenCV's parallel_for_ runs every loop body in its calling thread (TBB is
// not instrumented: TSan cannot see its hand-over between a caller and its workers).
const bool opencv_threads_set = [] {
  const int n = env_int("CHANGEDET_OPENCV_THREADS", -1);
  if (n >= 0) cv::setNumThreads(n);
  return n >= 0;
}();

struct Answer {
  std::vector<QueryResult> localization;
  DetectionResult detection;
  std::vector<sbow::FeatureScore> with_prior, without_prior;
};

Answer ask(const ChangeDetector& det, const cv::Mat& image, const DetectOptions& o, int op_order) {
  Answer a;
  // The same calls in different orders, so threads hit the lazy parts in different states.
  const auto loc = [&] { a.localization = det.localize(image, 0, o); };
  const auto dtc = [&] { a.detection = det.detect(image, o); };
  const auto scr = [&] {
    const std::vector<int> refs = det.references_for(det.localize(image, 0, o), o);
    const sbow::ImageFeatures q = det.extract_query(image);
    a.with_prior = det.score_against(q, refs, true);
    a.without_prior = det.score_against(q, refs, false);
  };
  if (op_order % 3 == 0) loc(), dtc(), scr();
  else if (op_order % 3 == 1) scr(), loc(), dtc();
  else dtc(), scr(), loc();
  return a;
}

void require_same_scores(const std::vector<sbow::FeatureScore>& a, const std::vector<sbow::FeatureScore>& b) {
  REQUIRE(a.size() == b.size());
  for (std::size_t i = 0; i < a.size(); ++i) {
    REQUIRE(a[i].x == b[i].x);
    REQUIRE(a[i].y == b[i].y);
    REQUIRE(a[i].likelihood == b[i].likelihood);
    REQUIRE(a[i].hamming == b[i].hamming);
    REQUIRE(a[i].anomalous_motion == b[i].anomalous_motion);
    REQUIRE(a[i].reference_frame == b[i].reference_frame);
    REQUIRE(a[i].reference_feature == b[i].reference_feature);
  }
}

void require_same(const Answer& a, const Answer& b) {
  REQUIRE(a.localization.size() == b.localization.size());
  for (std::size_t i = 0; i < a.localization.size(); ++i) {
    REQUIRE(a.localization[i].frame == b.localization[i].frame);
    REQUIRE(a.localization[i].distance == b.localization[i].distance);
  }
  REQUIRE(a.detection.references == b.detection.references);
  REQUIRE(a.detection.localization.size() == b.detection.localization.size());
  require_same_scores(a.detection.features, b.detection.features);
  require_same_scores(a.with_prior, b.with_prior);
  require_same_scores(a.without_prior, b.without_prior);
}

}  // namespace

TEST_CASE("concurrent queries on a loaded map give exactly the serial results", "[concurrency][facade]") {
  const std::string map = test::facade_map_path();
  const std::string data = test::facade_dataset();
  const eval::TaskSet tasks = eval::TaskSet::Read(data + "/tasks.json");
  const int n_queries = std::min<int>(env_int("CHANGEDET_CONCURRENCY_QUERIES", 4), static_cast<int>(tasks.tasks.size()));
  const int n_threads = env_int("CHANGEDET_CONCURRENCY_THREADS", 8);
  const int rounds = env_int("CHANGEDET_CONCURRENCY_ROUNDS", 2);
  std::vector<cv::Mat> images;
  std::vector<DetectOptions> options;
  for (int t = 0; t < n_queries; ++t) {
    images.push_back(cv::imread(data + "/" + tasks.tasks[t].query));
    DetectOptions o;
    // Half the queries with the task's exclusion, half without: two index masks.
    if (t % 2 == 0) {
      o.exclude_frame = tasks.tasks[t].query_frame;
      o.exclusion = tasks.exclusion;
    }
    options.push_back(o);
  }

  // Serial answers, from one loaded copy.
  std::vector<Answer> serial;
  {
    const ChangeDetector det = ChangeDetector::load(map);
    for (int q = 0; q < n_queries; ++q) serial.push_back(ask(det, images[q], options[q], 0));
  }
  for (const auto& s : serial) REQUIRE_FALSE(s.detection.features.empty());

  // A fresh load: the threads are the first to touch everything lazy.
  const ChangeDetector det = ChangeDetector::load(map);
  std::vector<std::vector<Answer>> got(n_threads);
  std::vector<std::vector<int>> asked(n_threads);
  std::atomic<int> ready{0};
  std::vector<std::thread> threads;
  std::vector<std::exception_ptr> errors(n_threads);
  for (int th = 0; th < n_threads; ++th) {
    threads.emplace_back([&, th] {
      try {
        ++ready;
        while (ready.load() < n_threads) std::this_thread::yield();  // start together
        for (int r = 0; r < rounds; ++r)
          for (int k = 0; k < n_queries; ++k) {
            const int q = (k + th + r) % n_queries;
            asked[th].push_back(q);
            got[th].push_back(ask(det, images[q], options[q], th + r));
          }
      } catch (...) {
        errors[th] = std::current_exception();
      }
    });
  }
  for (auto& t : threads) t.join();
  for (const auto& e : errors)
    if (e) std::rethrow_exception(e);
  std::size_t compared = 0;
  for (int th = 0; th < n_threads; ++th)
    for (std::size_t i = 0; i < got[th].size(); ++i) {
      INFO("thread " << th << ", call " << i << ", query " << asked[th][i]);
      require_same(got[th][i], serial[asked[th][i]]);
      ++compared;
    }
  REQUIRE(compared == static_cast<std::size_t>(n_threads * rounds * n_queries));
  WARN("concurrent queries: " << n_threads << " threads x " << rounds << " rounds x " << n_queries
                              << " queries (localize + detect + score with/without prior each) = " << compared
                              << " answers, all equal to the serial ones (OpenCV threads: "
                              << (opencv_threads_set ? std::to_string(cv::getNumThreads()) : std::string("default"))
                              << ")");
}

TEST_CASE("concurrent section reads of a freshly opened map file", "[concurrency][core]") {
  const MapFileReader reader(test::facade_map_path());
  std::vector<std::vector<std::uint8_t>> expected;
  {
    const MapFileReader serial(test::facade_map_path());
    for (const auto& s : serial.sections()) expected.push_back(serial.read(s.name));
  }
  const int n_threads = env_int("CHANGEDET_CONCURRENCY_THREADS", 8);
  std::vector<std::thread> threads;
  std::atomic<int> mismatches{0}, errors{0};
  for (int th = 0; th < n_threads; ++th)
    threads.emplace_back([&, th] {
      try {
        const auto& secs = reader.sections();
        for (std::size_t k = 0; k < secs.size(); ++k) {
          const std::size_t i = (k * 7 + th) % secs.size();  // threads in different orders
          const auto v = reader.view(secs[i].name);
          if (std::vector<std::uint8_t>(v.data, v.data + v.size) != expected[i]) ++mismatches;
        }
        reader.verify_all();
      } catch (...) {
        ++errors;
      }
    });
  for (auto& t : threads) t.join();
  REQUIRE(errors == 0);
  REQUIRE(mismatches == 0);
}

TEST_CASE("streams in two threads on one loaded map give exactly the serial streams", "[concurrency][stream]") {
  // DetectionStream (issue #15): one stream per robot, any number on one map; each push
  // serialised by the stream's own mutex, the map's queries shared.
  const ChangeDetector det = ChangeDetector::load(test::facade_map_path());
  const auto seq = Sequence::Open(test::facade_dataset());
  const std::size_t frames = 6;
  const std::size_t starts[2] = {10, 60};
  const auto run = [&](std::size_t start) {
    DetectionStream s(det);
    std::vector<StreamFrame> out;
    for (std::size_t i = 0; i < frames; ++i)
      out.push_back(s.push(seq->load_image(start + i), static_cast<double>(start + i)));
    return out;
  };
  std::vector<StreamFrame> serial[2] = {run(starts[0]), run(starts[1])};
  std::vector<StreamFrame> parallel[2];
  std::thread a([&] { parallel[0] = run(starts[0]); });
  std::thread b([&] { parallel[1] = run(starts[1]); });
  a.join();
  b.join();
  for (int k = 0; k < 2; ++k)
    for (std::size_t i = 0; i < frames; ++i) {
      const StreamFrame &x = serial[k][i], &y = parallel[k][i];
      REQUIRE(x.localization.size() == y.localization.size());
      for (std::size_t j = 0; j < x.localization.size(); ++j) {
        REQUIRE(x.localization[j].frame == y.localization[j].frame);
        REQUIRE(x.localization[j].weight == y.localization[j].weight);
      }
      REQUIRE(x.detection.references == y.detection.references);
      require_same_scores(x.detection.features, y.detection.features);
    }
  // One stream pushed from two threads: every frame lands once, in some order.
  DetectionStream shared(det);
  std::thread c([&] { for (std::size_t i = 0; i < 3; ++i) shared.push(seq->load_image(20 + i)); });
  std::thread d([&] { for (std::size_t i = 0; i < 3; ++i) shared.push(seq->load_image(30 + i)); });
  c.join();
  d.join();
  REQUIRE(shared.frames() == 6);
}
