// Hierarchical k-means vocabulary (vocabulary tree) with up to 2^20 leaves = words.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <exception>
#include <limits>
#include <mutex>
#include <numeric>
#include <cstring>

#include <flann/flann.hpp>
#include <opencv2/core/hal/hal.hpp>

#include "changedet/bolcf.hpp"

namespace changedet {

void VocabularyOptions::check() const {
  CHANGEDET_CHECK(words >= 2 && words <= Vocabulary::kMaxWords,
                  "VocabularyOptions.words: " << words << " not in 2..2^20 (" << Vocabulary::kMaxWords << ")");
  CHANGEDET_CHECK(branching >= 2 && branching <= 1024, "VocabularyOptions.branching: " << branching << " not in 2..1024");
  CHANGEDET_CHECK(iterations >= 1 && iterations <= 1000, "VocabularyOptions.iterations: " << iterations << " not in 1..1000");
  CHANGEDET_CHECK(max_node_samples >= branching,
                  "VocabularyOptions.max_node_samples: " << max_node_samples << " is below branching " << branching);
}

struct Vocabulary::Impl {
  struct Node {
    std::int32_t first_child = -1;
    std::int32_t num_children = 0;
    std::int32_t word = -1;  // leaves: the word (row of exemplars)
    std::int32_t row = -1;   // inner nodes: row of `inner`
  };
  int dim = 0;
  std::vector<Node> nodes;
  cv::Mat inner;      // inner nodes x D, in node order (a one-word vocabulary: empty)
  cv::Mat exemplars;  // words x D, in node order of the leaves
  // Keeps the memory-mapped file alive when `inner`/`exemplars` view it (float files).
  std::shared_ptr<const void> backing;
  VocabularyEncoding encoding = VocabularyEncoding::Float32;
  std::uint32_t layout = 0;  // the layout it was read from (0: trained)
  VocabularyFileRef file;  // hash 0: not opened from a vocabulary file
  mutable std::once_flag flann_once;
  mutable std::unique_ptr<flann::Index<flann::L2<float>>> flann;
  mutable std::once_flag bound_once;
  mutable BoundProjection bound;

  const float* vec(std::size_t node) const {
    const Node& n = nodes[node];
    return n.word >= 0 ? exemplars.ptr<float>(n.word) : inner.ptr<float>(n.row);
  }
  // Numbers words and inner rows in node order. Returns the counts.
  void number(int& words, int& inner_rows) {
    words = 0;
    inner_rows = 0;
    for (auto& n : nodes) {
      n.word = n.num_children == 0 ? words++ : -1;
      n.row = n.num_children == 0 ? -1 : inner_rows++;
    }
  }
  // From one centroid row per node (root row unused when it has children).
  void finish(const cv::Mat& rows) {
    int words = 0, inner_rows = 0;
    number(words, inner_rows);
    exemplars.create(words, dim, CV_32F);
    inner.create(inner_rows, dim, CV_32F);
    for (std::size_t i = 0; i < nodes.size(); ++i) {
      const int r = static_cast<int>(i);
      if (nodes[i].word >= 0) rows.row(r).copyTo(exemplars.row(nodes[i].word));
      else rows.row(r).copyTo(inner.row(nodes[i].row));
    }
  }
  // Breadth-first order: node 0 the root, each node's children consecutive and in the
  // order of their parents, so first_child is the running sum of the children counts
  // (what layouts 2 and 3 store instead of it).
  bool breadth_first() const {
    std::int64_t next = 1;
    for (const auto& n : nodes) {
      if (n.num_children == 0) continue;
      if (n.first_child != next) return false;
      next += n.num_children;
    }
    return next == static_cast<std::int64_t>(nodes.size());
  }
  // Renumbers the nodes breadth-first (children keep their order); `rows` follows.
  void make_breadth_first(std::vector<cv::Mat>& rows) {
    std::vector<std::int32_t> order{0};
    order.reserve(nodes.size());
    for (std::size_t k = 0; k < order.size(); ++k) {
      const Node& n = nodes[order[k]];
      for (std::int32_t c = n.first_child; c < n.first_child + n.num_children; ++c) order.push_back(c);
    }
    std::vector<Node> nn(order.size());
    std::vector<cv::Mat> nr(order.size());
    std::int32_t next = 1;
    for (std::size_t k = 0; k < order.size(); ++k) {
      nn[k].num_children = nodes[order[k]].num_children;
      if (nn[k].num_children > 0) {
        nn[k].first_child = next;
        next += nn[k].num_children;
      }
      nr[k] = rows[order[k]];
    }
    nodes = std::move(nn);
    rows = std::move(nr);
  }
  std::uint32_t encode(const float* d) const {
    std::size_t node = 0;
    while (nodes[node].num_children > 0) {
      const int c0 = nodes[node].first_child;
      int best = c0;
      float bd = std::numeric_limits<float>::max();
      for (int c = c0; c < c0 + nodes[node].num_children; ++c) {
        const float dd = cv::hal::normL2Sqr_(d, vec(static_cast<std::size_t>(c)), dim);
        if (dd < bd) bd = dd, best = c;
      }
      node = static_cast<std::size_t>(best);
    }
    return static_cast<std::uint32_t>(nodes[node].word);
  }

