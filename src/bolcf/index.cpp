// NBNN index over map images stored as 20-bit word codes, with an inverted file for the
// fast (bound-and-rerank) search and brute force as the exact reference.
#include <algorithm>
#include <limits>
#include <chrono>
#include <cmath>
#include <cstring>
#include <unordered_set>

#include <opencv2/core/hal/hal.hpp>

#include "changedet/bolcf.hpp"
#include "pq.hpp"

namespace changedet {

void QueryOptions::check() const {
  CHANGEDET_CHECK(top_r >= 1, "QueryOptions.top_r: " << top_r << " (at least 1)");
  CHANGEDET_CHECK(knn_words >= 1 && knn_words <= 4096, "QueryOptions.knn_words: " << knn_words << " not in 1..4096");
  CHANGEDET_CHECK(flann_checks >= 1, "QueryOptions.flann_checks: " << flann_checks << " (at least 1)");
  CHANGEDET_CHECK(tree_checks >= 1, "QueryOptions.tree_checks: " << tree_checks << " (at least 1)");
  CHANGEDET_CHECK(word_search == WordSearch::VocabularyTree || word_search == WordSearch::Flann,
                  "QueryOptions.word_search: unknown value " << static_cast<int>(word_search));
  CHANGEDET_CHECK(max_rerank >= 1, "QueryOptions.max_rerank: " << max_rerank << " (at least 1)");
  CHANGEDET_CHECK(exclusion >= 0, "QueryOptions.exclusion: " << exclusion << " (>= 0)");
}

BolcfIndex::BolcfIndex(std::shared_ptr<const Vocabulary> vocabulary) : vocab_(std::move(vocabulary)) {
  CHANGEDET_CHECK(vocab_ && !vocab_->empty(), "BolcfIndex: a non-empty vocabulary is required");
  postings_.resize(static_cast<std::size_t>(vocab_->size()));
}

void BolcfIndex::add(int frame, const std::vector<std::uint32_t>& codes) {
  CHANGEDET_CHECK(!codes.empty(), "BolcfIndex::add: frame " << frame << " has no word codes");
  CHANGEDET_CHECK(frame >= 0, "BolcfIndex::add: frame " << frame << " is negative");
  CHANGEDET_CHECK(entry_of_.count(frame) == 0,
                  "BolcfIndex::add: frame " << frame << " is already in the index");
  std::vector<std::uint32_t> c(codes);
  std::sort(c.begin(), c.end());
  c.erase(std::unique(c.begin(), c.end()), c.end());
  CHANGEDET_CHECK(c.back() < static_cast<std::uint32_t>(vocab_->size()),
                  "BolcfIndex::add: word code " << c.back() << " of frame " << frame << " is not below the vocabulary size "
                                                << vocab_->size());
  const auto entry = static_cast<std::uint32_t>(frames_.size());
  for (auto w : c) postings_[w].push_back(entry);
  entry_of_[frame] = frames_.size();
  frames_.push_back(frame);
  codes_.push_back(std::move(c));
}

void BolcfIndex::add_descriptors(int frame, const cv::Mat& descriptors) {
  CHANGEDET_CHECK(!descriptors.empty(), "BolcfIndex::add_descriptors: frame " << frame << " has no descriptors");
  add(frame, vocab_->encode(descriptors));
}

namespace {
// Squared distance of two kBoundDims-vectors (four independent sums).
inline float bound_sqr(const float* a, const float* b) {
  static_assert(Vocabulary::kBoundDims % 4 == 0, "bound dimensions come in fours");
  float s[4] = {0, 0, 0, 0};
  for (int i = 0; i < Vocabulary::kBoundDims; i += 4)
    for (int j = 0; j < 4; ++j) {
      const float d = a[i + j] - b[i + j];
      s[j] += d * d;
    }
  return (s[0] + s[1]) + (s[2] + s[3]);
}
}  // namespace

cv::Mat BolcfIndex::project_for_bounds(const cv::Mat& q) const {
  const Vocabulary::BoundProjection& bp = vocab_->bound_projection();
  if (bp.basis.empty()) return cv::Mat();
  cv::Mat out(q.rows, Vocabulary::kBoundDims, CV_32F);
  for (int f = 0; f < q.rows; ++f) {
    const float* p = q.ptr<float>(f);
    for (int j = 0; j < Vocabulary::kBoundDims; ++j) {
      const float* v = bp.basis.ptr<float>(j);
      double acc = 0;
      for (int d = 0; d < q.cols; ++d) acc += double(p[d]) * v[d];
      out.at<float>(f, j) = static_cast<float>(acc);
    }
  }
  return out;
}

cv::Mat BolcfIndex::tables_for(const cv::Mat& q) const {
  return vocab_->pq_subvectors() > 0 ? vocab_->pq_tables(q) : cv::Mat();
}

double BolcfIndex::exact_distance(const cv::Mat& q, const cv::Mat& qp, const cv::Mat& tables, std::size_t entry,
                                  double stop_above) const {
  const auto& codes = codes_[entry];
  const std::size_t m = codes.size();
  double sum = 0;
  if (!tables.empty()) {
    // Product quantization: the image's codes gathered once, then M table look-ups a word.
    const int sub = vocab_->pq_subvectors();
    thread_local std::vector<std::uint8_t> gathered;
    gathered.resize(m * static_cast<std::size_t>(sub));
    for (std::size_t i = 0; i < m; ++i) std::memcpy(&gathered[i * sub], vocab_->pq_codes(codes[i]), sub);
    for (int f = 0; f < q.rows; ++f) {
      const float* t = tables.ptr<float>(f);
      float best = std::numeric_limits<float>::max();
      for (std::size_t i = 0; i < m; ++i) best = std::min(best, pq::adc_sqr(t, &gathered[i * sub], sub));
      sum += std::sqrt(static_cast<double>(best));
      if (sum > stop_above) return sum;
    }
    return sum;
  }
  const cv::Mat& ex = vocab_->exemplars();
  const int dim = q.cols;
  if (qp.empty()) {
    for (int f = 0; f < q.rows; ++f) {
      const float* p = q.ptr<float>(f);
      float best = std::numeric_limits<float>::max();
      for (auto w : codes) best = std::min(best, cv::hal::normL2Sqr_(p, ex.ptr<float>(static_cast<int>(w)), dim));
      sum += std::sqrt(static_cast<double>(best));
      if (sum > stop_above) return sum;
    }
    return sum;
  }
  // With lower bounds: the projected distance of every word first, the full distance of
  // the word with the smallest bound, then of the others only where the bound does not
  // already exceed the best full distance. The margin covers rounding in the projection,
  // so the minimum found is the brute-force minimum, bit for bit.
  const cv::Mat& pe = vocab_->bound_projection().projected;
  thread_local std::vector<float> lb;
  lb.resize(m);
  for (int f = 0; f < q.rows; ++f) {
    const float* p = q.ptr<float>(f);
    const float* pp = qp.ptr<float>(f);
    std::size_t arg = 0;
    for (std::size_t i = 0; i < m; ++i) {
      lb[i] = bound_sqr(pp, pe.ptr<float>(static_cast<int>(codes[i])));
      if (lb[i] < lb[arg]) arg = i;
    }
    float best = cv::hal::normL2Sqr_(p, ex.ptr<float>(static_cast<int>(codes[arg])), dim);
    for (std::size_t i = 0; i < m; ++i) {
      if (i == arg || lb[i] > best * 1.0001f + 1e-5f) continue;
      best = std::min(best, cv::hal::normL2Sqr_(p, ex.ptr<float>(static_cast<int>(codes[i])), dim));
    }
    sum += std::sqrt(static_cast<double>(best));
    if (sum > stop_above) return sum;
  }
  return sum;
}

namespace {
bool better(const QueryResult& a, const QueryResult& b) {
  return a.distance < b.distance || (a.distance == b.distance && a.frame < b.frame);
}
}  // namespace

double BolcfIndex::distance(const cv::Mat& descriptors, int frame) const {
  CHANGEDET_CHECK(descriptors.type() == CV_32F && descriptors.cols == vocab_->dimension() && descriptors.rows > 0,
                  "BolcfIndex::distance: N x " << vocab_->dimension() << " CV_32F descriptors expected, got "
                                               << descriptors.rows << " x " << descriptors.cols);
  const auto it = entry_of_.find(frame);
  CHANGEDET_CHECK(it != entry_of_.end(), "BolcfIndex::distance: frame " << frame << " is not in the index");
  const cv::Mat q = descriptors.isContinuous() ? descriptors : descriptors.clone();
  return exact_distance(q, project_for_bounds(q), tables_for(q), it->second, std::numeric_limits<double>::infinity());
}

std::vector<QueryResult> BolcfIndex::query(const cv::Mat& descriptors, int top_r,
                                           const std::function<bool(int frame)>& allowed) const {
  QueryOptions o;
  o.top_r = top_r;
  o.allowed = allowed;
  return query(descriptors, o);
}

std::vector<QueryResult> BolcfIndex::query(const cv::Mat& descriptors, const QueryOptions& options,
                                           QueryStats* stats) const {
  const auto t0 = std::chrono::steady_clock::now();
  options.check();
  CHANGEDET_CHECK(descriptors.type() == CV_32F && descriptors.dims == 2 && descriptors.cols == vocab_->dimension(),
                  "BolcfIndex::query: N x " << vocab_->dimension() << " CV_32F descriptors expected, got "
                                            << descriptors.rows << " x " << descriptors.cols << " of type "
                                            << descriptors.type());
  CHANGEDET_CHECK(descriptors.rows > 0, "BolcfIndex::query: no query descriptors");
  CHANGEDET_CHECK(cv::checkRange(descriptors), "BolcfIndex::query: descriptors hold NaN or Inf");
  const cv::Mat q = descriptors.isContinuous() ? descriptors : descriptors.clone();
  const cv::Mat qp = project_for_bounds(q);
  const cv::Mat tables = tables_for(q);
  const std::size_t n_entries = frames_.size();

  // The mask is evaluated here, in the calling thread, once per frame.
  std::vector<char> ok(n_entries, 1);
  std::size_t searched = 0;
  for (std::size_t e = 0; e < n_entries; ++e) {
    const int fr = frames_[e];
    if (options.exclude_frame >= 0 && std::abs(fr - options.exclude_frame) <= options.exclusion) ok[e] = 0;
    else if (options.allowed && !options.allowed(fr)) ok[e] = 0;
    searched += ok[e] ? 1 : 0;
  }
  QueryStats st;
  st.exact = options.exact;
  st.searched = searched;
  const std::size_t r = std::min<std::size_t>(static_cast<std::size_t>(options.top_r), searched);
  std::vector<QueryResult> out;

  if (options.exact) {
    std::vector<double> dist(n_entries, std::numeric_limits<double>::infinity());
    cv::parallel_for_(cv::Range(0, static_cast<int>(n_entries)), [&](const cv::Range& rg) {
      for (int e = rg.start; e < rg.end; ++e)
        if (ok[e]) dist[e] = exact_distance(q, qp, tables, static_cast<std::size_t>(e), std::numeric_limits<double>::infinity());
    });
    std::vector<QueryResult> all;
    all.reserve(searched);
    for (std::size_t e = 0; e < n_entries; ++e)
      if (ok[e]) all.push_back({frames_[e], dist[e]});
    std::partial_sort(all.begin(), all.begin() + static_cast<std::ptrdiff_t>(r), all.end(), better);
    all.resize(r);
    out = std::move(all);
    st.reranked = searched;
  } else if (r > 0) {
    // 1. The knn nearest words of each query feature, ascending distances.
    const int k = std::min(options.knn_words, vocab_->size());
    std::vector<std::uint32_t> words;
    std::vector<float> wd;
    const bool tree = options.word_search == WordSearch::VocabularyTree;
    vocab_->nearest_words(q, k, tree ? options.tree_checks : options.flann_checks, words, wd, options.word_search);
    // 2. Lower bounds: a feature whose list holds one of the image's words contributes that
    //    word's distance (the nearest such); otherwise at least its k-th distance.
    double base = 0;
    for (int f = 0; f < q.rows; ++f) base += wd[static_cast<std::size_t>(f) * k + k - 1];
    std::vector<double> lb(n_entries, base);
    std::vector<int> stamp(n_entries, -1);
    for (int f = 0; f < q.rows; ++f) {
      const std::size_t o = static_cast<std::size_t>(f) * k;
      const float dk = wd[o + k - 1];
      for (int j = 0; j < k; ++j) {
        const float saving = dk - wd[o + j];
        for (auto e : postings_[words[o + j]]) {
          if (stamp[e] == f) continue;
          stamp[e] = f;
          lb[e] -= saving;
        }
      }
    }
    // 3. Exact re-ranking in bound order until the bound passes the R-th distance.
    std::vector<std::pair<double, std::uint32_t>> cand;
    cand.reserve(searched);
    for (std::size_t e = 0; e < n_entries; ++e)
      if (ok[e]) cand.emplace_back(lb[e], static_cast<std::uint32_t>(e));
    const std::size_t limit = static_cast<std::size_t>(std::max(options.max_rerank, options.top_r));
    const std::size_t m = std::min<std::size_t>(cand.size(), limit + 1);
    std::partial_sort(cand.begin(), cand.begin() + static_cast<std::ptrdiff_t>(m), cand.end());
    std::vector<QueryResult> best;  // sorted, at most r
    for (std::size_t i = 0; i < m; ++i) {
      const double worst = best.size() == r ? best.back().distance : std::numeric_limits<double>::infinity();
      if (best.size() == r && cand[i].first >= worst) {
        st.bound_stop = true;
        break;
      }
      if (i == limit) break;
      const std::uint32_t e = cand[i].second;
      const double d = exact_distance(q, qp, tables, e, worst);
      ++st.reranked;
      const QueryResult res{frames_[e], d};
      if (best.size() < r || better(res, best.back())) {
        best.insert(std::upper_bound(best.begin(), best.end(), res, better), res);
        if (best.size() > r) best.pop_back();
      }
    }
    if (!st.bound_stop && m == cand.size() && st.reranked == cand.size()) st.bound_stop = true;  // all ranked
    out = std::move(best);
  }
  st.ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  if (stats) *stats = st;
  return out;
}

double BolcfIndex::recall(const std::vector<QueryResult>& reference, const std::vector<QueryResult>& result) {
  if (reference.empty()) return 1.0;
  std::unordered_set<int> got;
  for (const auto& x : result) got.insert(x.frame);
  std::size_t hit = 0;
  for (const auto& x : reference) hit += got.count(x.frame);
  return double(hit) / reference.size();
}

namespace {

// Layout 2 of bolcf.index: per image the sorted, unique codes as Rice-coded gaps
// (gap_0 = code_0, gap_j = code_j - code_{j-1} - 1), with the Rice parameter k chosen per
// image for the fewest bits: ~10-12 bits a code instead of 20 (the mean gap is W / 169).
constexpr std::uint32_t kIndexLayoutPacked20 = 1;
constexpr std::uint32_t kIndexLayoutRice = 2;
constexpr int kMaxRiceK = 24;

std::size_t rice_bits(const std::vector<std::uint32_t>& c, int k) {
  std::size_t bits = 0;
  std::uint32_t prev = 0;
  for (std::size_t j = 0; j < c.size(); ++j) {
    const std::uint32_t gap = j == 0 ? c[0] : c[j] - prev - 1;
    bits += (gap >> k) + 1 + static_cast<std::size_t>(k);
    prev = c[j];
  }
  return bits;
}

int best_rice_k(const std::vector<std::uint32_t>& c, std::size_t* bits) {
  int best = 0;
  std::size_t best_bits = rice_bits(c, 0);
  for (int k = 1; k <= kMaxRiceK; ++k) {
    const std::size_t b = rice_bits(c, k);
    if (b < best_bits) best_bits = b, best = k;
  }
  if (bits) *bits = best_bits;
  return best;
}

void put_varint(ByteWriter& w, std::uint64_t v) {
  while (v >= 0x80) {
    w.put_u8(static_cast<std::uint8_t>(v | 0x80));
    v >>= 7;
  }
  w.put_u8(static_cast<std::uint8_t>(v));
}

std::uint64_t get_varint(ByteReader& r) {
  std::uint64_t v = 0;
  for (int shift = 0; shift < 64; shift += 7) {
    const std::uint8_t b = r.get_u8();
    v |= static_cast<std::uint64_t>(b & 0x7f) << shift;
    if (!(b & 0x80)) return v;
  }
  CHANGEDET_IO_CHECK(false, r.context() << ": a variable-length number longer than 64 bits");
  return 0;
}

std::size_t varint_size(std::uint64_t v) {
  std::size_t n = 1;
  while (v >= 0x80) v >>= 7, ++n;
  return n;
}

}  // namespace

double BolcfIndex::bytes_per_image() const {
  if (frames_.empty()) return 0;
  std::size_t bytes = 0;
  int prev = -1;
  for (std::size_t i = 0; i < codes_.size(); ++i) {
    std::size_t bits = 0;
    best_rice_k(codes_[i], &bits);
    const std::size_t packed = (bits + 7) / 8;
    const std::int64_t delta = static_cast<std::int64_t>(frames_[i]) - prev;
    bytes += varint_size(static_cast<std::uint64_t>(delta < 0 ? ((-delta) << 1) | 1 : delta << 1)) +
             varint_size(codes_[i].size()) + 1 + varint_size(packed) + packed;
    prev = frames_[i];
  }
  return double(bytes) / frames_.size();
}

std::vector<std::uint8_t> BolcfIndex::to_bytes() const {
  ByteWriter w;
  w.put_u32(kIndexLayoutRice);
  w.put_u32(static_cast<std::uint32_t>(vocab_->size()));
  w.put_u64(frames_.size());
  std::vector<std::uint8_t> packed;
  int prev_frame = -1;
  for (std::size_t i = 0; i < frames_.size(); ++i) {
    const auto& c = codes_[i];
    // Frame as a zigzag delta from the previous one (1 byte along a route).
    const std::int64_t delta = static_cast<std::int64_t>(frames_[i]) - prev_frame;
    put_varint(w, static_cast<std::uint64_t>(delta < 0 ? ((-delta) << 1) | 1 : delta << 1));
    prev_frame = frames_[i];
    put_varint(w, c.size());
    std::size_t bits = 0;
    const int k = best_rice_k(c, &bits);
    w.put_u8(static_cast<std::uint8_t>(k));
    packed.assign((bits + 7) / 8, 0);
    std::size_t bit = 0;
    const auto put_bit = [&](bool one) {
      if (one) packed[bit >> 3] |= static_cast<std::uint8_t>(1u << (bit & 7));
      ++bit;
    };
    std::uint32_t prev = 0;
    for (std::size_t j = 0; j < c.size(); ++j) {
      const std::uint32_t gap = j == 0 ? c[0] : c[j] - prev - 1;
      for (std::uint32_t q = gap >> k; q > 0; --q) put_bit(true);
      put_bit(false);
      for (int b = 0; b < k; ++b) put_bit(gap >> b & 1u);
      prev = c[j];
    }
    put_varint(w, packed.size());
    w.put_bytes(packed.data(), packed.size());
  }
  return w.take();
}

BolcfIndex BolcfIndex::from_bytes(const std::uint8_t* data, std::size_t size, const std::string& context,
                                  std::shared_ptr<const Vocabulary> vocabulary) {
  BolcfIndex idx(std::move(vocabulary));
  ByteReader r(data, size, context);
  const std::uint32_t version = r.get_u32();
  CHANGEDET_IO_CHECK(version == kIndexLayoutPacked20 || version == kIndexLayoutRice,
                     context << ": index layout version " << version << " (1 or 2 expected)");
  if (version == kIndexLayoutPacked20) {
    const std::uint32_t bits = r.get_u32();
    CHANGEDET_IO_CHECK(bits == static_cast<std::uint32_t>(Vocabulary::kCodeBits), context << ": " << bits << "-bit codes (20 expected)");
  }
  const std::uint32_t words = r.get_u32();
  CHANGEDET_IO_CHECK(words == static_cast<std::uint32_t>(idx.vocab_->size()),
                     context << ": index made for " << words << " words, the vocabulary has " << idx.vocab_->size());
  const std::size_t n = r.get_count(version == kIndexLayoutRice ? 4 : 8, "images");
  std::vector<std::uint8_t> packed;
  std::int64_t prev_frame = -1;
  for (std::size_t i = 0; i < n; ++i) {
    int frame = 0;
    std::vector<std::uint32_t> c;
    if (version == kIndexLayoutPacked20) {
      frame = r.get_i32();
      const std::uint32_t count = r.get_u32();
      CHANGEDET_IO_CHECK(count >= 1 && count <= r.remaining() * 8 / Vocabulary::kCodeBits,
                         context << ": image " << i << " has a bad code count " << count);
      packed.resize((std::size_t(count) * Vocabulary::kCodeBits + 7) / 8);
      r.get_bytes(packed.data(), packed.size());
      c.assign(count, 0);
      std::size_t bit = 0;
      for (auto& code : c)
        for (int b = 0; b < Vocabulary::kCodeBits; ++b, ++bit)
          if (packed[bit >> 3] >> (bit & 7) & 1u) code |= 1u << b;
    } else {
      const std::uint64_t z = get_varint(r);
      const std::int64_t delta = (z & 1) ? -static_cast<std::int64_t>(z >> 1) : static_cast<std::int64_t>(z >> 1);
      const std::int64_t f = prev_frame + delta;
      CHANGEDET_IO_CHECK((z >> 1) <= (1ull << 32) && f >= std::numeric_limits<int>::min() && f <= std::numeric_limits<int>::max(),
                         context << ": image " << i << " has a frame out of range");
      frame = static_cast<int>(f);
      prev_frame = f;
      const std::uint64_t count = get_varint(r);
      const int k = r.get_u8();
      CHANGEDET_IO_CHECK(k <= kMaxRiceK, context << ": image " << i << " has Rice parameter " << k);
      const std::uint64_t nbytes = get_varint(r);
      CHANGEDET_IO_CHECK(nbytes <= r.remaining() && count >= 1 && count <= nbytes * 8 / (1 + std::uint64_t(k)),
                         context << ": image " << i << " has a bad code count " << count << " in " << nbytes << " bytes");
      const std::uint8_t* p = r.get_span(static_cast<std::size_t>(nbytes));
      const std::size_t total_bits = static_cast<std::size_t>(nbytes) * 8;
      std::size_t bit = 0;
      const auto get_bit = [&]() -> bool {
        CHANGEDET_IO_CHECK(bit < total_bits, context << ": image " << i << ": codes run past their " << nbytes << " bytes");
        const bool one = p[bit >> 3] >> (bit & 7) & 1u;
        ++bit;
        return one;
      };
      c.resize(static_cast<std::size_t>(count));
      std::uint64_t prev = 0;
      for (std::size_t j = 0; j < c.size(); ++j) {
        std::uint64_t q = 0;
        while (get_bit()) {
          ++q;
          CHANGEDET_IO_CHECK(q <= words, context << ": image " << i << ": a code beyond the " << words << " words");
        }
        std::uint64_t gap = q << k;
        for (int b = 0; b < k; ++b) gap |= static_cast<std::uint64_t>(get_bit()) << b;
        const std::uint64_t code = j == 0 ? gap : prev + 1 + gap;
        CHANGEDET_IO_CHECK(code < words, context << ": image " << i << ": code " << code << " beyond the " << words << " words");
        c[j] = static_cast<std::uint32_t>(code);
        prev = code;
      }
      CHANGEDET_IO_CHECK((bit + 7) / 8 == nbytes, context << ": image " << i << ": " << nbytes - (bit + 7) / 8
                                                          << " unused bytes after its codes");
    }
    try {
      idx.add(frame, c);
    } catch (const std::invalid_argument& e) {
      CHANGEDET_IO_CHECK(false, context << ": image " << i << ": " << e.what());
    }
  }
  r.expect_end();
  return idx;
}

void BolcfIndex::save(MapFileWriter& map) const { map.add_section("bolcf.index", to_bytes()); }

BolcfIndex BolcfIndex::load(const MapFileReader& map, std::shared_ptr<const Vocabulary> vocabulary) {
  CHANGEDET_IO_CHECK(map.has_section("bolcf.index"), map.path() << ": no section 'bolcf.index'");
  const auto view = map.view("bolcf.index");
  return from_bytes(view.data, view.size, map.path() + ": section 'bolcf.index'", std::move(vocabulary));
}

}  // namespace changedet
