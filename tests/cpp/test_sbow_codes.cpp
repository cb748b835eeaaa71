// Binary codes, the random projection and the exact Hamming K-NN.
#include <opencv2/features2d.hpp>
#include <random>

#include "changedet/sbow.hpp"
#include "test_util.hpp"

using namespace changedet;
using namespace changedet::sbow;

namespace {

BinaryCodes random_codes(int bits, std::size_t n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  BinaryCodes c(bits, n);
  for (std::size_t i = 0; i < n; ++i)
    for (int b = 0; b < bits; ++b) c.set_bit(i, b, rng() & 1);
  return c;
}

// Many ties: every code is one of `distinct` base codes with at most `flips` bits flipped.
BinaryCodes tied_codes(int bits, std::size_t n, int distinct, int flips, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  const BinaryCodes base = random_codes(bits, distinct, seed + 1);
  BinaryCodes c(bits, n);
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t s = rng() % distinct;
    for (int b = 0; b < bits; ++b) c.set_bit(i, b, base.bit(s, b));
    const int f = static_cast<int>(rng() % (flips + 1));
    for (int t = 0; t < f; ++t) {
      const int b = static_cast<int>(rng() % bits);
      c.set_bit(i, b, !c.bit(i, b));
    }
  }
  return c;
}

void require_equal(const KnnResult& a, const KnnResult& b) {
  REQUIRE(a.k == b.k);
  REQUIRE(a.queries == b.queries);
  REQUIRE(a.index == b.index);
  REQUIRE(a.distance == b.distance);
}

}  // namespace

TEST_CASE("BinaryCodes pack bits little-endian and round-trip through cv::Mat", "[sbow]") {
  BinaryCodes c(100, 3);
  REQUIRE(c.words() == 2);
  REQUIRE(c.size() == 3);
  c.set_bit(0, 0, true);
  c.set_bit(1, 64, true);
  c.set_bit(2, 99, true);
  REQUIRE(c.row(0)[0] == 1u);
  REQUIRE(c.row(1)[1] == 1u);
  REQUIRE(c.bit(2, 99));
  const cv::Mat m = c.to_mat();
  REQUIRE(m.cols == 13);
  REQUIRE(m.at<std::uint8_t>(0, 0) == 1);
  REQUIRE(m.at<std::uint8_t>(1, 8) == 1);
  REQUIRE(m.at<std::uint8_t>(2, 12) == 8);
  const BinaryCodes back = BinaryCodes::from_mat(m, 100);
  REQUIRE(back.data() == c.data());
  cv::Mat bad = m.clone();
  bad.at<std::uint8_t>(0, 12) = 0x80;  // bit 103 of a 100-bit code
  REQUIRE_THROWS_WITH(BinaryCodes::from_mat(bad, 100), Catch::Contains("beyond bit 99"));
  REQUIRE_THROWS_WITH(BinaryCodes::from_mat(m, 64), Catch::Contains("8 columns"));
  REQUIRE_THROWS_AS(BinaryCodes(0, 1), std::invalid_argument);
  REQUIRE_THROWS_AS(c.set_bit(3, 0, true), std::invalid_argument);
  BinaryCodes d(64, 1);
  REQUIRE_THROWS_WITH(c.append(d), Catch::Contains("64 bits onto codes of 100"));
  BinaryCodes e(100, 0);
  e.append(c);
  e.append(c);
  REQUIRE(e.size() == 6);
  REQUIRE(hamming(c, 0, c, 1) == 2);
  REQUIRE(hamming(e, 2, c, 2) == 0);
  REQUIRE_THROWS_AS(hamming(c, 0, d, 0), std::invalid_argument);
}

TEST_CASE("RandomProjection is seeded, Gaussian, and stored exactly", "[sbow]") {
  const RandomProjection p(128, 42), q(128, 42), r(128, 43);
  REQUIRE(p.matrix().rows == 128);
  REQUIRE(p.matrix().cols == 128);
  REQUIRE(cv::norm(p.matrix(), q.matrix(), cv::NORM_INF) == 0);
  REQUIRE(cv::norm(p.matrix(), r.matrix(), cv::NORM_INF) > 0);
  cv::Scalar mean, sd;
  cv::meanStdDev(p.matrix(), mean, sd);
  REQUIRE(std::abs(mean[0]) < 0.03);
  REQUIRE(sd[0] == Approx(1.0).epsilon(0.03));
  REQUIRE_THROWS_WITH(RandomProjection(8), Catch::Contains("bits (B)"));
  REQUIRE_THROWS_WITH(RandomProjection(512), Catch::Contains("512"));

  // Bits are the signs of P x.
  cv::Mat x(5, 128, CV_32F);
  cv::randu(x, 0, 1);
  const BinaryCodes c = p.project(x);
  REQUIRE(c.size() == 5);
  for (int i = 0; i < 5; ++i)
    for (int b = 0; b < 128; ++b) {
      const double v = p.matrix().row(b).dot(x.row(i));
      if (std::abs(v) > 1e-4) REQUIRE(c.bit(i, b) == (v > 0));
    }
  REQUIRE_THROWS_WITH(p.project(cv::Mat(2, 64, CV_32F, cv::Scalar(1))), Catch::Contains("128 columns"));
  cv::Mat nan = x.clone();
  nan.at<float>(1, 3) = std::numeric_limits<float>::quiet_NaN();
  REQUIRE_THROWS_WITH(p.project(nan), Catch::Contains("NaN"));
  REQUIRE(p.project(cv::Mat()).size() == 0);

  // Similar vectors get close codes (angle-preserving): a small perturbation flips few bits.
  cv::Mat y = x.clone();
  cv::Mat noise(5, 128, CV_32F);
  cv::randn(noise, 0, 0.01);
  y += noise;
  const BinaryCodes cy = p.project(y);
  for (int i = 0; i < 5; ++i) REQUIRE(hamming(c, i, cy, i) < 20);

  const auto bytes = p.serialize();
  const RandomProjection back = RandomProjection::deserialize(bytes.data(), bytes.size(), "test");
  REQUIRE(back.bits() == 128);
  REQUIRE(back.seed() == 42);
  REQUIRE(cv::norm(back.matrix(), p.matrix(), cv::NORM_INF) == 0);
  auto cut = bytes;
  cut.resize(cut.size() - 5);
  REQUIRE_THROWS_AS(RandomProjection::deserialize(cut.data(), cut.size(), "test"), IoError);
  auto ver = bytes;
  ver[0] = 9;
  REQUIRE_THROWS_WITH(RandomProjection::deserialize(ver.data(), ver.size(), "ctx"), Catch::Contains("ctx"));
}