  // Best-bin-first search of the k nearest words of `q` in the vocabulary tree: descend to
  // the nearest child at every level, queueing the other children by the distance to their
  // centroid; resume from the nearest queued node until `checks` words were examined (and
  // at least k). Sibling centroids (and leaf exemplars) are consecutive rows, so every step
  // reads contiguous memory. Output: k words with squared distances, ascending.
  void tree_knn(const float* q, int k, int checks, std::vector<std::pair<float, std::int32_t>>& best,
                std::vector<std::pair<float, std::int32_t>>& queue) const {
    best.clear();
    queue.clear();
    const auto farther = [](const std::pair<float, std::int32_t>& a, const std::pair<float, std::int32_t>& b) {
      return a.first > b.first || (a.first == b.first && a.second > b.second);
    };
    const auto nearer = [](const std::pair<float, std::int32_t>& a, const std::pair<float, std::int32_t>& b) {
      return a.first < b.first || (a.first == b.first && a.second < b.second);
    };
    int checked = 0;
    const auto add_word = [&](float d, std::int32_t w) {
      ++checked;
      if (static_cast<int>(best.size()) < k) {
        best.emplace_back(d, w);
        std::push_heap(best.begin(), best.end(), nearer);  // max-heap: the worst on top
      } else if (nearer({d, w}, best.front())) {
        std::pop_heap(best.begin(), best.end(), nearer);
        best.back() = {d, w};
        std::push_heap(best.begin(), best.end(), nearer);
      }
    };
    if (nodes[0].num_children == 0) {  // a one-word vocabulary
      add_word(cv::hal::normL2Sqr_(q, vec(0), dim), nodes[0].word);
    }
    std::int32_t node = 0;
    for (;;) {
      while (node >= 0 && nodes[node].num_children > 0) {
        const Node& n = nodes[node];
        std::int32_t next = -1;
        float next_d = std::numeric_limits<float>::max();
        for (std::int32_t c = n.first_child; c < n.first_child + n.num_children; ++c) {
          const float d = cv::hal::normL2Sqr_(q, vec(static_cast<std::size_t>(c)), dim);
          if (nodes[c].num_children == 0) {
            add_word(d, nodes[c].word);
          } else if (next < 0 || d < next_d) {
            if (next >= 0) {
              queue.emplace_back(next_d, next);
              std::push_heap(queue.begin(), queue.end(), farther);  // min-heap: the nearest on top
            }
            next = c;
            next_d = d;
          } else {
            queue.emplace_back(d, c);
            std::push_heap(queue.begin(), queue.end(), farther);
          }
        }
        node = next;
      }
      if (queue.empty() || (checked >= checks && static_cast<int>(best.size()) >= k)) break;
      std::pop_heap(queue.begin(), queue.end(), farther);
      node = queue.back().second;
      queue.pop_back();
    }
    std::sort(best.begin(), best.end(), nearer);
  }
};

Vocabulary::Vocabulary() : impl_(std::make_unique<Impl>()) {}
Vocabulary::~Vocabulary() = default;
Vocabulary::Vocabulary(Vocabulary&&) noexcept = default;
Vocabulary& Vocabulary::operator=(Vocabulary&&) noexcept = default;

int Vocabulary::size() const { return impl_->exemplars.rows; }
int Vocabulary::dimension() const { return impl_->dim; }
const cv::Mat& Vocabulary::exemplars() const { return impl_->exemplars; }

const Vocabulary::BoundProjection& Vocabulary::bound_projection() const {
  std::call_once(impl_->bound_once, [this] {
    const cv::Mat& ex = impl_->exemplars;
    if (ex.rows < kBoundDims || ex.cols < 2 * kBoundDims) return;
    // Principal axes of (at most 20,000 evenly spaced) exemplars: deterministic, and any
    // orthonormal basis gives valid bounds; the principal one gives tight ones.
    const int step = std::max(1, ex.rows / 20000);
    cv::Mat sample;
    for (int i = 0; i < ex.rows; i += step) sample.push_back(ex.row(i));
    const cv::PCA pca(sample, cv::noArray(), cv::PCA::DATA_AS_ROW, kBoundDims);
    BoundProjection b;
    pca.eigenvectors.convertTo(b.basis, CV_32F);
    // Re-orthonormalise in double (Gram-Schmidt) so the bound holds to rounding.
    cv::Mat basis64;
    b.basis.convertTo(basis64, CV_64F);
    for (int i = 0; i < basis64.rows; ++i) {
      cv::Mat r = basis64.row(i);
      for (int j = 0; j < i; ++j) r -= basis64.row(j).dot(r) * basis64.row(j);
      const double len = cv::norm(r);
      if (!(len > 1e-6)) return;  // degenerate axes: no bounds (the plain exact distance)
      r /= len;
    }
    basis64.convertTo(b.basis, CV_32F);
    b.projected.create(ex.rows, kBoundDims, CV_32F);
    cv::parallel_for_(cv::Range(0, ex.rows), [&](const cv::Range& r) {
      for (int i = r.start; i < r.end; ++i) {
        const float* e = ex.ptr<float>(i);
        float* o = b.projected.ptr<float>(i);
        for (int j = 0; j < kBoundDims; ++j) {
          const float* v = b.basis.ptr<float>(j);
          double acc = 0;
          for (int d = 0; d < ex.cols; ++d) acc += double(e[d]) * v[d];
          o[j] = static_cast<float>(acc);
        }
      }
    });
    impl_->bound = std::move(b);
  });
  return impl_->bound;
}

namespace {

// Splits the points `idx` of `data` into at most k groups; returns the groups' means
// (rows) and members. Deterministic for a given seed.
void split_node(const cv::Mat& data, const std::vector<int>& idx, int k, const VocabularyOptions& o, std::uint64_t seed,
                cv::Mat& means, std::vector<std::vector<int>>& groups) {
  const int n = static_cast<int>(idx.size());
  const int dim = data.cols;
  groups.clear();
  if (n <= k) {  // every point its own word
    means.create(n, dim, CV_32F);
    for (int i = 0; i < n; ++i) {
      data.row(idx[i]).copyTo(means.row(i));
      groups.push_back({idx[i]});
    }
    return;
  }
  cv::RNG rng(seed);
  std::vector<int> sample(idx);
  if (n > o.max_node_samples) {
    for (int i = 0; i < o.max_node_samples; ++i) std::swap(sample[i], sample[i + rng.uniform(0, n - i)]);
    sample.resize(o.max_node_samples);
  }
  cv::Mat pts(static_cast<int>(sample.size()), dim, CV_32F);
  for (int i = 0; i < pts.rows; ++i) data.row(sample[i]).copyTo(pts.row(i));
  cv::Mat labels, centers;
  cv::theRNG() = cv::RNG(seed ^ 0x9e3779b97f4a7c15ull);
  cv::kmeans(pts, k, labels, cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, o.iterations, 1e-6), 1,
             cv::KMEANS_PP_CENTERS, centers);
  // Assign every point (not only the sample) to its nearest centre; means from members.
  std::vector<std::vector<int>> g(k);
  for (int i = 0; i < n; ++i) {
    const float* p = data.ptr<float>(idx[i]);
    int best = 0;
    float bd = std::numeric_limits<float>::max();
    for (int c = 0; c < k; ++c) {
      const float d = cv::hal::normL2Sqr_(p, centers.ptr<float>(c), dim);
      if (d < bd) bd = d, best = c;
    }
    g[best].push_back(idx[i]);
  }
  for (auto& m : g)
    if (!m.empty()) groups.push_back(std::move(m));
  means.create(static_cast<int>(groups.size()), dim, CV_32F);
  for (std::size_t c = 0; c < groups.size(); ++c) {
    std::vector<double> acc(dim, 0.0);
    for (int i : groups[c]) {
      const float* p = data.ptr<float>(i);
      for (int d = 0; d < dim; ++d) acc[d] += p[d];
    }
    float* m = means.ptr<float>(static_cast<int>(c));
    for (int d = 0; d < dim; ++d) m[d] = static_cast<float>(acc[d] / groups[c].size());
  }
}

}  // namespace

