// Motion prior: feature collection, mutual-NN consistency clustering, the vocabulary.
#include "changedet/motion_prior.hpp"

#include <flann/flann.hpp>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <exception>
#include <limits>
#include <mutex>
#include <numeric>
#include <thread>
#include <unordered_map>

#include <opencv2/core/utility.hpp>

#include "changedet/core/check.hpp"
#include "changedet/core/serialize.hpp"

namespace changedet {

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// splitmix64: small, fast, and the same on every platform (std distributions are not).
std::uint64_t splitmix64(std::uint64_t& state) {
  std::uint64_t z = (state += 0x9E3779B97F4A7C15ULL);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}
std::uint64_t hash2(std::uint64_t a, std::uint64_t b) {
  std::uint64_t s = a * 0xD1B54A32D192ED03ULL + b;
  splitmix64(s);
  return splitmix64(s);
}
// Uniform integer in [0, n) (n > 0), by rejection so it is unbiased.
std::uint64_t uniform_below(std::uint64_t& state, std::uint64_t n) {
  const std::uint64_t limit = std::numeric_limits<std::uint64_t>::max() - std::numeric_limits<std::uint64_t>::max() % n;
  std::uint64_t r;
  do r = splitmix64(state);
  while (r >= limit);
  return r % n;
}

// n distinct indices drawn uniformly from [0, m): a partial Fisher-Yates shuffle whose
// swaps are kept in a hash map, so it costs O(n) whatever m is.
std::vector<std::size_t> sample_without_replacement(std::size_t m, std::size_t n, std::uint64_t seed) {
  std::vector<std::size_t> out(n);
  std::unordered_map<std::size_t, std::size_t> swapped;
  swapped.reserve(2 * n);
  std::uint64_t state = seed;
  auto value_at = [&](std::size_t i) {
    auto it = swapped.find(i);
    return it == swapped.end() ? i : it->second;
  };
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t j = i + static_cast<std::size_t>(uniform_below(state, m - i));
    const std::size_t vi = value_at(i), vj = value_at(j);
    out[i] = vj;
    swapped[j] = vi;
  }
  return out;
}

using KdTree = flann::KDTreeSingleIndex<flann::L2_Simple<float>>;

std::unique_ptr<KdTree> build_kdtree(std::vector<float>& data, std::size_t rows) {
  flann::Matrix<float> m(data.data(), rows, 4);
  auto tree = std::make_unique<KdTree>(m, flann::KDTreeSingleIndexParams(/*leaf_max_size=*/10, /*reorder=*/true));
  tree->buildIndex();
  return tree;
}

// 1-NN of every database row among the other rows (index into the database).
void nearest_other_kdtree(std::vector<float>& data, std::size_t n, std::vector<int>& nn) {
  auto tree = build_kdtree(data, n);
  const flann::SearchParams params(flann::FLANN_CHECKS_UNLIMITED, 0.0f, true);
  flann::KNNSimpleResultSet<float> result(2);
  std::size_t idx[2];
  float dist[2];
  for (std::size_t i = 0; i < n; ++i) {
    result.clear();
    tree->findNeighbors(result, &data[4 * i], params);
    const std::size_t got = std::min<std::size_t>(result.size(), 2);
    result.copy(idx, dist, got);
    int best = -1;
    for (std::size_t k = 0; k < got; ++k)
      if (idx[k] != i) {
        best = static_cast<int>(idx[k]);
        break;
      }
    nn[i] = best;
  }
}

void nearest_other_brute(const std::vector<float>& data, std::size_t n, std::vector<int>& nn) {
  // Structure of arrays so the inner loop vectorises.
  std::vector<float> a(n), b(n), c(n), d(n);
  for (std::size_t i = 0; i < n; ++i) {
    a[i] = data[4 * i];
    b[i] = data[4 * i + 1];
    c[i] = data[4 * i + 2];
    d[i] = data[4 * i + 3];
  }
  std::vector<float> dist(n);
  for (std::size_t i = 0; i < n; ++i) {
    const float qa = a[i], qb = b[i], qc = c[i], qd = d[i];
    for (std::size_t j = 0; j < n; ++j) {
      const float da = a[j] - qa, db = b[j] - qb, dc = c[j] - qc, dd = d[j] - qd;
      dist[j] = da * da + db * db + dc * dc + dd * dd;
    }
    dist[i] = std::numeric_limits<float>::infinity();
    nn[i] = static_cast<int>(std::min_element(dist.begin(), dist.end()) - dist.begin());
    if (n < 2) nn[i] = -1;
  }
}