TEST_CASE("hamming_knn equals brute force on random codes of every length", "[sbow]") {
  for (int bits : {16, 32, 64, 100, 128, 192, 256}) {
    const BinaryCodes q = random_codes(bits, 60, 1000 + bits), r = random_codes(bits, 700, 2000 + bits);
    for (int k : {1, 10, 33}) {
      INFO("bits " << bits << " k " << k);
      const KnnResult fast = hamming_knn(q, r, k), slow = hamming_knn_brute_force(q, r, k);
      require_equal(fast, slow);
      for (std::size_t i = 0; i < q.size(); ++i)
        for (int j = 1; j < k; ++j) REQUIRE(fast.distance[i * k + j - 1] <= fast.distance[i * k + j]);
    }
  }
}

TEST_CASE("hamming_knn equals brute force on adversarial, tie-heavy codes", "[sbow]") {
  SECTION("few distinct codes: thousands of exact ties") {
    const BinaryCodes q = tied_codes(128, 40, 3, 1, 5), r = tied_codes(128, 3000, 3, 1, 6);
    require_equal(hamming_knn(q, r, 10), hamming_knn_brute_force(q, r, 10));
  }
  SECTION("all references identical: order by index") {
    BinaryCodes r(64, 500), q = random_codes(64, 5, 9);
    const KnnResult a = hamming_knn(q, r, 10);
    require_equal(a, hamming_knn_brute_force(q, r, 10));
    for (int j = 0; j < 10; ++j) REQUIRE(a.index[j] == j);
  }
  SECTION("duplicates of the query: distance 0 ties") {
    BinaryCodes q = random_codes(256, 3, 11), r = random_codes(256, 50, 12);
    for (int t = 0; t < 20; ++t) r.append(q);
    require_equal(hamming_knn(q, r, 10), hamming_knn_brute_force(q, r, 10));
    const KnnResult a = hamming_knn(q, r, 10);
    for (int j = 0; j < 10; ++j) REQUIRE(a.distance[j] == 0);
  }
  SECTION("fewer references than k: -1 padding") {
    const BinaryCodes q = random_codes(32, 4, 1), r = random_codes(32, 3, 2);
    const KnnResult a = hamming_knn(q, r, 10);
    require_equal(a, hamming_knn_brute_force(q, r, 10));
    REQUIRE(a.index[2] >= 0);
    REQUIRE(a.index[3] == -1);
    REQUIRE(a.distance[9] == -1);
  }
  SECTION("no references, no queries") {
    const BinaryCodes q = random_codes(32, 4, 1), r(32, 0);
    const KnnResult a = hamming_knn(q, r, 10);
    REQUIRE(a.index == std::vector<int>(40, -1));
    REQUIRE(hamming_knn(r, q, 10).queries == 0);
  }
  SECTION("bad arguments") {
    const BinaryCodes q = random_codes(32, 4, 1), r = random_codes(64, 4, 2);
    REQUIRE_THROWS_WITH(hamming_knn(q, r, 10), Catch::Contains("32 bits"));
    REQUIRE_THROWS_WITH(hamming_knn(q, q, 0), Catch::Contains("k must be"));
  }
}

TEST_CASE("hamming_knn gives BFMatcher(NORM_HAMMING).knnMatch's neighbours", "[sbow]") {
  const BinaryCodes q = tied_codes(128, 50, 20, 6, 21), r = tied_codes(128, 2000, 20, 6, 22);
  const KnnResult a = hamming_knn(q, r, 10);
  cv::BFMatcher bf(cv::NORM_HAMMING);
  std::vector<std::vector<cv::DMatch>> m;
  bf.knnMatch(q.to_mat(), r.to_mat(), m, 10);
  REQUIRE(m.size() == q.size());
  for (std::size_t i = 0; i < m.size(); ++i) {
    REQUIRE(m[i].size() == 10);
    for (int j = 0; j < 10; ++j) {
      REQUIRE(static_cast<int>(m[i][j].distance) == a.distance[i * 10 + j]);
      REQUIRE(m[i][j].trainIdx == a.index[i * 10 + j]);
    }
  }
}
