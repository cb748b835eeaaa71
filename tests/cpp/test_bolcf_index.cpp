// BoLCF vocabulary (hierarchical k-means) and the NBNN index (exact and fast search).
#include <limits>
#include <map>
#include <random>
#include <thread>

#include <opencv2/core/hal/hal.hpp>

#include "changedet/bolcf.hpp"
#include "test_util.hpp"

using namespace changedet;

namespace {

// Clustered synthetic descriptors: `centers` Gaussian blobs in D dims.
cv::Mat blobs(int n, int dim, int centers, float spread, unsigned seed, cv::Mat* centres_out = nullptr) {
  cv::RNG rng(seed);
  cv::Mat c(centers, dim, CV_32F);
  rng.fill(c, cv::RNG::UNIFORM, 0, 1);
  cv::Mat out(n, dim, CV_32F);
  for (int i = 0; i < n; ++i) {
    cv::Mat noise(1, dim, CV_32F);
    rng.fill(noise, cv::RNG::NORMAL, 0, spread);
    out.row(i) = c.row(i % centers) + noise;
  }
  if (centres_out) *centres_out = c;
  return out;
}

// NBNN by its definition, straight from SPEC.md.
double nbnn(const cv::Mat& q, const std::vector<std::uint32_t>& words, const cv::Mat& ex) {
  double s = 0;
  for (int f = 0; f < q.rows; ++f) {
    double best = 1e300;
    for (auto w : words) best = std::min(best, cv::norm(q.row(f), ex.row(static_cast<int>(w))));
    s += best;
  }
  return s;
}

struct Fixture {
  std::shared_ptr<const Vocabulary> vocab;
  BolcfIndex index;
  std::vector<cv::Mat> images;  // descriptors per image
  static Fixture make(int n_images, int per_image) {
    const int dim = 32;
    cv::Mat train = blobs(6000, dim, 300, 0.02f, 7);
    VocabularyOptions vo;
    vo.words = 2000;
    vo.branching = 8;
    auto v = std::make_shared<const Vocabulary>(Vocabulary::train(train, vo));
    Fixture fx{v, BolcfIndex(v), {}};
    // Places: image i shows blobs i*3 .. i*3+per_image (overlapping neighbours).
    cv::Mat centres;
    blobs(1, dim, 300, 0, 7, &centres);
    cv::RNG rng(11);
    for (int i = 0; i < n_images; ++i) {
      cv::Mat d(per_image, dim, CV_32F);
      for (int j = 0; j < per_image; ++j) {
        cv::Mat noise(1, dim, CV_32F);
        rng.fill(noise, cv::RNG::NORMAL, 0, 0.02);
        d.row(j) = centres.row((i * 3 + j) % 300) + noise;
      }
      fx.images.push_back(d);
      fx.index.add_descriptors(i, d);
    }
    return fx;
  }
};

}  // namespace

