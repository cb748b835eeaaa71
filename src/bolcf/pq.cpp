// Product quantization of vocabulary rows: codebook training (k-means per sub-space),
// coding, decoding and ADC tables. See pq.hpp.
#include "pq.hpp"

#include <algorithm>
#include <limits>

#include <opencv2/core.hpp>
#include <opencv2/core/hal/intrin.hpp>

namespace changedet::pq {
namespace {

constexpr int K = kCentroids;

// Squared distances of x (n values) to centroids c..c+15 of a sub-space stored
// dimension-major (cent[K * j + c]), in four SIMD registers (OpenCV's universal intrinsics).
inline void squared_distances16(const float* x, const float* cent, int n, int c, cv::v_float32x4& a0,
                                cv::v_float32x4& a1, cv::v_float32x4& a2, cv::v_float32x4& a3) {
  a0 = a1 = a2 = a3 = cv::v_setzero_f32();
  for (int j = 0; j < n; ++j) {
    const cv::v_float32x4 xj = cv::v_setall_f32(x[j]);
    const float* cj = cent + static_cast<std::size_t>(K) * j + c;
    const cv::v_float32x4 d0 = xj - cv::v_load(cj), d1 = xj - cv::v_load(cj + 4), d2 = xj - cv::v_load(cj + 8),
                          d3 = xj - cv::v_load(cj + 12);
    a0 = cv::v_muladd(d0, d0, a0);
    a1 = cv::v_muladd(d1, d1, a1);
    a2 = cv::v_muladd(d2, d2, a2);
    a3 = cv::v_muladd(d3, d3, a3);
  }
}

// Squared distances of x (n values) to the K centroids of a sub-space stored
// dimension-major (cent[K * j + c]) into dist[K]: 16 centroids at a time in four SIMD
// registers (OpenCV's universal intrinsics), the n dimensions accumulated in them.
inline void distances(const float* x, const float* cent, int n, float* dist) {
  static_assert(K % 16 == 0, "centroids in blocks of 16");
  for (int c = 0; c < K; c += 16) {
    cv::v_float32x4 a0, a1, a2, a3;
    squared_distances16(x, cent, n, c, a0, a1, a2, a3);
    cv::v_store(dist + c, a0);
    cv::v_store(dist + c + 4, a1);
    cv::v_store(dist + c + 8, a2);
    cv::v_store(dist + c + 12, a3);
  }
}

// The nearest centroid (the lowest index among ties) and its squared distance: the
// distances of 16 centroids at a time as above, compared in the registers.
inline int nearest(const float* x, const float* cent, int n, float* dist, float& best) {
  (void)dist;
  cv::v_float32x4 best_d = cv::v_setall_f32(std::numeric_limits<float>::max());
  cv::v_int32x4 best_i = cv::v_setzero_s32();
  const cv::v_int32x4 four = cv::v_setall_s32(4);
  cv::v_int32x4 index(0, 1, 2, 3);
  for (int c = 0; c < K; c += 16) {
    cv::v_float32x4 a0, a1, a2, a3;
    squared_distances16(x, cent, n, c, a0, a1, a2, a3);
    // Strict comparisons: a lane keeps its first minimum.
    for (const cv::v_float32x4& a : {a0, a1, a2, a3}) {
      const cv::v_float32x4 closer = a < best_d;
      best_d = cv::v_select(closer, a, best_d);
      best_i = cv::v_select(cv::v_reinterpret_as_s32(closer), index, best_i);
      index += four;
    }
  }
  float d[4];
  int i[4];
  cv::v_store(d, best_d);
  cv::v_store(i, best_i);
  int b = 0;
  for (int l = 1; l < 4; ++l)
    if (d[l] < d[b] || (d[l] == d[b] && i[l] < i[b])) b = l;
  best = d[b];
  return i[b];
}

// k-means of n points of `dsub` values (pts, row-major) into K centroids (cent, dsub x K,
// dimension-major). Fewer points than centroids: each point a centroid (the last repeated).
void kmeans(const std::vector<float>& pts, int n, int dsub, std::uint64_t seed, std::vector<float>& cent) {
  cent.assign(static_cast<std::size_t>(dsub) * K, 0.f);
  const auto point = [&](int i) { return pts.data() + static_cast<std::size_t>(i) * dsub; };
  const auto set_centroid = [&](int c, const float* p) {
    for (int j = 0; j < dsub; ++j) cent[static_cast<std::size_t>(K) * j + c] = p[j];
  };
  if (n <= K) {
    for (int c = 0; c < K; ++c) set_centroid(c, point(std::min(c, n - 1)));
    return;
  }
  // k-means++ seeding on at most 16 K evenly spaced points: each next centroid drawn with
  // probability proportional to the squared distance to the nearest one drawn so far.
  cv::RNG rng(seed);
  const int seeds = std::min(n, 16 * K), stride = n / seeds;
  const auto seed_point = [&](int i) { return point(i * stride); };
  std::vector<double> d2(static_cast<std::size_t>(seeds), std::numeric_limits<double>::infinity());
  set_centroid(0, seed_point(rng.uniform(0, seeds)));
  for (int c = 1; c < K; ++c) {
    double total = 0;
    for (int i = 0; i < seeds; ++i) {
      const float* p = seed_point(i);
      double d = 0;
      for (int j = 0; j < dsub; ++j) {
        const double x = double(p[j]) - cent[static_cast<std::size_t>(K) * j + c - 1];
        d += x * x;
      }
      d2[i] = std::min(d2[i], d);
      total += d2[i];
    }
    int pick = c % seeds;  // every point on a centroid already: any point
    if (total > 0) {
      const double r = rng.uniform(0.0, 1.0) * total;
      double acc = 0;
      pick = seeds - 1;
      for (int i = 0; i < seeds; ++i) {
        acc += d2[i];
        if (acc >= r && d2[i] > 0) {
          pick = i;
          break;
        }
      }
    }
    set_centroid(c, seed_point(pick));
  }
  // Lloyd iterations.
  std::vector<int> label(static_cast<std::size_t>(n), -1);
  std::vector<float> dl(static_cast<std::size_t>(n)), dist(K);
  std::vector<double> sum(static_cast<std::size_t>(K) * dsub);
  std::vector<int> count(K);
  for (int it = 0; it < kIterations; ++it) {
    int changed = 0;
    for (int i = 0; i < n; ++i) {
      const int l = nearest(point(i), cent.data(), dsub, dist.data(), dl[i]);
      changed += l != label[i];
      label[i] = l;
    }
    if (changed * 1000 <= n) break;  // (nearly) converged: at most 0.1 % of the points moved
    std::fill(sum.begin(), sum.end(), 0.0);
    std::fill(count.begin(), count.end(), 0);
    for (int i = 0; i < n; ++i) {
      const float* p = point(i);
      ++count[label[i]];
      for (int j = 0; j < dsub; ++j) sum[static_cast<std::size_t>(label[i]) * dsub + j] += p[j];
    }
    for (int c = 0; c < K; ++c) {
      if (count[c] > 0) {
        for (int j = 0; j < dsub; ++j)
          cent[static_cast<std::size_t>(K) * j + c] = static_cast<float>(sum[static_cast<std::size_t>(c) * dsub + j] / count[c]);
        continue;
      }
      // An empty cluster takes the point farthest from its centroid.
      const int far = static_cast<int>(std::max_element(dl.begin(), dl.end()) - dl.begin());
      set_centroid(c, point(far));
      dl[far] = -1.f;
    }
  }
}

}  // namespace

std::vector<int> offsets(int dim, int m) {
  std::vector<int> o(static_cast<std::size_t>(m) + 1);
  for (int s = 0; s <= m; ++s) o[s] = static_cast<int>(static_cast<long long>(s) * dim / m);
  return o;
}

void adc_table(const float* query, int dim, int m, const float* codebook, const int* offset, float* table) {
  (void)dim;
  for (int s = 0; s < m; ++s)
    distances(query + offset[s], codebook + static_cast<std::size_t>(K) * offset[s], offset[s + 1] - offset[s],
              table + static_cast<std::size_t>(K) * s);
}

void decode(const std::uint8_t* code, int dim, int m, const float* codebook, const int* offset, float* out) {
  (void)dim;
  for (int s = 0; s < m; ++s)
    for (int d = offset[s]; d < offset[s + 1]; ++d) out[d] = codebook[static_cast<std::size_t>(K) * d + code[s]];
}

void train(const std::function<const float*(std::size_t)>& row, std::size_t rows, int dim, int m,
           std::vector<float>& codebook, std::vector<std::uint8_t>& codes) {
  const std::vector<int> off = offsets(dim, m);
  const std::size_t sample = std::min(rows, kTrainRows);
  codebook.assign(static_cast<std::size_t>(dim) * K, 0.f);
  cv::parallel_for_(cv::Range(0, m), [&](const cv::Range& r) {
    std::vector<float> pts, cent;
    for (int s = r.start; s < r.end; ++s) {
      const int dsub = off[s + 1] - off[s];
      pts.resize(sample * static_cast<std::size_t>(dsub));
      for (std::size_t i = 0; i < sample; ++i) {
        const float* x = row(i * rows / sample) + off[s];
        std::copy(x, x + dsub, pts.begin() + static_cast<std::ptrdiff_t>(i * dsub));
      }
      kmeans(pts, static_cast<int>(sample), dsub, 0x5eed0000ull + static_cast<std::uint64_t>(s), cent);
      std::copy(cent.begin(), cent.end(), codebook.begin() + static_cast<std::ptrdiff_t>(static_cast<std::size_t>(K) * off[s]));
    }
  });
  codes.resize(rows * static_cast<std::size_t>(m));
  cv::parallel_for_(cv::Range(0, static_cast<int>(rows)), [&](const cv::Range& r) {
    float dist[K];
    float best = 0;
    for (int i = r.start; i < r.end; ++i) {
      const float* x = row(static_cast<std::size_t>(i));
      for (int s = 0; s < m; ++s)
        codes[static_cast<std::size_t>(i) * m + s] = static_cast<std::uint8_t>(
            nearest(x + off[s], codebook.data() + static_cast<std::size_t>(K) * off[s], off[s + 1] - off[s], dist, best));
    }
  });
}

}  // namespace changedet::pq