int thread_count(int requested, int jobs) {
  int t = requested > 0 ? requested : std::max(1, cv::getNumThreads());
  return std::max(1, std::min(t, jobs));
}

}  // namespace

// ---- MotionFeature / options --------------------------------------------------------------

double MotionFeature::distance(const MotionFeature& o) const {
  const double a = x0 - o.x0, b = y0 - o.y0, c = x1 - o.x1, d = y1 - o.y1;
  return std::sqrt(a * a + b * b + c * c + d * d);
}

bool MotionFeature::finite() const {
  return std::isfinite(x0) && std::isfinite(y0) && std::isfinite(x1) && std::isfinite(y1);
}

void MotionPriorOptions::check() const {
  CHANGEDET_CHECK(database_size >= 2, "MotionPriorOptions.database_size must be >= 2, got " << database_size);
  CHANGEDET_CHECK(rounds >= 1, "MotionPriorOptions.rounds must be >= 1, got " << rounds);
  CHANGEDET_CHECK(words >= 1, "MotionPriorOptions.words must be >= 1, got " << words);
  CHANGEDET_CHECK(tm == 0 || (tm >= MotionVocabulary::kMinTm && tm <= MotionVocabulary::kMaxTm),
                  "MotionPriorOptions.tm must be 0 (calibrated) or in [" << MotionVocabulary::kMinTm << ", "
                                                                          << MotionVocabulary::kMaxTm << "] px, got " << tm);
  CHANGEDET_CHECK(std::isfinite(tm_false_alarm) && tm_false_alarm > 0 && tm_false_alarm < 1,
                  "MotionPriorOptions.tm_false_alarm must be in (0, 1), got " << tm_false_alarm);
  CHANGEDET_CHECK(calibration_features >= 1, "MotionPriorOptions.calibration_features must be >= 1, got 0");
  CHANGEDET_CHECK(reference_width > 0, "MotionPriorOptions.reference_width must be > 0, got " << reference_width);
  CHANGEDET_CHECK(unit_offset >= 1, "MotionPriorOptions.unit_offset must be >= 1 frame, got " << unit_offset);
  CHANGEDET_CHECK(std::isfinite(unit_length) && unit_length >= 0,
                  "MotionPriorOptions.unit_length must be >= 0 (0 = automatic), got " << unit_length);
  CHANGEDET_CHECK(start_stride >= 1, "MotionPriorOptions.start_stride must be >= 1, got " << start_stride);
  CHANGEDET_CHECK(threads >= 0, "MotionPriorOptions.threads must be >= 0 (0 = automatic), got " << threads);
}

// ---- clustering ---------------------------------------------------------------------------