Vocabulary Vocabulary::train(const cv::Mat& descriptors, const VocabularyOptions& options, VocabularyStats* stats,
                             const std::function<void(std::size_t, std::size_t)>& progress) {
  const auto t0 = std::chrono::steady_clock::now();
  options.check();
  CHANGEDET_CHECK(descriptors.type() == CV_32F && descriptors.dims == 2,
                  "Vocabulary::train: N x D CV_32F descriptors expected (type " << descriptors.type() << ")");
  CHANGEDET_CHECK(descriptors.rows >= 2, "Vocabulary::train: " << descriptors.rows << " descriptors (at least 2 needed)");
  CHANGEDET_CHECK(descriptors.cols >= 1, "Vocabulary::train: descriptors of dimension 0");
  CHANGEDET_CHECK(cv::checkRange(descriptors), "Vocabulary::train: descriptors hold NaN or Inf");
  const cv::Mat data = descriptors.isContinuous() ? descriptors : descriptors.clone();

  Vocabulary v;
  Impl& im = *v.impl_;
  im.dim = data.cols;
  std::vector<cv::Mat> rows;  // centroid of each node
  im.nodes.push_back({});
  rows.push_back(cv::Mat::zeros(1, im.dim, CV_32F));
  struct Pending {
    int node;
    std::vector<int> idx;
  };
  std::vector<Pending> level(1);
  level[0].node = 0;
  level[0].idx.resize(data.rows);
  std::iota(level[0].idx.begin(), level[0].idx.end(), 0);
  long long leaves = 1;
  int depth = 0;
  while (!level.empty()) {
    std::stable_sort(level.begin(), level.end(), [](const Pending& a, const Pending& b) { return a.idx.size() > b.idx.size(); });
    std::vector<int> to_split;
    for (int i = 0; i < static_cast<int>(level.size()); ++i) {
      const int n = static_cast<int>(level[i].idx.size());
      if (n < 2) continue;
      const int k = std::min(options.branching, n);
      if (leaves + k - 1 > options.words) continue;
      leaves += k - 1;
      to_split.push_back(i);
    }
    if (to_split.empty()) break;
    std::vector<cv::Mat> means(to_split.size());
    std::vector<std::vector<std::vector<int>>> groups(to_split.size());
    // progress: the words made so far (leaves before this level + children of the splits done).
    long long words_done = leaves;
    for (int i : to_split) words_done -= std::min(options.branching, static_cast<int>(level[i].idx.size())) - 1;
    const auto most = static_cast<std::size_t>(std::min<long long>(options.words, data.rows));
    std::mutex mutex;
    std::exception_ptr error;
    std::atomic<bool> failed{false};
    cv::parallel_for_(cv::Range(0, static_cast<int>(to_split.size())), [&](const cv::Range& r) {
      for (int s = r.start; s < r.end && !failed; ++s) {
        try {
          const Pending& p = level[to_split[s]];
          const int k = std::min(options.branching, static_cast<int>(p.idx.size()));
          split_node(data, p.idx, k, options, options.seed * 1000003ull + static_cast<std::uint64_t>(p.node), means[s], groups[s]);
          if (!progress) continue;
          std::lock_guard<std::mutex> lock(mutex);
          words_done += static_cast<long long>(groups[s].size()) - 1;
          progress(static_cast<std::size_t>(std::max<long long>(words_done, 0)), most);
        } catch (...) {
          std::lock_guard<std::mutex> lock(mutex);
          if (!error) error = std::current_exception();
          failed = true;
        }
      }
    });
    if (error) std::rethrow_exception(error);
    std::vector<Pending> next;
    for (std::size_t s = 0; s < to_split.size(); ++s) {
      Pending& p = level[to_split[s]];
      if (groups[s].size() < 2) {  // identical points: cannot split, stays a leaf
        leaves -= std::min(options.branching, static_cast<int>(p.idx.size())) - 1;
        continue;
      }
      leaves -= std::min(options.branching, static_cast<int>(p.idx.size())) - static_cast<int>(groups[s].size());
      im.nodes[p.node].first_child = static_cast<int>(im.nodes.size());
      im.nodes[p.node].num_children = static_cast<int>(groups[s].size());
      for (std::size_t c = 0; c < groups[s].size(); ++c) {
        const int id = static_cast<int>(im.nodes.size());
        im.nodes.push_back({});
        rows.push_back(means[s].row(static_cast<int>(c)).clone());
        next.push_back({id, std::move(groups[s][c])});
      }
    }
    level = std::move(next);
    ++depth;
  }
  im.make_breadth_first(rows);
  cv::Mat all_rows;
  cv::vconcat(rows, all_rows);
  im.finish(all_rows);
  if (stats) {
    stats->descriptors = static_cast<std::size_t>(data.rows);
    stats->words = v.size();
    stats->depth = depth;
    stats->nodes = static_cast<int>(im.nodes.size());
    const auto codes = v.encode(data);
    double err = 0;
    for (int i = 0; i < data.rows; ++i)
      err += std::sqrt(cv::hal::normL2Sqr_(data.ptr<float>(i), im.exemplars.ptr<float>(codes[i]), im.dim));
    stats->mean_quantization_error = err / data.rows;
    stats->ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  }
  if (progress) progress(static_cast<std::size_t>(v.size()), static_cast<std::size_t>(v.size()));
  return v;
}

