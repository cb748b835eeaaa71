// Product quantization of vocabulary rows: codebook training (k-means per sub-space),
// coding, decoding and ADC tables. See pq.hpp.
#include "pq.hpp"

#include <algorithm>
#include <limits>

#include <opencv2/core.hpp>

namespace changedet::pq {
namespace {

constexpr int K = kCentroids;

// Squared distances of x (n values) to the K centroids of a sub-space stored
// dimension-major (cent[K * j + c]) into dist[K]. The inner loop runs over the centroids,
// contiguous, so it vectorizes.
inline void distances(const float* x, const float* cent, int n, float* dist) {
  for (int c = 0; c < K; ++c) dist[c] = 0.f;
  for (int j = 0; j < n; ++j) {
    const float xj = x[j];
    const float* cj = cent + static_cast<std::size_t>(K) * j;
    for (int c = 0; c < K; ++c) {
      const float d = xj - cj[c];
      dist[c] += d * d;
    }
  }
}

// The nearest centroid (the lowest index among ties) and its squared distance.
inline int nearest(const float* x, const float* cent, int n, float* dist, float& best) {
  distances(x, cent, n, dist);
  int b = 0;
  for (int c = 1; c < K; ++c)
    if (dist[c] < dist[b]) b = c;
  best = dist[b];
  return b;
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
  // k-means++ seeding: each next centroid drawn with probability proportional to the squared
  // distance to the nearest one drawn so far.
  cv::RNG rng(seed);
  std::vector<double> d2(static_cast<std::size_t>(n), std::numeric_limits<double>::infinity());
  set_centroid(0, point(rng.uniform(0, n)));
  for (int c = 1; c < K; ++c) {
    double total = 0;
    for (int i = 0; i < n; ++i) {
      const float* p = point(i);
      double d = 0;
      for (int j = 0; j < dsub; ++j) {
        const double x = double(p[j]) - cent[static_cast<std::size_t>(K) * j + c - 1];
        d += x * x;
      }
      d2[i] = std::min(d2[i], d);
      total += d2[i];
    }
    int pick = c % n;  // every point on a centroid already: any point
    if (total > 0) {
      const double r = rng.uniform(0.0, 1.0) * total;
      double acc = 0;
      pick = n - 1;
      for (int i = 0; i < n; ++i) {
        acc += d2[i];
        if (acc >= r && d2[i] > 0) {
          pick = i;
          break;
        }
      }
    }
    set_centroid(c, point(pick));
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
    if (changed == 0) break;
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