std::vector<std::size_t> cluster_motion_features(const std::vector<MotionFeature>& features,
                                                 const MotionPriorOptions& options, MotionPriorStats* stats,
                                                 std::vector<int>* passes_out,
                                                 const std::function<void(std::size_t, std::size_t)>& progress) {
  options.check();
  const auto t0 = Clock::now();
  const std::size_t m = features.size();
  CHANGEDET_CHECK(m >= 2, "cluster_motion_features: need at least 2 motion features, got " << m);
  CHANGEDET_CHECK(m < (std::size_t(1) << 32), "cluster_motion_features: " << m << " features exceed 2^32");
  for (std::size_t i = 0; i < m; ++i)
    CHANGEDET_CHECK(features[i].finite(), "cluster_motion_features: feature " << i << " is not finite");

  const std::size_t n = std::min<std::size_t>(static_cast<std::size_t>(options.database_size), m);
  const bool all = n == m;  // every round would draw the same database
  const int rounds_run = all ? 1 : options.rounds;
  const int weight = all ? options.rounds : 1;

  std::vector<std::vector<std::uint32_t>> passed(static_cast<std::size_t>(rounds_run));
  std::atomic<int> next{0};
  // The first exception (of progress) stops every worker; it is rethrown after the join.
  std::mutex progress_mutex;
  std::exception_ptr error;
  std::size_t rounds_done = 0;
  auto rounds = [&]() {
    std::vector<float> data(4 * n);
    std::vector<int> nn(n);
    for (int r = next++; r < rounds_run; r = next++) {
      std::vector<std::size_t> db;
      if (all) {
        db.resize(n);
        std::iota(db.begin(), db.end(), std::size_t(0));
      } else {
        db = sample_without_replacement(m, n, hash2(options.seed, static_cast<std::uint64_t>(r)));
      }
      for (std::size_t i = 0; i < n; ++i) {
        const MotionFeature& f = features[db[i]];
        data[4 * i] = f.x0;
        data[4 * i + 1] = f.y0;
        data[4 * i + 2] = f.x1;
        data[4 * i + 3] = f.y1;
      }
      if (options.search == MotionSearch::kKdTree)
        nearest_other_kdtree(data, n, nn);
      else
        nearest_other_brute(data, n, nn);
      auto& out = passed[static_cast<std::size_t>(r)];
      for (std::size_t i = 0; i < n; ++i) {
        const int j = nn[i];
        if (j >= 0 && nn[static_cast<std::size_t>(j)] == static_cast<int>(i))
          out.push_back(static_cast<std::uint32_t>(db[i]));
      }
      if (progress) {
        std::lock_guard<std::mutex> lock(progress_mutex);
        progress(++rounds_done, static_cast<std::size_t>(rounds_run));
      }
    }
  };
  auto worker = [&]() {
    try {
      rounds();
    } catch (...) {
      std::lock_guard<std::mutex> lock(progress_mutex);
      if (!error) error = std::current_exception();
      next = rounds_run;  // the other workers take no new round
    }
  };
  const int nt = thread_count(options.threads, rounds_run);
  // The calling thread is one of the nt workers (so that progress runs on it too).
  std::vector<std::thread> pool;
  for (int t = 1; t < nt; ++t) pool.emplace_back(worker);
  worker();
  for (auto& th : pool) th.join();
  if (error) std::rethrow_exception(error);

  std::vector<int> passes(m, 0);
  std::size_t total = 0;
  for (const auto& v : passed) {
    total += v.size();
    for (std::uint32_t i : v) passes[i] += weight;
  }

  // Rank: most passes first; ties in a seeded random order (a hash of the index, so the
  // order does not depend on how the features were listed). Only the features that passed
  // are ranked (a small share of millions): their keys are kept beside them, not per feature.
  struct Ranked {
    int passes;
    std::uint64_t key;
    std::size_t index;
  };
  std::vector<Ranked> ranked;
  for (std::size_t i = 0; i < m; ++i)
    if (passes[i] > 0) ranked.push_back({passes[i], hash2(options.seed ^ 0xA5A5A5A5ULL, i), i});
  std::sort(ranked.begin(), ranked.end(), [](const Ranked& a, const Ranked& b) {
    if (a.passes != b.passes) return a.passes > b.passes;
    if (a.key != b.key) return a.key < b.key;
    return a.index < b.index;
  });
  std::vector<std::size_t> order(ranked.size());
  for (std::size_t k = 0; k < ranked.size(); ++k) order[k] = ranked[k].index;
  ranked = {};
  std::size_t keep = static_cast<std::size_t>(options.words);
  if (all && m < static_cast<std::size_t>(options.database_size)) {
    const double share = static_cast<double>(m) / options.database_size;
    keep = std::min(keep, static_cast<std::size_t>(std::ceil(options.words * share)));
  }
  keep = std::min(keep, order.size());
  order.resize(keep);

  if (stats) {
    stats->database_size = n;
    stats->rounds = rounds_run;
    stats->words = keep;
    stats->pass_histogram.assign(static_cast<std::size_t>(options.rounds) + 1, 0);
    for (int p : passes) stats->pass_histogram[static_cast<std::size_t>(p)] += 1;
    stats->min_word_passes = keep ? passes[order.back()] : 0;
    stats->mutual_share = static_cast<double>(total) / (static_cast<double>(n) * rounds_run);
    stats->cluster_ms = ms_since(t0);
  }
  if (passes_out) *passes_out = std::move(passes);
  return order;
}

