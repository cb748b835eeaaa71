// Invariants of an accepted BoLCF vocabulary, shared by the map_sections and vocabulary_file
// targets: sizes, words in range, and the writer giving back what the reader accepted
// (byte for byte for float and product-quantized layouts; within the 8-bit step for the
// 8-bit layout, which re-quantizes the decoded rows), and ADC distances matching the
// decoded words.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstring>

#include "changedet/bolcf.hpp"
#include "fuzz_util.hpp"

namespace changedet::fuzz {

inline void check_vocabulary(const Vocabulary& v, const std::vector<std::uint8_t>& bytes, const cv::Mat& probes) {
  expect(v.size() >= 1 && v.exemplars().rows == v.size() && v.exemplars().cols == v.dimension(),
         "vocabulary: exemplars do not match size x dimension");
  if (v.encoding() == VocabularyEncoding::Float32 || v.pq_subvectors() > 0) {
    // float32 and product quantization (the same codebook and codes) write back what was read.
    const std::vector<std::uint8_t> again = v.to_bytes(v.encoding());
    expect(again.size() == bytes.size() && std::memcmp(again.data(), bytes.data(), bytes.size()) == 0,
           "vocabulary: to_bytes does not round-trip");
  } else {
    const std::vector<std::uint8_t> again = v.to_bytes(VocabularyEncoding::Uint8);
    const Vocabulary w = Vocabulary::from_bytes(again.data(), again.size(), "8-bit round trip");
    expect(w.size() == v.size() && w.dimension() == v.dimension(), "vocabulary: 8-bit round trip changed the size");
    for (int i = 0; i < v.size(); ++i) {
      const float* a = v.exemplars().ptr<float>(i);
      const float* b = w.exemplars().ptr<float>(i);
      float lo = a[0], hi = a[0];
      for (int d = 1; d < v.dimension(); ++d) lo = std::min(lo, a[d]), hi = std::max(hi, a[d]);
      const double tol = 0.51 * (double(hi) - lo) / 255.0 + 1e-5 * std::max(std::fabs(double(lo)), std::fabs(double(hi)));
      for (int d = 0; d < v.dimension(); ++d)
        expect(std::fabs(double(a[d]) - b[d]) <= tol, "vocabulary: 8-bit round trip moved a word beyond the step");
    }
  }
  for (std::uint32_t w : v.encode(probes))
    expect(w < static_cast<std::uint32_t>(v.size()), "vocabulary: encode gave a word out of range");
  const int k = std::min(3, v.size());
  for (WordSearch m : {WordSearch::VocabularyTree, WordSearch::Flann}) {
    std::vector<std::uint32_t> words;
    std::vector<float> dist;
    v.nearest_words(probes, k, 32, words, dist, m);
    expect(words.size() == static_cast<std::size_t>(probes.rows) * k, "vocabulary: nearest_words size");
    for (std::uint32_t w : words)
      expect(w < static_cast<std::uint32_t>(v.size()), "vocabulary: nearest word out of range");
    if (v.pq_subvectors() == 0) continue;
    // ADC distances are the distances to the decoded words (up to rounding).
    for (int i = 0; i < probes.rows; ++i)
      for (int j = 0; j < k; ++j) {
        const double a = dist[static_cast<std::size_t>(i) * k + j];
        const double b = cv::norm(probes.row(i), v.exemplars().row(static_cast<int>(words[static_cast<std::size_t>(i) * k + j])));
        if (std::isfinite(a) && std::isfinite(b) && std::max(a, b) < 1e15)
          expect(std::fabs(a - b) <= 1e-3 * std::max(1.0, b), "vocabulary: an ADC distance differs from the decoded word's");
      }
  }
}

}  // namespace changedet::fuzz