std::uint32_t Vocabulary::encode(const float* descriptor) const {
  CHANGEDET_CHECK(!empty(), "Vocabulary::encode: the vocabulary is empty");
  return impl_->encode(descriptor);
}

std::vector<std::uint32_t> Vocabulary::encode(const cv::Mat& descriptors) const {
  CHANGEDET_CHECK(!empty(), "Vocabulary::encode: the vocabulary is empty");
  CHANGEDET_CHECK(descriptors.type() == CV_32F && descriptors.dims == 2,
                  "Vocabulary::encode: N x D CV_32F descriptors expected (type " << descriptors.type() << ")");
  CHANGEDET_CHECK(descriptors.cols == dimension(), "Vocabulary::encode: descriptors of dimension " << descriptors.cols
                                                       << ", the vocabulary has " << dimension());
  CHANGEDET_CHECK(cv::checkRange(descriptors), "Vocabulary::encode: descriptors hold NaN or Inf");
  std::vector<std::uint32_t> out(descriptors.rows);
  for (int i = 0; i < descriptors.rows; ++i) out[i] = impl_->encode(descriptors.ptr<float>(i));
  return out;
}

void Vocabulary::nearest_words(const cv::Mat& queries, int k, int checks, std::vector<std::uint32_t>& words,
                               std::vector<float>& distances) const {
  nearest_words(queries, k, checks, words, distances, WordSearch::Flann);
}