// ---- vocabulary ---------------------------------------------------------------------------

struct MotionVocabulary::Index {
  std::vector<float> data;
  std::unique_ptr<KdTree> tree;
};

MotionVocabulary::MotionVocabulary() = default;

MotionVocabulary::MotionVocabulary(std::vector<MotionFeature> words, int image_width, double tm, int reference_width)
    : words_(std::move(words)), image_width_(image_width), tm_(tm), reference_width_(reference_width) {
  CHANGEDET_CHECK(image_width > 0, "MotionVocabulary: image_width must be > 0, got " << image_width);
  CHANGEDET_CHECK(reference_width > 0, "MotionVocabulary: reference_width must be > 0, got " << reference_width);
  CHANGEDET_CHECK(tm >= kMinTm && tm <= kMaxTm,
                  "MotionVocabulary: tm must be in [" << kMinTm << ", " << kMaxTm << "] px, got " << tm);
  for (std::size_t i = 0; i < words_.size(); ++i)
    CHANGEDET_CHECK(words_[i].finite(), "MotionVocabulary: word " << i << " is not finite");
  if (words_.empty()) return;
  auto idx = std::make_shared<Index>();
  idx->data.resize(4 * words_.size());
  for (std::size_t i = 0; i < words_.size(); ++i) {
    idx->data[4 * i] = words_[i].x0;
    idx->data[4 * i + 1] = words_[i].y0;
    idx->data[4 * i + 2] = words_[i].x1;
    idx->data[4 * i + 3] = words_[i].y1;
  }
  idx->tree = build_kdtree(idx->data, words_.size());
  index_ = std::move(idx);
}

double MotionVocabulary::threshold_px(int image_width) const {
  CHANGEDET_CHECK(image_width > 0, "MotionVocabulary: image_width must be > 0, got " << image_width);
  return tm_ * image_width / reference_width_;
}

double MotionVocabulary::nearest_distance(const MotionFeature& q, int image_width, int* word) const {
  CHANGEDET_CHECK(image_width > 0, "MotionVocabulary: image_width must be > 0, got " << image_width);
  CHANGEDET_CHECK(q.finite(), "MotionVocabulary: query motion (" << q.x0 << ", " << q.y0 << ", " << q.x1 << ", "
                                                                 << q.y1 << ") is not finite");
  if (word) *word = -1;
  if (!index_) return std::numeric_limits<double>::infinity();
  const float s = static_cast<float>(image_width_) / static_cast<float>(image_width);
  const float v[4] = {q.x0 * s, q.y0 * s, q.x1 * s, q.y1 * s};
  flann::KNNSimpleResultSet<float> result(1);
  index_->tree->findNeighbors(result, v, flann::SearchParams(flann::FLANN_CHECKS_UNLIMITED, 0.0f, true));
  std::size_t i = 0;
  float d2 = 0;
  result.copy(&i, &d2, 1);
  if (word) *word = static_cast<int>(i);
  return std::sqrt(static_cast<double>(d2)) / s;
}

std::vector<double> MotionVocabulary::nearest_distances(const std::vector<MotionFeature>& q, int image_width) const {
  CHANGEDET_CHECK(image_width > 0, "MotionVocabulary: image_width must be > 0, got " << image_width);
  for (std::size_t i = 0; i < q.size(); ++i)
    CHANGEDET_CHECK(q[i].finite(), "MotionVocabulary: query motion " << i << " is not finite");
  std::vector<double> out(q.size());
  cv::parallel_for_(cv::Range(0, static_cast<int>(q.size())), [&](const cv::Range& r) {
    for (int i = r.start; i < r.end; ++i) out[static_cast<std::size_t>(i)] = nearest_distance(q[static_cast<std::size_t>(i)], image_width);
  });
  return out;
}

