// Product quantization of vocabulary rows (encodings pq16 / pq32; Jégou, Douze and Schmid,
// "Product quantization for nearest neighbor search", TPAMI 2011). Internal to the bolcf
// module.
//
// A row of D floats is cut into M sub-vectors, sub-vector s covering the dimensions
// [offset[s], offset[s+1]) with offset[s] = floor(s D / M); each sub-vector is replaced by
// the nearest of the kCentroids centroids of its sub-space, one byte. The codebook is stored
// dimension-major: codebook[kCentroids * d + c] is coordinate d of centroid c of d's
// sub-space, so that a query's distances to all centroids of a sub-space are contiguous sums.
// Distances are asymmetric (ADC): the query stays float, its table holds the squared
// distance of each of its sub-vectors to each centroid, and a row's squared distance is the
// sum of M table entries — exactly the squared distance to the row's decoded vector, up to
// rounding.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <vector>

namespace changedet::pq {

constexpr int kCentroids = 256;

/// offset[0..M]: the first dimension of each sub-space, then D.
std::vector<int> offsets(int dim, int m);

/// Squared distance of the query whose ADC table is `table` (M x kCentroids) to the row
/// with codes `code` (M bytes). M must be a multiple of 4.
inline float adc_sqr(const float* table, const std::uint8_t* code, int m) {
  float s0 = 0, s1 = 0, s2 = 0, s3 = 0;
  for (int j = 0; j < m; j += 4, table += 4 * kCentroids) {
    s0 += table[code[j]];
    s1 += table[kCentroids + code[j + 1]];
    s2 += table[2 * kCentroids + code[j + 2]];
    s3 += table[3 * kCentroids + code[j + 3]];
  }
  return (s0 + s1) + (s2 + s3);
}

/// The ADC table (M x kCentroids floats) of one D-float query.
void adc_table(const float* query, int dim, int m, const float* codebook, const int* offset, float* table);

/// The D floats a row's codes stand for.
void decode(const std::uint8_t* code, int dim, int m, const float* codebook, const int* offset, float* out);

/// Trains the codebook (D x kCentroids, dimension-major) by k-means in every sub-space on at
/// most kTrainRows rows evenly spaced over the `rows` given (k-means++ seeding, Lloyd
/// iterations; deterministic), then codes every row (rows x M bytes). row(i) gives row i.
constexpr std::size_t kTrainRows = 65536;
constexpr int kIterations = 20;
void train(const std::function<const float*(std::size_t)>& row, std::size_t rows, int dim, int m,
           std::vector<float>& codebook, std::vector<std::uint8_t>& codes);

}  // namespace changedet::pq