void Vocabulary::nearest_words(const cv::Mat& queries, int k, int checks, std::vector<std::uint32_t>& words,
                               std::vector<float>& distances, WordSearch method) const {
  CHANGEDET_CHECK(!empty(), "Vocabulary::nearest_words: the vocabulary is empty");
  CHANGEDET_CHECK(queries.type() == CV_32F && queries.cols == dimension(),
                  "Vocabulary::nearest_words: N x " << dimension() << " CV_32F queries expected, got "
                                                    << queries.rows << " x " << queries.cols);
  CHANGEDET_CHECK(k >= 1, "Vocabulary::nearest_words: k = " << k);
  CHANGEDET_CHECK(checks >= 1, "Vocabulary::nearest_words: checks = " << checks);
  k = std::min(k, size());
  const cv::Mat q = queries.isContinuous() ? queries : queries.clone();
  const std::size_t n = static_cast<std::size_t>(q.rows);
  words.resize(n * k);
  distances.assign(n * k, 0.f);
  if (size() <= kExactNearestWordsBelow) {  // small vocabulary: exact brute force
    std::vector<std::pair<float, std::uint32_t>> all(static_cast<std::size_t>(size()));
    for (std::size_t i = 0; i < n; ++i) {
      const float* p = q.ptr<float>(static_cast<int>(i));
      for (int w = 0; w < size(); ++w)
        all[w] = {cv::hal::normL2Sqr_(p, impl_->exemplars.ptr<float>(w), impl_->dim), static_cast<std::uint32_t>(w)};
      std::partial_sort(all.begin(), all.begin() + k, all.end());
      for (int j = 0; j < k; ++j) {
        words[i * k + j] = all[j].second;
        distances[i * k + j] = std::sqrt(std::max(0.f, all[j].first));
      }
    }
    return;
  }
  if (method == WordSearch::VocabularyTree) {
    // Query rows are independent: split them over the threads (nested calls run inline).
    cv::parallel_for_(cv::Range(0, static_cast<int>(n)), [&](const cv::Range& r) {
      std::vector<std::pair<float, std::int32_t>> best, queue;
      best.reserve(static_cast<std::size_t>(k) + 1);
      for (int i = r.start; i < r.end; ++i) {
        impl_->tree_knn(q.ptr<float>(i), k, checks, best, queue);
        for (int j = 0; j < k; ++j) {
          // best holds k words: the vocabulary has more than kExactNearestWordsBelow >= k.
          words[static_cast<std::size_t>(i) * k + j] = static_cast<std::uint32_t>(best[j].second);
          distances[static_cast<std::size_t>(i) * k + j] = std::sqrt(std::max(0.f, best[j].first));
        }
      }
    });
    return;
  }
  std::call_once(impl_->flann_once, [this] {
    flann::seed_random(12345);  // deterministic trees
    flann::Matrix<float> data(impl_->exemplars.ptr<float>(), static_cast<std::size_t>(impl_->exemplars.rows),
                              static_cast<std::size_t>(impl_->dim));
    impl_->flann = std::make_unique<flann::Index<flann::L2<float>>>(data, flann::KDTreeIndexParams(4));
    impl_->flann->buildIndex();
  });
  std::vector<std::size_t> idx(n * k);
  flann::Matrix<float> qm(const_cast<float*>(q.ptr<float>()), n, static_cast<std::size_t>(impl_->dim));
  flann::Matrix<std::size_t> im(idx.data(), n, static_cast<std::size_t>(k));
  flann::Matrix<float> dm(distances.data(), n, static_cast<std::size_t>(k));
  flann::SearchParams sp(checks);
  sp.cores = 1;
  if (n > 0) impl_->flann->knnSearch(qm, im, dm, static_cast<std::size_t>(k), sp);
  for (std::size_t i = 0; i < n * k; ++i) {
    words[i] = static_cast<std::uint32_t>(idx[i]);
    distances[i] = std::sqrt(std::max(0.f, distances[i]));
  }
}