bool MotionVocabulary::is_anomalous(const MotionFeature& q, int image_width) const {
  return nearest_distance(q, image_width) > threshold_px(image_width);
}

bool MotionVocabulary::is_anomalous(float xq, float yq, float xr, float yr, int image_width) const {
  return is_anomalous(MotionFeature(xq, yq, xr, yr), image_width);
}

namespace {
constexpr std::uint32_t kVocabularyMagic = 0x3156504D;  // "MPV1"
constexpr std::uint32_t kVocabularyVersion = 1;
}  // namespace

std::vector<std::uint8_t> MotionVocabulary::to_bytes() const {
  ByteWriter w;
  w.put_u32(kVocabularyMagic);
  w.put_u32(kVocabularyVersion);
  w.put_i32(image_width_);
  w.put_i32(reference_width_);
  w.put_f64(tm_);
  w.put_u64(words_.size());
  for (const auto& f : words_) {
    w.put_f32(f.x0);
    w.put_f32(f.y0);
    w.put_f32(f.x1);
    w.put_f32(f.y1);
  }
  return w.take();
}

MotionVocabulary MotionVocabulary::from_bytes(const std::uint8_t* data, std::size_t size, const std::string& context) {
  ByteReader r(data, size, context);
  const std::uint32_t magic = r.get_u32();
  CHANGEDET_IO_CHECK(magic == kVocabularyMagic, context << ": not a motion vocabulary (bad magic)");
  const std::uint32_t version = r.get_u32();
  CHANGEDET_IO_CHECK(version == kVocabularyVersion,
                     context << ": motion vocabulary format " << version << " is not supported (expected "
                             << kVocabularyVersion << ")");
  const int width = r.get_i32();
  const int ref_width = r.get_i32();
  const double tm = r.get_f64();
  CHANGEDET_IO_CHECK(width > 0 && ref_width > 0, context << ": bad image widths " << width << ", " << ref_width);
  // Bounded, not only positive: Tm 2e307 made threshold_px overflow to inf for wider images
  // (fuzz_map_sections finding).
  CHANGEDET_IO_CHECK(tm >= kMinTm && tm <= kMaxTm,
                     context << ": bad threshold Tm " << tm << " (expected " << kMinTm << ".." << kMaxTm << " px)");
  const std::size_t n = r.get_count(16, "motion words");
  std::vector<MotionFeature> words(n);
  for (std::size_t i = 0; i < n; ++i) {
    auto& f = words[i];
    f.x0 = r.get_f32();
    f.y0 = r.get_f32();
    f.x1 = r.get_f32();
    f.y1 = r.get_f32();
    CHANGEDET_IO_CHECK(f.finite(), context << ": motion word " << i << " is not finite");
  }
  r.expect_end();
  return MotionVocabulary(std::move(words), width, tm, ref_width);
}

void MotionVocabulary::save(MapFileWriter& map) const { map.add_section(kSection, to_bytes()); }

MotionVocabulary MotionVocabulary::load(const MapFileReader& map) {
  CHANGEDET_IO_CHECK(map.has_section(kSection), map.path() << ": no section '" << kSection << "'");
  const auto v = map.view(kSection);
  return from_bytes(v.data, v.size, map.path() + ": section '" + kSection + "'");
}

// ---- learner ------------------------------------------------------------------------------

MotionPriorLearner::MotionPriorLearner(MotionPriorOptions options) : options_(std::move(options)) {
  options_.check();
  rng_state_ = hash2(options_.seed, 0x5EED);
}

void MotionPriorLearner::clear() {
  stats_ = MotionPriorStats();
  features_.clear();
  image_width_ = 0;
  reservoir_seen_ = 0;
  rng_state_ = hash2(options_.seed, 0x5EED);
}