TEST_CASE("Vocabulary: hierarchical k-means words, encoding, exemplars, save/load") {
  const cv::Mat train = blobs(5000, 16, 64, 0.01f, 3);
  VocabularyOptions o;
  o.words = 64;
  o.branching = 8;
  VocabularyStats st;
  const Vocabulary v = Vocabulary::train(train, o, &st);
  CHECK(v.size() <= 64);
  CHECK(v.size() >= 48);
  CHECK(st.words == v.size());
  CHECK(st.depth >= 2);
  CHECK(st.descriptors == 5000);
  CHECK(v.dimension() == 16);
  CHECK(v.exemplars().rows == v.size());
  // 64 tight blobs, 64 words: the quantisation error is about the blob noise, far below
  // the distance between blob centres (~1.6 in 16-D uniform).
  CHECK(st.mean_quantization_error < 0.3);
  // An exemplar encodes to its own word.
  int own = 0;
  for (int w = 0; w < v.size(); ++w) own += v.encode(v.exemplars().ptr<float>(w)) == static_cast<std::uint32_t>(w);
  CHECK(own == v.size());
  const auto codes = v.encode(train);
  REQUIRE(codes.size() == 5000);
  // Points of the same blob share their word.
  int agree = 0;
  for (int i = 64; i < 5000; ++i) agree += codes[i] == codes[i % 64];
  CHECK(agree > 0.95 * (5000 - 64));

  const auto bytes = v.to_bytes();
  const Vocabulary r = Vocabulary::from_bytes(bytes.data(), bytes.size(), "test");
  CHECK(r.size() == v.size());
  CHECK(r.encode(train) == codes);
  CHECK(cv::norm(r.exemplars(), v.exemplars(), cv::NORM_INF) == 0);
  const std::string file = test::temp_dir("bolcf_vocab") + "/v.cdmap";
  v.save_file(file);
  CHECK(Vocabulary::load_file(file).encode(train) == codes);

  // Corrupt or truncated bytes raise IoError naming the context.
  auto bad = bytes;
  bad.resize(bad.size() - 5);
  REQUIRE_THROWS_AS(Vocabulary::from_bytes(bad.data(), bad.size(), "ctx"), IoError);
  bad = bytes;
  bad[4 + 4 + 8] = 0x7f;  // root's first child far out of range
  REQUIRE_THROWS_WITH(Vocabulary::from_bytes(bad.data(), bad.size(), "ctx"), Catch::Contains("ctx"));
  MapFileWriter empty;
  empty.add_section("other", {1, 2, 3});
  empty.write(file);
  REQUIRE_THROWS_WITH(Vocabulary::load_file(file), Catch::Contains("bolcf.vocabulary"));
}

TEST_CASE("Vocabulary: bad input and options are rejected") {
  VocabularyOptions o;
  o.words = (1 << 20) + 1;
  REQUIRE_THROWS_WITH(o.check(), Catch::Contains("words"));
  o = VocabularyOptions();
  o.branching = 1;
  REQUIRE_THROWS_WITH(o.check(), Catch::Contains("branching"));
  REQUIRE_THROWS_AS(Vocabulary::train(cv::Mat(1, 8, CV_32F, cv::Scalar(0))), std::invalid_argument);
  REQUIRE_THROWS_AS(Vocabulary::train(cv::Mat(10, 8, CV_64F, cv::Scalar(0))), std::invalid_argument);
  cv::Mat nan(10, 4, CV_32F, cv::Scalar(0));
  nan.at<float>(3, 2) = std::numeric_limits<float>::quiet_NaN();
  REQUIRE_THROWS_WITH(Vocabulary::train(nan), Catch::Contains("NaN"));
  // Identical points cannot be split: one word, no endless loop.
  const Vocabulary one = Vocabulary::train(cv::Mat(50, 4, CV_32F, cv::Scalar(0.5)));
  CHECK(one.size() == 1);
  const Vocabulary v = Vocabulary::train(blobs(200, 4, 10, 0.01f, 1));
  REQUIRE_THROWS_WITH(v.encode(cv::Mat(3, 5, CV_32F, cv::Scalar(0))), Catch::Contains("dimension"));
  REQUIRE_THROWS_AS(Vocabulary().encode(cv::Mat(3, 4, CV_32F, cv::Scalar(0))), std::invalid_argument);
}

TEST_CASE("Vocabulary: nearest_words agrees with brute force") {
  const cv::Mat train = blobs(6000, 16, 3000, 0.05f, 5);
  VocabularyOptions o;
  o.words = 2500;
  const Vocabulary v = Vocabulary::train(train, o);
  REQUIRE(v.size() > Vocabulary::kExactNearestWordsBelow);  // the FLANN path
  const cv::Mat q = blobs(50, 16, 3000, 0.05f, 99);
  std::vector<std::uint32_t> w;
  std::vector<float> d;
  v.nearest_words(q, 5, 512, w, d);
  REQUIRE(w.size() == 250);
  int exact_first = 0;
  for (int i = 0; i < q.rows; ++i) {
    double best = 1e300;
    int arg = -1;
    for (int j = 0; j < v.size(); ++j) {
      const double dd = cv::norm(q.row(i), v.exemplars().row(j));
      if (dd < best) best = dd, arg = j;
    }
    exact_first += static_cast<int>(w[i * 5]) == arg;
    CHECK(d[i * 5] == Approx(cv::norm(q.row(i), v.exemplars().row(static_cast<int>(w[i * 5])))).epsilon(1e-4));
    for (int k = 1; k < 5; ++k) CHECK(d[i * 5 + k] >= d[i * 5 + k - 1]);
  }
  CHECK(exact_first >= 48);
  REQUIRE_THROWS_AS(v.nearest_words(cv::Mat(2, 3, CV_32F, cv::Scalar(0)), 5, 32, w, d), std::invalid_argument);
}