const char* to_string(VocabularyEncoding e) { return e == VocabularyEncoding::Uint8 ? "uint8" : "float32"; }

VocabularyEncoding vocabulary_encoding_from_string(const std::string& s) {
  if (s == "uint8") return VocabularyEncoding::Uint8;
  if (s == "float32") return VocabularyEncoding::Float32;
  CHANGEDET_CHECK(false, "vocabulary encoding '" << s << "' (uint8 or float32 expected)");
  return VocabularyEncoding::Uint8;
}

std::uint64_t fnv1a64(const void* data, std::size_t size, std::uint64_t h) {
  const auto* p = static_cast<const std::uint8_t*>(data);
  for (std::size_t i = 0; i < size; ++i) {
    h ^= p[i];
    h *= 0x100000001b3ull;
  }
  return h;
}

std::string hash_hex(std::uint64_t hash) {
  static const char* digits = "0123456789abcdef";
  std::string s(16, '0');
  for (int i = 0; i < 16; ++i) s[15 - i] = digits[(hash >> (4 * i)) & 15];
  return s;
}

VocabularyEncoding Vocabulary::encoding() const { return impl_->encoding; }
const VocabularyFileRef& Vocabulary::file() const { return impl_->file; }
void Vocabulary::set_file(VocabularyFileRef ref) { impl_->file = std::move(ref); }

namespace {

constexpr std::uint32_t kLayoutNodes = 1;    // per node i32 first child + i32 children, all centroids float
constexpr std::uint32_t kLayoutFloat = 2;    // breadth-first u16 children, inner then word rows float
constexpr std::uint32_t kLayoutUint8 = 3;    // the same with 8-bit rows, per-row f32 offset and scale
constexpr int kMaxBranching = 65535;

void pad4(ByteWriter& w) {
  while (w.size() % 4 != 0) w.put_u8(0);
}

// 8-bit code of each value of row `src` (D floats): value ≈ offset + scale * code.
void quantize_row(const float* src, int dim, std::uint8_t* codes, float& offset, float& scale) {
  float lo = src[0], hi = src[0];
  for (int d = 1; d < dim; ++d) lo = std::min(lo, src[d]), hi = std::max(hi, src[d]);
  offset = lo;
  scale = (hi - lo) / 255.f;
  for (int d = 0; d < dim; ++d) {
    const float q = scale > 0 ? (src[d] - lo) / scale : 0.f;
    codes[d] = static_cast<std::uint8_t>(std::min(255.f, std::max(0.f, std::round(q))));
  }
}

}  // namespace

std::vector<std::uint8_t> Vocabulary::to_bytes() const { return to_bytes(VocabularyEncoding::Float32); }