std::vector<int> MotionPriorLearner::unit_end_frames(int frame_count, const std::vector<Pose>& poses) const {
  CHANGEDET_CHECK(frame_count >= 0, "unit_end_frames: frame_count must be >= 0, got " << frame_count);
  std::vector<int> end(static_cast<std::size_t>(frame_count), -1);
  if (poses.empty() || !options_.use_poses) {
    for (int i = 0; i + options_.unit_offset < frame_count; ++i) end[static_cast<std::size_t>(i)] = i + options_.unit_offset;
    return end;
  }
  CHANGEDET_CHECK(static_cast<int>(poses.size()) >= frame_count,
                  "unit_end_frames: " << poses.size() << " poses for " << frame_count << " frames");
  for (int i = 0; i < frame_count; ++i)
    CHANGEDET_CHECK(poses[static_cast<std::size_t>(i)].finite(), "unit_end_frames: pose " << i << " is not finite");
  std::vector<double> cum(static_cast<std::size_t>(frame_count), 0.0), steps;
  for (int i = 1; i < frame_count; ++i) {
    const double s = (poses[static_cast<std::size_t>(i)].center() - poses[static_cast<std::size_t>(i - 1)].center()).norm();
    steps.push_back(s);
    cum[static_cast<std::size_t>(i)] = cum[static_cast<std::size_t>(i - 1)] + s;
  }
  const double unit = options_.unit_length > 0 ? options_.unit_length : [&] {
    if (steps.empty()) return 0.0;
    std::vector<double> s = steps;
    std::nth_element(s.begin(), s.begin() + s.size() / 2, s.end());
    double med = s[s.size() / 2];
    if (med <= 0) med = cum.back() / steps.size();  // mostly standing still: the mean step
    return med * options_.unit_offset;
  }();
  if (unit <= 0) return end;  // the camera never moves: no unit-length ego-motion exists
  int j = 0;
  for (int i = 0; i < frame_count; ++i) {
    j = std::max(j, i + 1);
    while (j < frame_count && cum[static_cast<std::size_t>(j)] - cum[static_cast<std::size_t>(i)] < unit) ++j;
    if (j < frame_count) end[static_cast<std::size_t>(i)] = j;
  }
  return end;
}

void MotionPriorLearner::store(const MotionFeature& f) {
  ++reservoir_seen_;
  if (options_.max_features == 0 || features_.size() < options_.max_features) {
    features_.push_back(f);
  } else {
    const std::uint64_t r = uniform_below(rng_state_, reservoir_seen_);
    if (r < options_.max_features) features_[static_cast<std::size_t>(r)] = f;
  }
  stats_.features_stored = features_.size();
}