TEST_CASE("Vocabulary: the vocabulary-tree word search agrees with brute force") {
  const cv::Mat train = blobs(6000, 16, 3000, 0.05f, 5);
  VocabularyOptions o;
  o.words = 2500;
  const Vocabulary v = Vocabulary::train(train, o);
  REQUIRE(v.size() > Vocabulary::kExactNearestWordsBelow);
  const cv::Mat q = blobs(50, 16, 3000, 0.05f, 99);
  const int k = 8;
  std::map<int, int> exact_at;  // checks -> queries whose first word is the exact 1-NN
  for (int checks : {1, 512}) {
    std::vector<std::uint32_t> w;
    std::vector<float> d;
    v.nearest_words(q, k, checks, w, d, WordSearch::VocabularyTree);
    REQUIRE(w.size() == static_cast<std::size_t>(q.rows * k));  // k words even with 1 check
    int exact_first = 0;
    for (int i = 0; i < q.rows; ++i) {
      double best = 1e300;
      int arg = -1;
      for (int j = 0; j < v.size(); ++j) {
        const double dd = cv::norm(q.row(i), v.exemplars().row(j));
        if (dd < best) best = dd, arg = j;
      }
      exact_first += static_cast<int>(w[i * k]) == arg;
      for (int j = 0; j < k; ++j) {
        // Distances of the words returned are exact, ascending, words distinct.
        CHECK(d[i * k + j] == Approx(cv::norm(q.row(i), v.exemplars().row(static_cast<int>(w[i * k + j])))).epsilon(1e-4));
        if (j > 0) {
          CHECK(d[i * k + j] >= d[i * k + j - 1]);
          CHECK(w[i * k + j] != w[i * k + j - 1]);
        }
      }
    }
    exact_at[checks] = exact_first;
  }
  INFO("exact 1-NN for " << exact_at[1] << " of 50 with 1 check (one descent), " << exact_at[512] << " with 512");
  CHECK(exact_at[512] >= 48);
  CHECK(exact_at[1] < exact_at[512]);  // the search effort is what finds them
  std::vector<std::uint32_t> w;
  std::vector<float> d;
  REQUIRE_THROWS_AS(v.nearest_words(cv::Mat(2, 3, CV_32F, cv::Scalar(0)), 5, 32, w, d, WordSearch::VocabularyTree),
                    std::invalid_argument);
  QueryOptions qo;
  qo.tree_checks = 0;
  REQUIRE_THROWS_WITH(qo.check(), Catch::Contains("tree_checks"));
}

TEST_CASE("BolcfIndex: the bound-pruned exact distance equals the brute-force one bit for bit") {
  // 128-D like the default features, so the projected lower bounds are used.
  const int dim = 128;
  const cv::Mat train = blobs(6000, dim, 600, 0.05f, 21);
  VocabularyOptions vo;
  vo.words = 3000;
  auto v = std::make_shared<const Vocabulary>(Vocabulary::train(train, vo));
  const Vocabulary::BoundProjection& bp = v->bound_projection();
  REQUIRE(bp.basis.rows == Vocabulary::kBoundDims);
  REQUIRE(bp.projected.rows == v->size());
  // The basis is orthonormal, so projected distances never exceed full ones.
  cv::Mat gram = bp.basis * bp.basis.t();
  CHECK(cv::norm(gram, cv::Mat::eye(gram.size(), CV_32F), cv::NORM_INF) < 1e-5);
  BolcfIndex idx(v);
  std::mt19937 rng(4);
  for (int i = 0; i < 40; ++i) {
    std::vector<std::uint32_t> c(169);
    for (auto& x : c) x = rng() % v->size();
    idx.add(i, c);
  }
  const cv::Mat q = blobs(169, dim, 600, 0.05f, 77);
  const cv::Mat& ex = v->exemplars();
  for (int i = 0; i < 40; ++i) {
    double plain = 0;
    for (int f = 0; f < q.rows; ++f) {
      float best = std::numeric_limits<float>::max();
      for (auto w : idx.codes(static_cast<std::size_t>(i)))
        best = std::min(best, cv::hal::normL2Sqr_(q.ptr<float>(f), ex.ptr<float>(static_cast<int>(w)), dim));
      plain += std::sqrt(static_cast<double>(best));
    }
    REQUIRE(idx.distance(q, i) == plain);
  }
}

