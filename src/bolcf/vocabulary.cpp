// Hierarchical k-means vocabulary (vocabulary tree) with up to 2^20 leaves = words.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <exception>
#include <limits>
#include <mutex>
#include <numeric>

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
    std::int32_t word = -1;
  };
  int dim = 0;
  std::vector<Node> nodes;
  cv::Mat centroids;  // nodes x D (root row unused: zeros)
  cv::Mat exemplars;  // words x D
  mutable std::once_flag flann_once;
  mutable std::unique_ptr<flann::Index<flann::L2<float>>> flann;
  mutable std::once_flag bound_once;
  mutable BoundProjection bound;

  void finish() {
    int words = 0;
    for (auto& n : nodes)
      if (n.num_children == 0) n.word = words++;
    exemplars.create(words, dim, CV_32F);
    for (std::size_t i = 0; i < nodes.size(); ++i)
      if (nodes[i].word >= 0) centroids.row(static_cast<int>(i)).copyTo(exemplars.row(nodes[i].word));
  }
  std::uint32_t encode(const float* d) const {
    std::size_t node = 0;
    while (nodes[node].num_children > 0) {
      const int c0 = nodes[node].first_child;
      int best = c0;
      float bd = std::numeric_limits<float>::max();
      for (int c = c0; c < c0 + nodes[node].num_children; ++c) {
        const float dd = cv::hal::normL2Sqr_(d, centroids.ptr<float>(c), dim);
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
      add_word(cv::hal::normL2Sqr_(q, centroids.ptr<float>(0), dim), nodes[0].word);
    }
    std::int32_t node = 0;
    for (;;) {
      while (node >= 0 && nodes[node].num_children > 0) {
        const Node& n = nodes[node];
        std::int32_t next = -1;
        float next_d = std::numeric_limits<float>::max();
        for (std::int32_t c = n.first_child; c < n.first_child + n.num_children; ++c) {
          const float d = cv::hal::normL2Sqr_(q, centroids.ptr<float>(c), dim);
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
  cv::vconcat(rows, im.centroids);
  im.finish();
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

std::vector<std::uint8_t> Vocabulary::to_bytes() const {
  ByteWriter w;
  w.put_u32(1);  // layout version
  w.put_i32(impl_->dim);
  w.put_u64(impl_->nodes.size());
  for (const auto& n : impl_->nodes) {
    w.put_i32(n.first_child);
    w.put_i32(n.num_children);
  }
  w.put_mat(impl_->centroids);
  return w.take();
}

Vocabulary Vocabulary::from_bytes(const std::uint8_t* data, std::size_t size, const std::string& context) {
  ByteReader r(data, size, context);
  const std::uint32_t version = r.get_u32();
  CHANGEDET_IO_CHECK(version == 1, context << ": vocabulary layout version " << version << " (1 expected)");
  Vocabulary v;
  Impl& im = *v.impl_;
  im.dim = r.get_i32();
  CHANGEDET_IO_CHECK(im.dim >= 1 && im.dim <= 65536, context << ": descriptor dimension " << im.dim);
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
  im.centroids = r.get_mat();
  CHANGEDET_IO_CHECK(im.centroids.type() == CV_32F && im.centroids.rows == static_cast<int>(n) && im.centroids.cols == im.dim,
                     context << ": centroid matrix " << im.centroids.rows << " x " << im.centroids.cols << " does not match "
                             << n << " nodes of dimension " << im.dim);
  CHANGEDET_IO_CHECK(cv::checkRange(im.centroids), context << ": centroids hold NaN or Inf");
  r.expect_end();
  im.finish();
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