void MotionPriorLearner::add_tracks(const std::vector<Track>& tracks, const std::vector<bool>& anomaly,
                                    int image_width, const std::vector<Pose>& poses) {
  const auto t0 = Clock::now();
  CHANGEDET_CHECK(image_width > 0, "MotionPriorLearner.add_tracks: image_width must be > 0, got " << image_width);
  int frame_count = 0;
  for (std::size_t t = 0; t < tracks.size(); ++t) {
    CHANGEDET_CHECK(tracks[t].start_frame >= 0,
                    "MotionPriorLearner.add_tracks: track " << t << " starts at frame " << tracks[t].start_frame);
    if (!tracks[t].points.empty()) frame_count = std::max(frame_count, tracks[t].end_frame() + 1);
  }
  CHANGEDET_CHECK(anomaly.empty() || static_cast<int>(anomaly.size()) >= frame_count,
                  "MotionPriorLearner.add_tracks: " << anomaly.size() << " anomaly flags, but tracks reach frame "
                                                    << frame_count - 1);
  const bool metric = !poses.empty() && options_.use_poses;
  CHANGEDET_CHECK(!metric || static_cast<int>(poses.size()) >= frame_count,
                  "MotionPriorLearner.add_tracks: " << poses.size() << " poses, but tracks reach frame "
                                                    << frame_count - 1);
  const std::vector<int> end = unit_end_frames(frame_count, metric ? poses : std::vector<Pose>{});
  if (metric) {
    // Report the unit used (the same rule as unit_end_frames).
    stats_.unit_length = options_.unit_length;
    if (stats_.unit_length <= 0 && frame_count > 1) {
      std::vector<double> s;
      for (int i = 1; i < frame_count; ++i)
        s.push_back((poses[static_cast<std::size_t>(i)].center() - poses[static_cast<std::size_t>(i - 1)].center()).norm());
      std::nth_element(s.begin(), s.begin() + s.size() / 2, s.end());
      stats_.unit_length = s[s.size() / 2] * options_.unit_offset;
    }
  } else {
    stats_.unit_length = 0;
  }
  if (image_width_ == 0) image_width_ = image_width;
  const float scale = static_cast<float>(image_width_) / static_cast<float>(image_width);
  // Prefix counts of anomaly frames: any flag in [i, j] is one subtraction.
  std::vector<int> anomalies(static_cast<std::size_t>(frame_count) + 1, 0);
  for (int f = 0; f < frame_count; ++f)
    anomalies[static_cast<std::size_t>(f) + 1] =
        anomalies[static_cast<std::size_t>(f)] + (!anomaly.empty() && anomaly[static_cast<std::size_t>(f)] ? 1 : 0);
  const std::size_t per = options_.both_directions ? 2 : 1;

  const auto piece = [&](const Track& t, int i, int j) {
    const cv::Point2f& a = t.at_frame(i);
    const cv::Point2f& b = t.at_frame(j);
    stats_.features_seen += per;
    const MotionFeature f(a.x * scale, a.y * scale, b.x * scale, b.y * scale);
    if (!f.finite()) {
      stats_.features_skipped_invalid += per;
      return;
    }
    if (options_.skip_anomaly && anomalies[static_cast<std::size_t>(j) + 1] - anomalies[static_cast<std::size_t>(i)] > 0) {
      stats_.features_skipped_anomaly += per;
      return;
    }
    store(f);
    if (options_.both_directions) store(f.reversed());
  };
  // Reserved up front (an upper bound: some pieces are skipped): grown by doubling, the
  // features would take up to twice their bytes, and three times while being copied.
  std::size_t pieces = 0;
  for (const Track& t : tracks)
    for (int k = 0; k < t.length(); k += options_.start_stride) {
      const int i = t.start_frame + k;
      const int j = end[static_cast<std::size_t>(i)];
      if (!options_.all_offsets) {
        pieces += (j >= 0 && j <= t.end_frame()) ? per : 0;
      } else {
        const int last = std::min(j < 0 ? frame_count - 1 : j, t.end_frame());
        pieces += static_cast<std::size_t>(std::max(0, last - i)) * per;
      }
    }
  std::size_t wanted = features_.size() + pieces;
  if (options_.max_features > 0) wanted = std::min(wanted, options_.max_features);
  features_.reserve(wanted);
  for (const Track& t : tracks) {
    ++stats_.tracks;
    for (int k = 0; k < t.length(); k += options_.start_stride) {
      const int i = t.start_frame + k;
      const int j = end[static_cast<std::size_t>(i)];
      if (!options_.all_offsets) {
        if (j < 0 || j > t.end_frame()) continue;  // the track ends before the unit-length motion does
        piece(t, i, j);
        continue;
      }
      // Every piece up to the unit (or up to where the track or the sequence ends).
      const int last = std::min(j < 0 ? frame_count - 1 : j, t.end_frame());
      for (int e = i + 1; e <= last; ++e) piece(t, i, e);
    }
  }
  stats_.collect_ms += ms_since(t0);
}

void MotionPriorLearner::add_features(const std::vector<MotionFeature>& features, int image_width) {
  const auto t0 = Clock::now();
  CHANGEDET_CHECK(image_width > 0, "MotionPriorLearner.add_features: image_width must be > 0, got " << image_width);
  for (std::size_t i = 0; i < features.size(); ++i)
    CHANGEDET_CHECK(features[i].finite(), "MotionPriorLearner.add_features: feature " << i << " is not finite");
  if (image_width_ == 0) image_width_ = image_width;
  const float s = static_cast<float>(image_width_) / static_cast<float>(image_width);
  for (const auto& f : features) {
    ++stats_.features_seen;
    store(MotionFeature(f.x0 * s, f.y0 * s, f.x1 * s, f.y1 * s));
  }
  stats_.collect_ms += ms_since(t0);
}

