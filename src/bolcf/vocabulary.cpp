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
#include "pq.hpp"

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
  // The tree: node 0 the root, a node's children consecutive nodes after it; words (leaves)
  // and inner nodes are each numbered in node order (word w = row w of the exemplars, inner
  // node r = row r of the inner centroids). Only inner nodes are stored (16 bytes each) and
  // one bit per node, so the tree costs little beside the rows even at 2^20 words.
  struct Inner {
    std::int32_t first_child = 0;  // node number of its first child
    std::int32_t children = 0;
    std::int32_t first_word = 0;   // the word of the first leaf among its children (leaves before first_child)
    std::int32_t first_inner = 0;  // the inner row of the first inner node among them
  };
  int dim = 0;
  std::size_t node_count = 0;
  int words = 0;
  std::vector<Inner> tree;              // inner nodes in node order (tree[0] = the root, unless it is the only word)
  std::vector<std::uint64_t> leaf_bits;  // one bit per node: a word
  bool breadth_first = true;            // first children are the running sum (layouts 2-4)
  // Float rows (trained, float32, uint8): inner nodes x D and words x D, in node order.
  cv::Mat inner;
  cv::Mat exemplars;
  // Product-quantized rows (pq16, pq32): pq sub-vectors, one byte each per row.
  int pq = 0;                    // 0: float rows
  std::vector<int> pq_offset;    // pq + 1 sub-space boundaries
  std::vector<float> codebook;   // D x 256, dimension-major (pq.hpp)
  const std::uint8_t* inner_codes = nullptr;  // inner rows x pq
  const std::uint8_t* word_codes = nullptr;   // words x pq
  std::vector<std::uint8_t> codes_owned;      // the codes when not used in place
  // Keeps the memory-mapped file alive when rows or codes view it.
  std::shared_ptr<const void> backing;
  VocabularyEncoding encoding = VocabularyEncoding::Float32;
  std::uint32_t layout = 0;  // the layout it was read from (0: trained)
  VocabularyFileRef file;  // hash 0: not opened from a vocabulary file
  mutable std::once_flag flann_once;
  mutable std::unique_ptr<flann::Index<flann::L2<float>>> flann;
  mutable std::once_flag bound_once;
  mutable BoundProjection bound;
  mutable std::once_flag decode_once;
  mutable cv::Mat decoded;  // pq: the words decoded to floats, on the first exemplars() call

  bool is_leaf(std::size_t n) const { return (leaf_bits[n >> 6] >> (n & 63)) & 1u; }

  // Sets the tree from each node's children count and (for inner nodes, called once each in
  // node order) first child. The caller has checked that children lie after their parent
  // and inside the nodes.
  template <class Children, class FirstChild>
  void set_tree(std::size_t n, Children children, FirstChild first_child) {
    node_count = n;
    leaf_bits.assign((n + 63) / 64, 0);
    tree.clear();
    words = 0;
    bool sorted = true;
    for (std::size_t i = 0; i < n; ++i) {
      const std::int32_t c = children(i);
      if (c == 0) {
        leaf_bits[i >> 6] |= 1ull << (i & 63);
        ++words;
        continue;
      }
      Inner t;
      t.first_child = first_child(i);
      t.children = c;
      if (!tree.empty() && t.first_child < tree.back().first_child) sorted = false;
      tree.push_back(t);
    }
    // first_word / first_inner: the leaves and inner nodes before first_child.
    if (sorted) {
      std::size_t r = 0;
      std::int32_t leaves = 0;
      for (std::size_t i = 0; i <= n && r < tree.size(); ++i) {
        for (; r < tree.size() && static_cast<std::size_t>(tree[r].first_child) == i; ++r) {
          tree[r].first_word = leaves;
          tree[r].first_inner = static_cast<std::int32_t>(i) - leaves;
        }
        if (i < n && is_leaf(i)) ++leaves;
      }
    } else {  // layout 1 trees need not be breadth-first
      std::vector<std::int32_t> before(n + 1, 0);
      for (std::size_t i = 0; i < n; ++i) before[i + 1] = before[i] + (is_leaf(i) ? 1 : 0);
      for (auto& t : tree) {
        t.first_word = before[t.first_child];
        t.first_inner = t.first_child - t.first_word;
      }
    }
    std::int64_t next = 1;
    breadth_first = true;
    for (const auto& t : tree) {
      if (t.first_child != next) breadth_first = false;
      next += t.children;
    }
    breadth_first = breadth_first && next == static_cast<std::int64_t>(n);
  }

  // Squared distance of query q to inner row r / word w; `t` is q's ADC table (pq only).
  float inner_sqr(const float* q, const float* t, int r) const {
    return pq ? pq::adc_sqr(t, inner_codes + static_cast<std::size_t>(r) * pq, pq)
              : cv::hal::normL2Sqr_(q, inner.ptr<float>(r), dim);
  }
  float word_sqr(const float* q, const float* t, int w) const {
    return pq ? pq::adc_sqr(t, word_codes + static_cast<std::size_t>(w) * pq, pq)
              : cv::hal::normL2Sqr_(q, exemplars.ptr<float>(w), dim);
  }
  // q's ADC table in buf (pq), else nullptr.
  const float* table_of(const float* q, std::vector<float>& buf) const {
    if (!pq) return nullptr;
    buf.resize(static_cast<std::size_t>(pq) * pq::kCentroids);
    pq::adc_table(q, dim, pq, codebook.data(), pq_offset.data(), buf.data());
    return buf.data();
  }
  const cv::Mat& word_rows() const {
    if (!pq) return exemplars;
    std::call_once(decode_once, [this] {
      cv::Mat m(words, dim, CV_32F);
      cv::parallel_for_(cv::Range(0, words), [&](const cv::Range& r) {
        for (int w = r.start; w < r.end; ++w)
          pq::decode(word_codes + static_cast<std::size_t>(w) * pq, dim, pq, codebook.data(), pq_offset.data(), m.ptr<float>(w));
      });
      decoded = m;
    });
    return decoded;
  }
  // Every row as floats: views of the rows, or (pq) decoded copies.
  void float_rows(cv::Mat& in, cv::Mat& wr) const {
    if (!pq) {
      in = inner;
      wr = exemplars;
      return;
    }
    in.create(static_cast<int>(tree.size()), dim, CV_32F);
    for (int r = 0; r < in.rows; ++r)
      pq::decode(inner_codes + static_cast<std::size_t>(r) * pq, dim, pq, codebook.data(), pq_offset.data(), in.ptr<float>(r));
    wr = word_rows().clone();
  }

  std::uint32_t encode(const float* d) const {
    if (tree.empty()) return 0;  // a one-word vocabulary
    thread_local std::vector<float> buf;
    const float* t = table_of(d, buf);
    std::int32_t r = 0;
    for (;;) {
      const Inner& n = tree[r];
      std::int32_t best = -1, w = n.first_word, in = n.first_inner;
      bool best_leaf = false;
      float bd = std::numeric_limits<float>::max();
      for (std::int32_t c = n.first_child; c < n.first_child + n.children; ++c) {
        const bool leaf = is_leaf(static_cast<std::size_t>(c));
        const float dd = leaf ? word_sqr(d, t, w) : inner_sqr(d, t, in);
        if (best < 0 || dd < bd) bd = dd, best = leaf ? w : in, best_leaf = leaf;
        ++(leaf ? w : in);
      }
      if (best_leaf) return static_cast<std::uint32_t>(best);
      r = best;
    }
  }

  // Best-bin-first search of the k nearest words of `q` (ADC table `t` for pq) in the
  // vocabulary tree: descend to the nearest child at every level, queueing the other inner
  // children by the distance to their centroid; resume from the nearest queued node until
  // `checks` words were examined (and at least k). Sibling centroids (and leaf exemplars)
  // are consecutive rows, so every step reads contiguous memory. Output: k words with
  // squared distances, ascending.
  void tree_knn(const float* q, const float* t, int k, int checks, std::vector<std::pair<float, std::int32_t>>& best,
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
    if (tree.empty()) {  // a one-word vocabulary
      add_word(word_sqr(q, t, 0), 0);
      return;
    }
    std::int32_t node = 0;  // an inner row
    for (;;) {
      while (node >= 0) {
        const Inner& n = tree[node];
        std::int32_t next = -1, w = n.first_word, in = n.first_inner;
        float next_d = std::numeric_limits<float>::max();
        for (std::int32_t c = n.first_child; c < n.first_child + n.children; ++c) {
          if (is_leaf(static_cast<std::size_t>(c))) {
            add_word(word_sqr(q, t, w), w);
            ++w;
            continue;
          }
          const float d = inner_sqr(q, t, in);
          if (next < 0 || d < next_d) {
            if (next >= 0) {
              queue.emplace_back(next_d, next);
              std::push_heap(queue.begin(), queue.end(), farther);  // min-heap: the nearest on top
            }
            next = in;
            next_d = d;
          } else {
            queue.emplace_back(d, in);
            std::push_heap(queue.begin(), queue.end(), farther);
          }
          ++in;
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

namespace {

// A node of the tree being trained: its children are nodes first_child .. + num_children - 1.
struct TrainNode {
  std::int32_t first_child = -1;
  std::int32_t num_children = 0;
};

// Renumbers the nodes breadth-first (children keep their order); `rows` follows.
void make_breadth_first(std::vector<TrainNode>& nodes, std::vector<cv::Mat>& rows) {
  std::vector<std::int32_t> order{0};
  order.reserve(nodes.size());
  for (std::size_t k = 0; k < order.size(); ++k) {
    const TrainNode& n = nodes[order[k]];
    for (std::int32_t c = n.first_child; c < n.first_child + n.num_children; ++c) order.push_back(c);
  }
  std::vector<TrainNode> nn(order.size());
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

}  // namespace

Vocabulary::Vocabulary() : impl_(std::make_unique<Impl>()) {}
Vocabulary::~Vocabulary() = default;
Vocabulary::Vocabulary(Vocabulary&&) noexcept = default;
Vocabulary& Vocabulary::operator=(Vocabulary&&) noexcept = default;

int Vocabulary::size() const { return impl_->words; }
int Vocabulary::dimension() const { return impl_->dim; }
const cv::Mat& Vocabulary::exemplars() const { return impl_->word_rows(); }

int Vocabulary::pq_subvectors() const { return impl_->pq; }

const std::uint8_t* Vocabulary::pq_codes(std::uint32_t w) const {
  CHANGEDET_CHECK(impl_->pq > 0, "Vocabulary::pq_codes: a " << to_string(impl_->encoding) << " vocabulary has no codes");
  CHANGEDET_CHECK(w < static_cast<std::uint32_t>(size()), "Vocabulary::pq_codes: word " << w << " of " << size());
  return impl_->word_codes + static_cast<std::size_t>(w) * impl_->pq;
}

cv::Mat Vocabulary::pq_tables(const cv::Mat& queries) const {
  const Impl& im = *impl_;
  CHANGEDET_CHECK(im.pq > 0, "Vocabulary::pq_tables: a " << to_string(im.encoding) << " vocabulary has no codebooks");
  CHANGEDET_CHECK(queries.type() == CV_32F && queries.dims == 2 && queries.cols == im.dim,
                  "Vocabulary::pq_tables: N x " << im.dim << " CV_32F queries expected, got " << queries.rows << " x "
                                                << queries.cols);
  cv::Mat t(queries.rows, im.pq * pq::kCentroids, CV_32F);
  for (int i = 0; i < queries.rows; ++i)
    pq::adc_table(queries.ptr<float>(i), im.dim, im.pq, im.codebook.data(), im.pq_offset.data(), t.ptr<float>(i));
  return t;
}

float Vocabulary::pq_distance_sqr(const float* table, std::uint32_t w) const {
  return pq::adc_sqr(table, pq_codes(w), impl_->pq);
}

const Vocabulary::BoundProjection& Vocabulary::bound_projection() const {
  std::call_once(impl_->bound_once, [this] {
    if (impl_->pq) return;  // ADC distances are cheap already (and projecting would decode every word)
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
  std::vector<TrainNode> nodes(1);
  std::vector<cv::Mat> rows;  // centroid of each node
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
      nodes[p.node].first_child = static_cast<int>(nodes.size());
      nodes[p.node].num_children = static_cast<int>(groups[s].size());
      for (std::size_t c = 0; c < groups[s].size(); ++c) {
        const int id = static_cast<int>(nodes.size());
        nodes.push_back({});
        rows.push_back(means[s].row(static_cast<int>(c)).clone());
        next.push_back({id, std::move(groups[s][c])});
      }
    }
    level = std::move(next);
    ++depth;
  }
  make_breadth_first(nodes, rows);
  im.set_tree(nodes.size(), [&](std::size_t i) { return nodes[i].num_children; },
              [&](std::size_t i) { return nodes[i].first_child; });
  im.inner.create(static_cast<int>(im.tree.size()), im.dim, CV_32F);
  im.exemplars.create(im.words, im.dim, CV_32F);
  for (std::size_t i = 0, w = 0, r = 0; i < nodes.size(); ++i) {
    if (im.is_leaf(i)) rows[i].copyTo(im.exemplars.row(static_cast<int>(w++)));
    else rows[i].copyTo(im.inner.row(static_cast<int>(r++)));
  }
  const std::size_t node_count = nodes.size();
  std::vector<TrainNode>().swap(nodes);
  std::vector<cv::Mat>().swap(rows);
  if (stats) {
    stats->descriptors = static_cast<std::size_t>(data.rows);
    stats->words = v.size();
    stats->depth = depth;
    stats->nodes = static_cast<int>(node_count);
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
    std::vector<float> buf;
    for (std::size_t i = 0; i < n; ++i) {
      const float* p = q.ptr<float>(static_cast<int>(i));
      const float* t = impl_->table_of(p, buf);
      for (int w = 0; w < size(); ++w) all[w] = {impl_->word_sqr(p, t, w), static_cast<std::uint32_t>(w)};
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
      std::vector<float> buf;
      best.reserve(static_cast<std::size_t>(k) + 1);
      for (int i = r.start; i < r.end; ++i) {
        const float* p = q.ptr<float>(i);
        impl_->tree_knn(p, impl_->table_of(p, buf), k, checks, best, queue);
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
    const cv::Mat& ex = impl_->word_rows();  // pq: decoded (W x D floats)
    flann::Matrix<float> data(const_cast<float*>(ex.ptr<float>()), static_cast<std::size_t>(ex.rows),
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
  if (!impl_->pq) return;
  // pq: the words' ADC distances (what the index's exact distances use), re-sorted.
  std::vector<float> buf;
  std::vector<std::pair<float, std::uint32_t>> row(static_cast<std::size_t>(k));
  for (std::size_t i = 0; i < n; ++i) {
    const float* p = q.ptr<float>(static_cast<int>(i));
    const float* t = impl_->table_of(p, buf);
    for (int j = 0; j < k; ++j) {
      const std::uint32_t w = words[i * k + j];
      row[j] = {w < static_cast<std::uint32_t>(size()) ? impl_->word_sqr(p, t, static_cast<int>(w))
                                                       : std::numeric_limits<float>::infinity(), w};
    }
    std::sort(row.begin(), row.end());
    for (int j = 0; j < k; ++j) {
      words[i * k + j] = row[j].second;
      distances[i * k + j] = std::sqrt(std::max(0.f, row[j].first));
    }
  }
}

const char* to_string(VocabularyEncoding e) {
  switch (e) {
    case VocabularyEncoding::Float32: return "float32";
    case VocabularyEncoding::Uint8: return "uint8";
    case VocabularyEncoding::Pq16: return "pq16";
    case VocabularyEncoding::Pq32: return "pq32";
  }
  return "unknown";
}

VocabularyEncoding vocabulary_encoding_from_string(const std::string& s) {
  for (VocabularyEncoding e : {VocabularyEncoding::Uint8, VocabularyEncoding::Float32, VocabularyEncoding::Pq16,
                               VocabularyEncoding::Pq32})
    if (s == to_string(e)) return e;
  CHANGEDET_CHECK(false, "vocabulary encoding '" << s << "' (uint8, float32, pq16 or pq32 expected)");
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

// Sub-vectors of a product-quantized encoding (0: float rows).
int pq_subvectors_of(VocabularyEncoding e) {
  return e == VocabularyEncoding::Pq16 ? 16 : e == VocabularyEncoding::Pq32 ? 32 : 0;
}

constexpr std::uint32_t kLayoutNodes = 1;    // per node i32 first child + i32 children, all centroids float
constexpr std::uint32_t kLayoutFloat = 2;    // breadth-first u16 children, inner then word rows float
constexpr std::uint32_t kLayoutUint8 = 3;    // the same with 8-bit rows, per-row f32 offset and scale
constexpr std::uint32_t kLayoutPq = 4;       // the same with product-quantized rows: codebook + M codes a row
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
  const int m = pq_subvectors_of(encoding);
  CHANGEDET_CHECK(encoding == VocabularyEncoding::Float32 || encoding == VocabularyEncoding::Uint8 || m > 0,
                  "Vocabulary::to_bytes: unknown encoding " << static_cast<int>(encoding));
  // The rows as floats, unless the codes are written as they are (same product quantizer).
  const bool same_codes = im.pq > 0 && im.pq == m;
  cv::Mat in_rows, word_rows;
  if (!same_codes) im.float_rows(in_rows, word_rows);
  ByteWriter w;
  if (im.layout == kLayoutNodes || !im.breadth_first) {
    // A tree read from layout 1: word numbers follow its node order, so it keeps layout 1.
    CHANGEDET_CHECK(encoding == VocabularyEncoding::Float32,
                    "Vocabulary::to_bytes: an 8-bit or product-quantized encoding needs a vocabulary trained (or read "
                    "from a layout 2-4 file) by this version; re-train it with `changedet vocab train`");
    w.put_u32(kLayoutNodes);
    w.put_i32(im.dim);
    w.put_u64(im.node_count);
    cv::Mat rows(static_cast<int>(im.node_count), im.dim, CV_32F);
    for (std::size_t i = 0, r = 0, wd = 0; i < im.node_count; ++i) {
      if (im.is_leaf(i)) {
        w.put_i32(-1);
        w.put_i32(0);
        word_rows.row(static_cast<int>(wd++)).copyTo(rows.row(static_cast<int>(i)));
      } else {
        w.put_i32(im.tree[r].first_child);
        w.put_i32(im.tree[r].children);
        in_rows.row(static_cast<int>(r++)).copyTo(rows.row(static_cast<int>(i)));
      }
    }
    w.put_mat(rows);
    return w.take();
  }
  CHANGEDET_CHECK(m == 0 || im.dim >= m, "Vocabulary::to_bytes: " << to_string(encoding) << " needs descriptors of at least "
                                                                 << m << " dimensions (these have " << im.dim << ")");
  w.put_u32(encoding == VocabularyEncoding::Uint8 ? kLayoutUint8 : m > 0 ? kLayoutPq : kLayoutFloat);
  w.put_i32(im.dim);
  w.put_u64(im.node_count);
  for (std::size_t i = 0, r = 0; i < im.node_count; ++i) {
    const std::int32_t c = im.is_leaf(i) ? 0 : im.tree[r++].children;
    CHANGEDET_CHECK(c <= kMaxBranching, "Vocabulary::to_bytes: a node has " << c << " children");
    w.put(static_cast<std::uint16_t>(c));
  }
  pad4(w);
  const cv::Mat* parts[2] = {&in_rows, &word_rows};
  if (encoding == VocabularyEncoding::Float32) {
    for (const cv::Mat* p : parts)
      for (int r = 0; r < p->rows; ++r)
        for (int d = 0; d < im.dim; ++d) w.put_f32(p->ptr<float>(r)[d]);
    return w.take();
  }
  if (m > 0) {
    const std::size_t inner_rows = im.tree.size(), rows = inner_rows + static_cast<std::size_t>(im.words);
    std::vector<float> trained_codebook;
    std::vector<std::uint8_t> codes;
    const float* codebook = im.codebook.data();
    if (!same_codes) {
      pq::train([&](std::size_t i) {
                  return i < inner_rows ? in_rows.ptr<float>(static_cast<int>(i))
                                        : word_rows.ptr<float>(static_cast<int>(i - inner_rows));
                },
                rows, im.dim, m, trained_codebook, codes);
      codebook = trained_codebook.data();
    }
    w.put(static_cast<std::uint16_t>(m));
    w.put(static_cast<std::uint16_t>(pq::kCentroids));
    for (std::size_t i = 0; i < static_cast<std::size_t>(im.dim) * pq::kCentroids; ++i) w.put_f32(codebook[i]);
    if (same_codes) {
      w.put_bytes(im.inner_codes, inner_rows * m);
      w.put_bytes(im.word_codes, static_cast<std::size_t>(im.words) * m);
    } else {
      w.put_bytes(codes.data(), codes.size());
    }
    return w.take();
  }
  std::vector<std::uint8_t> codes(static_cast<std::size_t>(im.dim));
  std::vector<std::uint8_t> all_codes;
  all_codes.reserve(im.node_count * static_cast<std::size_t>(im.dim));
  for (const cv::Mat* p : parts)
    for (int r = 0; r < p->rows; ++r) {
      float offset = 0, scale = 0;
      quantize_row(p->ptr<float>(r), im.dim, codes.data(), offset, scale);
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
  CHANGEDET_IO_CHECK(version >= kLayoutNodes && version <= kLayoutPq,
                     context << ": vocabulary layout version " << version << " (1 to 4 expected; a newer changedet "
                             << "wrote it, or the section is corrupt)");
  Vocabulary v;
  Impl& im = *v.impl_;
  im.layout = version;
  im.dim = r.get_i32();
  CHANGEDET_IO_CHECK(im.dim >= 1 && im.dim <= 65536, context << ": descriptor dimension " << im.dim);
  if (version == kLayoutNodes) {
    const std::size_t n = r.get_count(8, "nodes");
    CHANGEDET_IO_CHECK(n >= 1, context << ": no nodes");
    std::vector<std::int32_t> first(n), count(n);
    std::size_t leaves = 0;
    for (std::size_t i = 0; i < n; ++i) {
      first[i] = r.get_i32();
      count[i] = r.get_i32();
      if (count[i] == 0) {
        // changedet wrote -1 there; anything else would not be written back as it was read.
        CHANGEDET_IO_CHECK(first[i] == -1, context << ": node " << i << " is a word but names a first child " << first[i]);
        ++leaves;
        continue;
      }
      // Children follow their parent (breadth-first), so the tree has no cycles.
      CHANGEDET_IO_CHECK(count[i] > 0 && first[i] > static_cast<std::int64_t>(i) &&
                             static_cast<std::int64_t>(first[i]) + count[i] <= static_cast<std::int64_t>(n),
                         context << ": node " << i << " has bad children " << first[i] << " + " << count[i]);
    }
    CHANGEDET_IO_CHECK(leaves <= static_cast<std::size_t>(kMaxWords), context << ": " << leaves << " words exceed 2^20");
    const cv::Mat centroids = r.get_mat();
    CHANGEDET_IO_CHECK(centroids.type() == CV_32F && centroids.rows == static_cast<int>(n) && centroids.cols == im.dim,
                       context << ": centroid matrix " << centroids.rows << " x " << centroids.cols << " does not match "
                               << n << " nodes of dimension " << im.dim);
    CHANGEDET_IO_CHECK(cv::checkRange(centroids), context << ": centroids hold NaN or Inf");
    r.expect_end();
    im.set_tree(n, [&](std::size_t i) { return count[i]; }, [&](std::size_t i) { return first[i]; });
    im.inner.create(static_cast<int>(im.tree.size()), im.dim, CV_32F);
    im.exemplars.create(im.words, im.dim, CV_32F);
    for (std::size_t i = 0, wd = 0, in = 0; i < n; ++i) {
      if (im.is_leaf(i)) centroids.row(static_cast<int>(i)).copyTo(im.exemplars.row(static_cast<int>(wd++)));
      else centroids.row(static_cast<int>(i)).copyTo(im.inner.row(static_cast<int>(in++)));
    }
    return v;
  }
  const std::size_t n = r.get_count(2, "nodes");
  CHANGEDET_IO_CHECK(n >= 1, context << ": no nodes");
  const std::uint8_t* counts = r.get_span(2 * n);
  const auto count_of = [&](std::size_t i) {
    return static_cast<std::int32_t>(counts[2 * i] | (static_cast<std::uint16_t>(counts[2 * i + 1]) << 8));
  };
  std::uint64_t next = 1;
  std::size_t leaves = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const std::int32_t c = count_of(i);
    if (c == 0) {
      ++leaves;
      continue;
    }
    // Breadth-first: the children of node i are the next ones after those of nodes < i.
    CHANGEDET_IO_CHECK(next > i && next + static_cast<std::uint64_t>(c) <= n,
                       context << ": node " << i << " has " << c << " children beyond the " << n << " nodes");
    next += static_cast<std::uint64_t>(c);
  }
  CHANGEDET_IO_CHECK(next == n, context << ": the tree's children reach " << next << " of " << n << " nodes");
  CHANGEDET_IO_CHECK(leaves <= static_cast<std::size_t>(kMaxWords), context << ": " << leaves << " words exceed 2^20");
  std::int32_t running = 1;
  im.set_tree(n, count_of, [&](std::size_t i) {
    const std::int32_t f = running;
    running += count_of(i);
    return f;
  });
  const int words = im.words, inner_rows = static_cast<int>(im.tree.size());
  // The writer pads with zeros; other padding would not be written back as it was read.
  while (r.position() % 4 != 0)
    CHANGEDET_IO_CHECK(r.get_u8() == 0, context << ": nonzero padding after the tree at byte " << r.position() - 1);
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
  if (version == kLayoutPq) {
    const int m = r.get<std::uint16_t>();
    const int centroids = r.get<std::uint16_t>();
    CHANGEDET_IO_CHECK(m == 16 || m == 32, context << ": product quantization with " << m
                                                   << " sub-vectors a row (16 or 32 expected: pq16, pq32)");
    CHANGEDET_IO_CHECK(centroids == pq::kCentroids, context << ": product quantization with " << centroids
                                                            << " centroids per sub-space (" << pq::kCentroids
                                                            << " expected)");
    CHANGEDET_IO_CHECK(im.dim >= m, context << ": " << m << " sub-vectors of " << im.dim << "-D rows (at most one a dimension)");
    const std::size_t book = dim * pq::kCentroids, code_bytes = n * static_cast<std::size_t>(m);
    CHANGEDET_IO_CHECK(r.remaining() == book * 4 + code_bytes,
                       context << ": " << r.remaining() << " bytes of codebook and codes, " << book * 4 + code_bytes
                               << " expected (" << pq::kCentroids << " centroids x " << im.dim << " floats, then " << n
                               << " nodes x " << m << " one-byte codes)");
    im.encoding = m == 16 ? VocabularyEncoding::Pq16 : VocabularyEncoding::Pq32;
    im.pq = m;
    im.pq_offset = pq::offsets(im.dim, m);
    im.codebook.resize(book);
    for (std::size_t i = 0; i < book; ++i) {
      im.codebook[i] = r.get_f32();
      CHANGEDET_IO_CHECK(std::isfinite(im.codebook[i]),
                         context << ": codebook value " << i << " (dimension " << i / pq::kCentroids << ", centroid "
                                 << i % pq::kCentroids << ") is " << im.codebook[i]);
    }
    const std::uint8_t* codes = r.get_span(code_bytes);
    if (backing) {  // used in place: the mapping stays alive with the vocabulary
      im.backing = std::move(backing);
    } else {
      im.codes_owned.assign(codes, codes + code_bytes);
      codes = im.codes_owned.data();
    }
    im.inner_codes = codes;
    im.word_codes = codes + static_cast<std::size_t>(inner_rows) * m;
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