std::vector<std::uint8_t> Vocabulary::to_bytes(VocabularyEncoding encoding) const {
  const Impl& im = *impl_;
  ByteWriter w;
  if (im.layout == kLayoutNodes || !im.breadth_first()) {
    // A tree read from layout 1: word numbers follow its node order, so it keeps layout 1.
    CHANGEDET_CHECK(encoding == VocabularyEncoding::Float32,
                    "Vocabulary::to_bytes: an 8-bit encoding needs a vocabulary trained (or read from a layout 2/3 "
                    "file) by this version; re-train it with `changedet vocab train`");
    w.put_u32(kLayoutNodes);
    w.put_i32(im.dim);
    w.put_u64(im.nodes.size());
    for (const auto& n : im.nodes) {
      w.put_i32(n.first_child);
      w.put_i32(n.num_children);
    }
    cv::Mat rows(static_cast<int>(im.nodes.size()), im.dim, CV_32F);
    for (std::size_t i = 0; i < im.nodes.size(); ++i)
      std::memcpy(rows.ptr<float>(static_cast<int>(i)), im.vec(i), sizeof(float) * im.dim);
    w.put_mat(rows);
    return w.take();
  }
  w.put_u32(encoding == VocabularyEncoding::Uint8 ? kLayoutUint8 : kLayoutFloat);
  w.put_i32(im.dim);
  w.put_u64(im.nodes.size());
  for (const auto& n : im.nodes) {
    CHANGEDET_CHECK(n.num_children <= kMaxBranching, "Vocabulary::to_bytes: a node has " << n.num_children << " children");
    w.put(static_cast<std::uint16_t>(n.num_children));
  }
  pad4(w);
  const cv::Mat* parts[2] = {&im.inner, &im.exemplars};
  if (encoding == VocabularyEncoding::Float32) {
    for (const cv::Mat* m : parts)
      for (int r = 0; r < m->rows; ++r)
        for (int d = 0; d < im.dim; ++d) w.put_f32(m->ptr<float>(r)[d]);
    return w.take();
  }
  std::vector<std::uint8_t> codes(static_cast<std::size_t>(im.dim));
  std::vector<std::uint8_t> all_codes;
  all_codes.reserve(im.nodes.size() * static_cast<std::size_t>(im.dim));
  for (const cv::Mat* m : parts)
    for (int r = 0; r < m->rows; ++r) {
      float offset = 0, scale = 0;
      quantize_row(m->ptr<float>(r), im.dim, codes.data(), offset, scale);
      w.put_f32(offset);
      w.put_f32(scale);
      all_codes.insert(all_codes.end(), codes.begin(), codes.end());
    }
  w.put_bytes(all_codes.data(), all_codes.size());
  return w.take();
}

