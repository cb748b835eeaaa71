// Binary codes, the seeded Gaussian random projection, and the exact Hamming K-NN.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>

#include "changedet/sbow.hpp"

namespace changedet::sbow {

// ---- BinaryCodes -----------------------------------------------------------------------

namespace {
void check_bits(int bits, const char* what) {
  CHANGEDET_CHECK(bits >= 1 && bits <= 256, what << ": bits must be in [1, 256], got " << bits);
}
}  // namespace

BinaryCodes::BinaryCodes(int bits, std::size_t count) : bits_(bits), words_((bits + 63) / 64) {
  check_bits(bits, "BinaryCodes");
  data_.assign(count * static_cast<std::size_t>(words_), 0);
}

void BinaryCodes::set_bit(std::size_t i, int b, bool v) {
  CHANGEDET_CHECK(i < size() && b >= 0 && b < bits_,
                  "BinaryCodes::set_bit: (" << i << ", " << b << ") outside " << size() << " codes of " << bits_
                                            << " bits");
  const std::uint64_t m = std::uint64_t{1} << (b & 63);
  if (v)
    row(i)[b >> 6] |= m;
  else
    row(i)[b >> 6] &= ~m;
}

void BinaryCodes::append(const BinaryCodes& other) {
  if (other.empty()) return;
  if (bits_ == 0 && data_.empty()) {
    *this = other;
    return;
  }
  CHANGEDET_CHECK(other.bits_ == bits_,
                  "BinaryCodes::append: codes of " << other.bits_ << " bits onto codes of " << bits_ << " bits");
  data_.insert(data_.end(), other.data_.begin(), other.data_.end());
}

cv::Mat BinaryCodes::to_mat() const {
  const int bytes = (bits_ + 7) / 8;
  cv::Mat m(static_cast<int>(size()), std::max(bytes, 1), CV_8U, cv::Scalar(0));
  if (bits_ == 0) return cv::Mat(0, 1, CV_8U);
  for (std::size_t i = 0; i < size(); ++i) {
    std::uint8_t* p = m.ptr<std::uint8_t>(static_cast<int>(i));
    const std::uint64_t* w = row(i);
    for (int k = 0; k < bytes; ++k) p[k] = static_cast<std::uint8_t>(w[k >> 3] >> (8 * (k & 7)));
  }
  return m;
}

BinaryCodes BinaryCodes::from_mat(const cv::Mat& packed, int bits) {
  check_bits(bits, "BinaryCodes::from_mat");
  const int bytes = (bits + 7) / 8;
  CHANGEDET_CHECK(packed.empty() || (packed.type() == CV_8UC1 && packed.dims == 2),
                  "BinaryCodes::from_mat: expected a 2-D CV_8U matrix, got type " << packed.type());
  BinaryCodes c(bits, packed.empty() ? 0 : static_cast<std::size_t>(packed.rows));
  if (packed.empty()) return c;
  CHANGEDET_CHECK(packed.cols == bytes, "BinaryCodes::from_mat: " << bits << " bits need " << bytes
                                                                  << " columns, got " << packed.cols);
  for (int i = 0; i < packed.rows; ++i) {
    const std::uint8_t* p = packed.ptr<std::uint8_t>(i);
    std::uint64_t* w = c.row(static_cast<std::size_t>(i));
    for (int k = 0; k < bytes; ++k) w[k >> 3] |= static_cast<std::uint64_t>(p[k]) << (8 * (k & 7));
    if (bits % 8) {
      CHANGEDET_CHECK((p[bytes - 1] >> (bits % 8)) == 0,
                      "BinaryCodes::from_mat: row " << i << " has bits set beyond bit " << bits - 1);
    }
  }
  return c;
}

int hamming(const BinaryCodes& a, std::size_t i, const BinaryCodes& b, std::size_t j) {
  CHANGEDET_CHECK(a.bits() == b.bits(), "hamming: codes of " << a.bits() << " and " << b.bits() << " bits");
  CHANGEDET_CHECK(i < a.size() && j < b.size(),
                  "hamming: index (" << i << ", " << j << ") outside " << a.size() << " x " << b.size() << " codes");
  int d = 0;
  for (int w = 0; w < a.words(); ++w) d += __builtin_popcountll(a.row(i)[w] ^ b.row(j)[w]);
  return d;
}

// ---- RandomProjection ------------------------------------------------------------------

RandomProjection::RandomProjection(int bits, std::uint64_t seed, int dim) : bits_(bits), dim_(dim), seed_(seed) {
  CHANGEDET_CHECK(bits >= 16 && bits <= 256, "RandomProjection: bits (B) must be in [16, 256], got " << bits);
  CHANGEDET_CHECK(dim >= 1 && dim <= 4096, "RandomProjection: dim must be in [1, 4096], got " << dim);
  // mt19937_64 is fully specified by the standard and Box-Muller is written out here, so
  // the same seed gives the same matrix with every compiler and standard library.
  std::mt19937_64 rng(seed);
  auto uniform = [&rng]() { return (static_cast<double>(rng() >> 11) + 0.5) * (1.0 / 9007199254740992.0); };
  P_.create(bits, dim, CV_32F);
  float* p = P_.ptr<float>();
  const std::size_t n = static_cast<std::size_t>(bits) * dim;
  for (std::size_t i = 0; i < n; i += 2) {
    const double r = std::sqrt(-2.0 * std::log(uniform()));
    const double t = 2.0 * M_PI * uniform();
    p[i] = static_cast<float>(r * std::cos(t));
    if (i + 1 < n) p[i + 1] = static_cast<float>(r * std::sin(t));
  }
}

BinaryCodes RandomProjection::project(const cv::Mat& descriptors) const {
  BinaryCodes out(bits_, 0);
  if (descriptors.empty()) return out;
  CHANGEDET_CHECK(descriptors.type() == CV_32FC1 && descriptors.dims == 2,
                  "RandomProjection::project: expected CV_32F descriptors, got type " << descriptors.type());
  CHANGEDET_CHECK(descriptors.cols == dim_, "RandomProjection::project: expected " << dim_ << " columns, got "
                                                                                   << descriptors.cols);
  CHANGEDET_CHECK(cv::checkRange(descriptors), "RandomProjection::project: descriptors hold NaN or Inf");
  cv::Mat y;
  cv::gemm(descriptors, P_, 1.0, cv::noArray(), 0.0, y, cv::GEMM_2_T);
  out = BinaryCodes(bits_, static_cast<std::size_t>(descriptors.rows));
  for (int i = 0; i < y.rows; ++i) {
    const float* v = y.ptr<float>(i);
    std::uint64_t* w = out.row(static_cast<std::size_t>(i));
    for (int b = 0; b < bits_; ++b)
      if (v[b] > 0) w[b >> 6] |= std::uint64_t{1} << (b & 63);
  }
  return out;
}

std::vector<std::uint8_t> RandomProjection::serialize() const {
  ByteWriter w;
  w.put_u32(1);  // section layout version
  w.put_i32(bits_);
  w.put_i32(dim_);
  w.put_u64(seed_);
  w.put_mat(P_);
  return w.take();
}

RandomProjection RandomProjection::deserialize(const std::uint8_t* data, std::size_t size, const std::string& context) {
  ByteReader r(data, size, context);
  const std::uint32_t version = r.get_u32();
  CHANGEDET_IO_CHECK(version == 1, context << ": unknown projection layout version " << version);
  const int bits = r.get_i32(), dim = r.get_i32();
  const std::uint64_t seed = r.get_u64();
  CHANGEDET_IO_CHECK(bits >= 16 && bits <= 256 && dim >= 1 && dim <= 4096,
                     context << ": bad projection size " << bits << " x " << dim);
  cv::Mat P = r.get_mat();
  r.expect_end();
  CHANGEDET_IO_CHECK(P.type() == CV_32FC1 && P.rows == bits && P.cols == dim,
                     context << ": projection matrix is " << P.rows << " x " << P.cols << " type " << P.type()
                             << ", expected " << bits << " x " << dim << " float");
  CHANGEDET_IO_CHECK(cv::checkRange(P), context << ": projection matrix holds NaN or Inf");
  RandomProjection p(bits, seed, dim);
  p.P_ = P.clone();  // the stored matrix is authoritative
  return p;
}

// ---- Hamming K-NN ----------------------------------------------------------------------

namespace {

void check_knn_args(const BinaryCodes& q, const BinaryCodes& r, int k, const char* what) {
  CHANGEDET_CHECK(k >= 1 && k <= 4096, what << ": k must be in [1, 4096], got " << k);
  CHANGEDET_CHECK(q.empty() || r.empty() || q.bits() == r.bits(),
                  what << ": query codes have " << q.bits() << " bits, references " << r.bits());
}

KnnResult empty_result(std::size_t nq, int k) {
  KnnResult res;
  res.k = k;
  res.queries = nq;
  res.index.assign(nq * k, -1);
  res.distance.assign(nq * k, -1);
  return res;
}

// Distances of one query to every reference: XOR + popcount per 64-bit word (W words,
// unrolled at compile time; -mpopcnt makes __builtin_popcountll one `popcnt`).
template <int W>
void distances_fixed(const std::uint64_t* q, const std::uint64_t* refs, std::size_t n, std::uint16_t* out) {
  std::uint64_t qw[W];
  for (int w = 0; w < W; ++w) qw[w] = q[w];
  for (std::size_t j = 0; j < n; ++j) {
    const std::uint64_t* r = refs + j * W;
    unsigned d = 0;
    for (int w = 0; w < W; ++w) d += static_cast<unsigned>(__builtin_popcountll(qw[w] ^ r[w]));
    out[j] = static_cast<std::uint16_t>(d);
  }
}

void distances(int words, const std::uint64_t* q, const std::uint64_t* refs, std::size_t n, std::uint16_t* out) {
  switch (words) {
    case 1: distances_fixed<1>(q, refs, n, out); break;
    case 2: distances_fixed<2>(q, refs, n, out); break;
    case 3: distances_fixed<3>(q, refs, n, out); break;
    default: distances_fixed<4>(q, refs, n, out); break;
  }
}

}  // namespace

KnnResult hamming_knn(const BinaryCodes& queries, const BinaryCodes& references, int k) {
  check_knn_args(queries, references, k, "hamming_knn");
  KnnResult res = empty_result(queries.size(), k);
  const std::size_t n = references.size();
  if (queries.empty() || n == 0) return res;
  const int bits = queries.bits(), words = queries.words();
  const int take = static_cast<int>(std::min<std::size_t>(k, n));
  cv::parallel_for_(cv::Range(0, static_cast<int>(queries.size())), [&](const cv::Range& rg) {
    std::vector<std::uint16_t> dist(n);
    std::vector<int> hist(bits + 2);
    std::vector<std::pair<int, int>> sel;
    sel.reserve(take);
    for (int qi = rg.start; qi < rg.end; ++qi) {
      distances(words, queries.row(qi), references.data().data(), n, dist.data());
      // Counting selection: distances are integers 0..bits, so a histogram gives the
      // K-th smallest distance t; take every d < t and the first (in index order) d == t.
      std::fill(hist.begin(), hist.end(), 0);
      for (std::size_t j = 0; j < n; ++j) ++hist[dist[j]];
      int t = 0, below = 0;
      while (below + hist[t] < take) below += hist[t++];
      int need_equal = take - below;
      sel.clear();
      const std::uint16_t tt = static_cast<std::uint16_t>(t);
      for (std::size_t j = 0; j < n; ++j) {
        const std::uint16_t d = dist[j];
        if (d < tt) {
          sel.emplace_back(d, static_cast<int>(j));
        } else if (d == tt && need_equal > 0) {
          sel.emplace_back(d, static_cast<int>(j));
          --need_equal;
        }
      }
      // Order the K by distance; ties keep index order (counting sort on the distance).
      std::stable_sort(sel.begin(), sel.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
      int* oi = res.index.data() + static_cast<std::size_t>(qi) * k;
      int* od = res.distance.data() + static_cast<std::size_t>(qi) * k;
      for (int j = 0; j < take; ++j) {
        od[j] = sel[j].first;
        oi[j] = sel[j].second;
      }
    }
  });
  return res;
}

KnnResult hamming_knn_brute_force(const BinaryCodes& queries, const BinaryCodes& references, int k) {
  check_knn_args(queries, references, k, "hamming_knn_brute_force");
  KnnResult res = empty_result(queries.size(), k);
  const std::size_t n = references.size();
  if (queries.empty() || n == 0) return res;
  std::vector<std::pair<int, int>> all(n);
  for (std::size_t qi = 0; qi < queries.size(); ++qi) {
    for (std::size_t j = 0; j < n; ++j) all[j] = {hamming(queries, qi, references, j), static_cast<int>(j)};
    std::sort(all.begin(), all.end());  // by (distance, index)
    for (int j = 0; j < k && j < static_cast<int>(n); ++j) {
      res.distance[qi * k + j] = all[j].first;
      res.index[qi * k + j] = all[j].second;
    }
  }
  return res;
}

}  // namespace changedet::sbow