TEST_CASE("BolcfIndex: fast search with the vocabulary-tree word search finds the exact top-R") {
  const int dim = 128;
  cv::Mat centres;
  const cv::Mat train = blobs(9000, dim, 3000, 0.03f, 13, &centres);
  VocabularyOptions vo;
  vo.words = 3000;
  auto v = std::make_shared<const Vocabulary>(Vocabulary::train(train, vo));
  REQUIRE(v->size() > Vocabulary::kExactNearestWordsBelow);
  BolcfIndex idx(v);
  cv::RNG rng(17);
  const int per_image = 60;
  auto view = [&](int place) {  // image `place` sees blobs place*5 .. place*5 + per_image
    cv::Mat d(per_image, dim, CV_32F);
    for (int j = 0; j < per_image; ++j) {
      cv::Mat noise(1, dim, CV_32F);
      rng.fill(noise, cv::RNG::NORMAL, 0, 0.03);
      d.row(j) = centres.row((place * 5 + j) % 3000) + noise;
    }
    return d;
  };
  for (int i = 0; i < 300; ++i) idx.add_descriptors(i, view(i));
  double recall = 0;
  for (int t = 0; t < 10; ++t) {
    const int place = 13 + 29 * t;
    const cv::Mat q = view(place);
    QueryOptions exact;
    exact.exact = true;
    const auto ref = idx.query(q, exact);
    QueryStats st;
    const auto fast = idx.query(q, QueryOptions{}, &st);  // defaults: the tree search
    REQUIRE(fast.size() == 10);
    CHECK(fast[0].frame == ref[0].frame);
    CHECK(st.reranked <= 50);
    for (const auto& r : fast) CHECK(r.distance == idx.distance(q, r.frame));  // exact distances
    recall += BolcfIndex::recall(ref, fast) / 10;
  }
  INFO("recall of the exact top-10: " << recall);
  CHECK(recall >= 0.9);
}