Vocabulary Vocabulary::from_bytes(const std::uint8_t* data, std::size_t size, const std::string& context,
                                  std::shared_ptr<const void> backing) {
  ByteReader r(data, size, context);
  const std::uint32_t version = r.get_u32();
  CHANGEDET_IO_CHECK(version >= kLayoutNodes && version <= kLayoutUint8,
                     context << ": vocabulary layout version " << version << " (1, 2 or 3 expected; a newer changedet "
                             << "wrote it, or the section is corrupt)");
  Vocabulary v;
  Impl& im = *v.impl_;
  im.layout = version;
  im.dim = r.get_i32();
  CHANGEDET_IO_CHECK(im.dim >= 1 && im.dim <= 65536, context << ": descriptor dimension " << im.dim);
  if (version == kLayoutNodes) {
    const std::size_t n = r.get_count(8, "nodes");
    CHANGEDET_IO_CHECK(n >= 1, context << ": no nodes");
    im.nodes.resize(n);
    std::size_t leaves = 0;
    for (std::size_t i = 0; i < n; ++i) {
      auto& nd = im.nodes[i];
      nd.first_child = r.get_i32();
      nd.num_children = r.get_i32();
      if (nd.num_children == 0) {
        ++leaves;
        continue;
      }
      // Children follow their parent (breadth-first), so the tree has no cycles.
      CHANGEDET_IO_CHECK(nd.num_children > 0 && nd.first_child > static_cast<std::int64_t>(i) &&
                             static_cast<std::int64_t>(nd.first_child) + nd.num_children <= static_cast<std::int64_t>(n),
                         context << ": node " << i << " has bad children " << nd.first_child << " + " << nd.num_children);
    }
    CHANGEDET_IO_CHECK(leaves <= static_cast<std::size_t>(kMaxWords), context << ": " << leaves << " words exceed 2^20");
    const cv::Mat centroids = r.get_mat();
    CHANGEDET_IO_CHECK(centroids.type() == CV_32F && centroids.rows == static_cast<int>(n) && centroids.cols == im.dim,
                       context << ": centroid matrix " << centroids.rows << " x " << centroids.cols << " does not match "
                               << n << " nodes of dimension " << im.dim);
    CHANGEDET_IO_CHECK(cv::checkRange(centroids), context << ": centroids hold NaN or Inf");
    r.expect_end();
    im.finish(centroids);
    return v;
  }
  const std::size_t n = r.get_count(2, "nodes");
  CHANGEDET_IO_CHECK(n >= 1, context << ": no nodes");
  im.nodes.resize(n);
  std::uint64_t next = 1;
  for (std::size_t i = 0; i < n; ++i) {
    auto& nd = im.nodes[i];
    nd.num_children = r.get<std::uint16_t>();
    if (nd.num_children == 0) continue;
    // Breadth-first: the children of node i are the next ones after those of nodes < i.
    CHANGEDET_IO_CHECK(next > i && next + static_cast<std::uint64_t>(nd.num_children) <= n,
                       context << ": node " << i << " has " << nd.num_children << " children beyond the " << n << " nodes");
    nd.first_child = static_cast<std::int32_t>(next);
    next += static_cast<std::uint64_t>(nd.num_children);
  }
  CHANGEDET_IO_CHECK(next == n, context << ": the tree's children reach " << next << " of " << n << " nodes");
  int words = 0, inner_rows = 0;
  im.number(words, inner_rows);
  CHANGEDET_IO_CHECK(words <= kMaxWords, context << ": " << words << " words exceed 2^20");
  while (r.position() % 4 != 0) r.get_u8();
  const std::size_t dim = static_cast<std::size_t>(im.dim);
  if (version == kLayoutFloat) {
    im.encoding = VocabularyEncoding::Float32;
    CHANGEDET_IO_CHECK(r.remaining() == n * dim * 4, context << ": " << r.remaining() << " bytes of centroids, "
                                                             << n * dim * 4 << " expected for " << n << " nodes of "
                                                             << im.dim << " floats");
    const std::uint8_t* p = r.get_span(n * dim * 4);
    const bool in_place = backing && ByteWriter::host_is_little_endian() &&
                          reinterpret_cast<std::uintptr_t>(p) % alignof(float) == 0;
    auto* fp = reinterpret_cast<float*>(const_cast<std::uint8_t*>(p));
    cv::Mat in_rows(inner_rows, im.dim, CV_32F), word_rows(words, im.dim, CV_32F);
    if (in_place) {
      in_rows = cv::Mat(inner_rows, im.dim, CV_32F, fp);
      word_rows = cv::Mat(words, im.dim, CV_32F, fp + static_cast<std::size_t>(inner_rows) * dim);
      im.backing = std::move(backing);
    } else {
      ByteReader rr(p, n * dim * 4, context);
      for (cv::Mat* m : {&in_rows, &word_rows})
        for (int i = 0; i < m->rows; ++i)
          for (std::size_t d = 0; d < dim; ++d) m->ptr<float>(i)[d] = rr.get_f32();
    }
    CHANGEDET_IO_CHECK(cv::checkRange(in_rows) && cv::checkRange(word_rows), context << ": centroids hold NaN or Inf");
    im.inner = in_rows;
    im.exemplars = word_rows;
    return v;
  }
  im.encoding = VocabularyEncoding::Uint8;
  CHANGEDET_IO_CHECK(r.remaining() == n * (8 + dim), context << ": " << r.remaining() << " bytes of 8-bit centroids, "
                                                              << n * (8 + dim) << " expected for " << n << " nodes of "
                                                              << im.dim << " dimensions");
  std::vector<float> offset(n), scale(n);
  for (std::size_t i = 0; i < n; ++i) {
    offset[i] = r.get_f32();
    scale[i] = r.get_f32();
    CHANGEDET_IO_CHECK(std::isfinite(offset[i]) && std::isfinite(scale[i]) && scale[i] >= 0 &&
                           std::isfinite(offset[i] + 255.f * scale[i]),
                       context << ": row " << i << " has offset " << offset[i] << " and scale " << scale[i]);
  }
  const std::uint8_t* codes = r.get_span(n * dim);
  im.inner.create(inner_rows, im.dim, CV_32F);
  im.exemplars.create(words, im.dim, CV_32F);
  cv::parallel_for_(cv::Range(0, static_cast<int>(n)), [&](const cv::Range& range) {
    for (int i = range.start; i < range.end; ++i) {
      const bool inner = i < inner_rows;
      float* out = inner ? im.inner.ptr<float>(i) : im.exemplars.ptr<float>(i - inner_rows);
      const std::uint8_t* c = codes + static_cast<std::size_t>(i) * dim;
      for (std::size_t d = 0; d < dim; ++d) out[d] = offset[i] + scale[i] * static_cast<float>(c[d]);
    }
  });
  return v;
}

void Vocabulary::save(MapFileWriter& map) const {
  CHANGEDET_CHECK(!empty(), "Vocabulary::save: the vocabulary is empty");
  map.add_section("bolcf.vocabulary", to_bytes());
}

Vocabulary Vocabulary::load(const MapFileReader& map) {
  CHANGEDET_IO_CHECK(map.has_section("bolcf.vocabulary"), map.path() << ": no section 'bolcf.vocabulary'");
  const auto view = map.view("bolcf.vocabulary");
  return from_bytes(view.data, view.size, map.path() + ": section 'bolcf.vocabulary'");
}

void Vocabulary::save_file(const std::string& path) const {
  MapFileWriter w;
  save(w);
  w.write(path);
}

Vocabulary Vocabulary::load_file(const std::string& path) {
  MapFileReader r(path);
  return load(r);
}

}  // namespace changedet