MotionVocabulary MotionPriorLearner::learn(const std::function<void(std::size_t, std::size_t)>& progress) {
  CHANGEDET_RUNTIME(features_.size() >= 2, "MotionPriorLearner.learn: " << features_.size()
                                               << " motion features collected; at least 2 are needed "
                                                  "(tracks shorter than the unit-length ego-motion give none)");
  constexpr double kFallbackTm = 10.0;  // SPEC.md's value, when nothing can be held out
  constexpr std::size_t kMinForCalibration = 50;
  const bool calibrate = options_.tm <= 0 && features_.size() >= kMinForCalibration;
  if (!calibrate) {
    const std::vector<std::size_t> idx = cluster_motion_features(features_, options_, &stats_, nullptr, progress);
    std::vector<MotionFeature> words;
    words.reserve(idx.size());
    for (std::size_t i : idx) words.push_back(features_[i]);
    stats_.tm = options_.tm > 0 ? options_.tm : kFallbackTm;
    stats_.tm_calibrated = false;
    stats_.calibration_features = 0;
    return MotionVocabulary(std::move(words), image_width_, stats_.tm, options_.reference_width);
  }
  // Hold a seeded sample out of the clustering; its nearest-word distances set Tm, so the
  // threshold says "as far from the words as the worst (false_alarm) share of real static
  // motions of this map", whatever the map's density of motions.
  const std::size_t held = std::min(options_.calibration_features, features_.size() / 5);
  std::vector<std::size_t> out = sample_without_replacement(features_.size(), held, hash2(options_.seed, 0xCA11B));
  const std::size_t all = features_.size();
  std::vector<char> is_held(all, 0);
  for (std::size_t i : out) is_held[i] = 1;
  // The held-out features move out of features_, the others close up in order: the
  // clustering sees the pool a copy would give, without a second copy of up to max_features.
  // features_ is restored however learn ends (it may be called again).
  std::vector<MotionFeature> held_out;
  held_out.reserve(held);
  std::size_t kept = 0;
  for (std::size_t i = 0; i < all; ++i) {
    if (is_held[i]) held_out.push_back(features_[i]);
    else features_[kept++] = features_[i];
  }
  features_.resize(kept);
  struct Restore {
    std::vector<MotionFeature>& features;
    const std::vector<MotionFeature>& held_out;
    const std::vector<char>& is_held;
    ~Restore() {
      // Back to front: a kept feature's place in the pool is never after its own place.
      std::size_t h = held_out.size(), k = features.size();
      features.resize(is_held.size());
      for (std::size_t i = is_held.size(); i-- > 0;) features[i] = is_held[i] ? held_out[--h] : features[--k];
    }
  } restore{features_, held_out, is_held};
  const std::vector<std::size_t> idx = cluster_motion_features(features_, options_, &stats_, nullptr, progress);
  std::vector<MotionFeature> words;
  words.reserve(idx.size());
  for (std::size_t i : idx) words.push_back(features_[i]);
  const auto t0 = Clock::now();
  // Distances with any positive threshold (Tm does not change them).
  const MotionVocabulary probe(words, image_width_, kFallbackTm, options_.reference_width);
  std::vector<double> d = probe.nearest_distances(held_out, image_width_);
  std::sort(d.begin(), d.end());
  const double to_ref = static_cast<double>(options_.reference_width) / image_width_;
  const auto quantile = [&](double q) {
    const std::size_t k = static_cast<std::size_t>(std::ceil(q * static_cast<double>(d.size())));
    return d[std::min(d.size() - 1, k == 0 ? 0 : k - 1)] * to_ref;
  };
  stats_.calibration_features = d.size();
  stats_.calibration_q50 = quantile(0.50);
  stats_.calibration_q90 = quantile(0.90);
  stats_.calibration_q95 = quantile(0.95);
  stats_.calibration_q99 = quantile(0.99);
  // Floor: identical motions everywhere (a camera that barely moves) must not give Tm = 0.
  stats_.tm = std::max(quantile(1.0 - options_.tm_false_alarm), 0.5);
  stats_.tm_calibrated = true;
  stats_.cluster_ms += ms_since(t0);
  return MotionVocabulary(std::move(words), image_width_, stats_.tm, options_.reference_width);
}

}  // namespace changedet