TEST_CASE("BolcfIndex: exact NBNN equals the definition; fast search finds the exact top-R") {
  Fixture fx = Fixture::make(80, 40);
  REQUIRE(fx.index.size() == 80);
  const cv::Mat& ex = fx.vocab->exemplars();
  // Query = a noisy view of image 37.
  cv::RNG rng(5);
  cv::Mat q = fx.images[37].clone();
  cv::Mat noise(q.size(), CV_32F);
  rng.fill(noise, cv::RNG::NORMAL, 0, 0.02);
  q += noise;
  CHECK(fx.index.distance(q, 12) == Approx(nbnn(q, fx.index.codes(12), ex)).epsilon(1e-5));

  QueryOptions exact;
  exact.exact = true;
  QueryStats st;
  const auto ref = fx.index.query(q, exact, &st);
  REQUIRE(ref.size() == 10);
  CHECK(st.exact);
  CHECK(st.searched == 80);
  CHECK(ref[0].frame == 37);
  for (std::size_t i = 0; i < ref.size(); ++i) {
    CHECK(ref[i].distance == Approx(nbnn(q, fx.index.codes(static_cast<std::size_t>(ref[i].frame)), ex)).epsilon(1e-5));
    if (i > 0) CHECK(ref[i].distance >= ref[i - 1].distance);
  }
  // Brute-force check that these are the 10 smallest.
  std::vector<double> all;
  for (int i = 0; i < 80; ++i) all.push_back(nbnn(q, fx.index.codes(i), ex));
  std::sort(all.begin(), all.end());
  CHECK(ref.back().distance == Approx(all[9]).epsilon(1e-5));

  QueryStats fs;
  const auto fast = fx.index.query(q, QueryOptions{}, &fs);
  CHECK_FALSE(fs.exact);
  CHECK(fs.reranked < 80);
  CHECK(fs.bound_stop);
  CHECK(BolcfIndex::recall(ref, fast) == 1.0);
  for (std::size_t i = 0; i < fast.size(); ++i) CHECK(fast[i].distance == Approx(ref[i].distance));

  // Exclusion window and an extra mask.
  QueryOptions ex_opt;
  ex_opt.exclude_frame = 37;
  ex_opt.exclusion = 5;
  ex_opt.allowed = [](int f) { return f != 50; };
  for (bool e : {false, true}) {
    ex_opt.exact = e;
    QueryStats s2;
    const auto r2 = fx.index.query(q, ex_opt, &s2);
    CHECK(s2.searched == 80 - 11 - 1);
    for (const auto& x : r2) {
      CHECK(std::abs(x.frame - 37) > 5);
      CHECK(x.frame != 50);
    }
  }
  const auto masked = fx.index.query(q, 3, [](int f) { return f >= 70; });
  REQUIRE(masked.size() == 3);
  for (const auto& x : masked) CHECK(x.frame >= 70);
  // Everything excluded: no results.
  QueryOptions none;
  none.exclude_frame = 40;
  none.exclusion = 400;
  CHECK(fx.index.query(q, none).empty());
}

TEST_CASE("BolcfIndex: const queries from many threads agree") {
  Fixture fx = Fixture::make(60, 30);
  std::vector<std::vector<QueryResult>> expect(8), got(8);
  for (int t = 0; t < 8; ++t) expect[t] = fx.index.query(fx.images[t * 7], QueryOptions{});
  std::vector<std::thread> th;
  for (int t = 0; t < 8; ++t) th.emplace_back([&, t] { got[t] = fx.index.query(fx.images[t * 7], QueryOptions{}); });
  for (auto& x : th) x.join();
  for (int t = 0; t < 8; ++t) {
    REQUIRE(got[t].size() == expect[t].size());
    CHECK(got[t][0].frame == t * 7);
    for (std::size_t i = 0; i < got[t].size(); ++i) CHECK(got[t][i].frame == expect[t][i].frame);
  }
}

TEST_CASE("BolcfIndex: Rice-coded codes (layout 2), the 20-bit layout 1 of older maps, save/load, corrupt sections") {
  VocabularyOptions vo;
  vo.words = 1 << 20;
  // A large vocabulary of distinct points so that codes use all 20 bits.
  cv::Mat train(1 << 12, 4, CV_32F);
  cv::randu(train, 0, 1);
  auto v = std::make_shared<const Vocabulary>(Vocabulary::train(train, vo));
  REQUIRE(v->size() > 4000);
  BolcfIndex idx(v);
  std::mt19937 rng(3);
  for (int i = 0; i < 20; ++i) {
    std::vector<std::uint32_t> c(169);
    for (auto& x : c) x = rng() % v->size();
    idx.add(i * 2, c);
  }
  const auto bytes = idx.to_bytes();
  // bytes_per_image is what the section holds per image (after its 16-byte header), well
  // under the 20 bits a code of layout 1 (8 + 423 bytes for 169 codes).
  CHECK(idx.bytes_per_image() == Approx((bytes.size() - 16) / 20.0));
  CHECK(idx.bytes_per_image() < 0.6 * (8 + 169 * 20 / 8));
  // Layout 1, as maps before it hold it: frames and counts as i32/u32, codes at 20 bits.
  ByteWriter old;
  old.put_u32(1);
  old.put_u32(20);
  old.put_u32(static_cast<std::uint32_t>(v->size()));
  old.put_u64(idx.size());
  for (std::size_t i = 0; i < idx.size(); ++i) {
    const auto& c = idx.codes(i);
    old.put_i32(idx.frames()[i]);
    old.put_u32(static_cast<std::uint32_t>(c.size()));
    std::vector<std::uint8_t> packed((c.size() * 20 + 7) / 8, 0);
    std::size_t bit = 0;
    for (auto code : c)
      for (int b = 0; b < 20; ++b, ++bit)
        if (code >> b & 1u) packed[bit >> 3] |= static_cast<std::uint8_t>(1u << (bit & 7));
    old.put_bytes(packed.data(), packed.size());
  }
  const auto old_bytes = old.take();
  const BolcfIndex from_old = BolcfIndex::from_bytes(old_bytes.data(), old_bytes.size(), "old", v);
  REQUIRE(from_old.size() == idx.size());
  for (std::size_t i = 0; i < idx.size(); ++i) CHECK(from_old.codes(i) == idx.codes(i));
  CHECK(from_old.to_bytes() == bytes);  // re-saved in layout 2
  WARN("169 random codes of " << v->size() << " words: layout 2 " << idx.bytes_per_image() << " B/image, layout 1 "
                              << (old_bytes.size() - 20) / 20.0);
  const BolcfIndex back = BolcfIndex::from_bytes(bytes.data(), bytes.size(), "ctx", v);
  REQUIRE(back.size() == 20);
  for (std::size_t i = 0; i < 20; ++i) {
    CHECK(back.frames()[i] == idx.frames()[i]);
    CHECK(back.codes(i) == idx.codes(i));
  }
  const std::string file = test::temp_dir("bolcf_index") + "/m.cdmap";
  MapFileWriter w;
  idx.save(w);
  w.write(file);
  MapFileReader r(file);
  CHECK(BolcfIndex::load(r, v).codes(7) == idx.codes(7));
  auto bad = bytes;
  bad.resize(bad.size() - 3);
  REQUIRE_THROWS_AS(BolcfIndex::from_bytes(bad.data(), bad.size(), "ctx", v), IoError);
  // An index made for another vocabulary is refused.
  auto small = std::make_shared<const Vocabulary>(Vocabulary::train(blobs(100, 4, 5, 0.01f, 2)));
  REQUIRE_THROWS_WITH(BolcfIndex::from_bytes(bytes.data(), bytes.size(), "ctx", small), Catch::Contains("words"));
}

TEST_CASE("BolcfIndex: bad adds and queries name the value") {
  auto v = std::make_shared<const Vocabulary>(Vocabulary::train(blobs(300, 8, 20, 0.01f, 2)));
  BolcfIndex idx(v);
  idx.add(3, {0, 1, 1, 2});
  CHECK(idx.codes(0) == std::vector<std::uint32_t>{0, 1, 2});
  REQUIRE_THROWS_WITH(idx.add(3, {1}), Catch::Contains("frame 3"));
  REQUIRE_THROWS_WITH(idx.add(4, {}), Catch::Contains("no word codes"));
  REQUIRE_THROWS_WITH(idx.add(5, {static_cast<std::uint32_t>(v->size())}), Catch::Contains("word code"));
  REQUIRE_THROWS_WITH(idx.add(-1, {1}), Catch::Contains("negative"));
  REQUIRE_THROWS_WITH(idx.query(cv::Mat(2, 7, CV_32F, cv::Scalar(0))), Catch::Contains("CV_32F"));
  QueryOptions o;
  o.top_r = 0;
  REQUIRE_THROWS_WITH(idx.query(cv::Mat(2, 8, CV_32F, cv::Scalar(0)), o), Catch::Contains("top_r"));
  REQUIRE_THROWS_WITH(idx.distance(cv::Mat(2, 8, CV_32F, cv::Scalar(0)), 9), Catch::Contains("frame 9"));
  REQUIRE_THROWS_AS(BolcfIndex(nullptr), std::invalid_argument);
  CHECK(BolcfIndex::recall({{1, 0}, {2, 0}}, {{2, 0}, {5, 0}}) == 0.5);
  CHECK(BolcfIndex::recall({}, {}) == 1.0);
}
