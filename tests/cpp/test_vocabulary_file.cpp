// Vocabulary files as their own artefact (issue #16): 8-bit and float32 encodings, the
// process-wide sharing by content hash, maps that reference their vocabulary instead of
// storing it (round trip, lookup beside the map, hash mismatch, missing file), the old
// layout, and what 8-bit centroids cost in loop-closure localization on the simulator.
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>

#include "changedet/bolcf.hpp"
#include "changedet/evaluation.hpp"
#include "facade_fixture.hpp"
#include "test_util.hpp"

using namespace changedet;
namespace fs = std::filesystem;

namespace {

// RootSIFT-like random descriptors (non-negative, unit length), n x d.
cv::Mat random_descriptors(int n, int d, std::uint64_t seed) {
  cv::Mat m(n, d, CV_32F);
  cv::RNG rng(seed);
  rng.fill(m, cv::RNG::UNIFORM, 0.0, 1.0);
  for (int i = 0; i < n; ++i) {
    cv::Mat r = m.row(i);
    cv::pow(r, 3.0, r);
    r /= cv::norm(r);
  }
  return m;
}

Vocabulary small_vocabulary(int words = 300, std::uint64_t seed = 1) {
  VocabularyOptions o;
  o.words = words;
  o.branching = 8;
  o.max_node_samples = 2000;
  o.seed = seed;
  return Vocabulary::train(random_descriptors(3000, 128, 77), o);
}

std::string message_of(const std::function<void()>& fn) {
  try {
    fn();
  } catch (const std::exception& e) {
    return e.what();
  }
  return "";
}

// Small extractor options, so a map of the facade's loop builds in seconds.
BolcfOptions loop_options() {
  BolcfOptions o;
  o.vocabulary.words = 4096;
  return o;
}

}  // namespace

TEST_CASE("vocabulary file: 8-bit centroids are within half a step of the float ones, files ~3.5x smaller") {
  const Vocabulary v = small_vocabulary();
  const std::string dir = test::temp_dir("vocabulary_file_enc");
  const LocalFeatureOptions f;
  const std::uint64_t h8 = save_vocabulary_file(dir + "/v8.vocab", v, f);  // the default: uint8
  const std::uint64_t h32 = save_vocabulary_file(dir + "/v32.vocab", v, f, VocabularyEncoding::Float32);
  CHECK(h8 != h32);
  const Vocabulary q = load_vocabulary_file(dir + "/v8.vocab");
  const Vocabulary e = load_vocabulary_file(dir + "/v32.vocab");
  CHECK(q.encoding() == VocabularyEncoding::Uint8);
  CHECK(e.encoding() == VocabularyEncoding::Float32);
  CHECK(q.file().hash == h8);
  CHECK(e.file().hash == h32);
  REQUIRE(q.size() == v.size());
  REQUIRE(e.size() == v.size());
  // float32: lossless; uint8: every value within half its word's step (range / 255 / 2).
  CHECK(cv::norm(e.exemplars(), v.exemplars(), cv::NORM_INF) == 0);
  double worst = 0;
  for (int w = 0; w < v.size(); ++w) {
    double lo, hi;
    cv::minMaxLoc(v.exemplars().row(w), &lo, &hi);
    const double err = cv::norm(q.exemplars().row(w), v.exemplars().row(w), cv::NORM_INF);
    worst = std::max(worst, err / ((hi - lo) / 255.0));
  }
  CHECK(worst <= 0.5001);
  // Words keep encoding to themselves after quantization (nearly always: a word's own
  // exemplar moved by at most half a step).
  int own = 0;
  for (int w = 0; w < q.size(); ++w) own += q.encode(q.exemplars().ptr<float>(w)) == static_cast<std::uint32_t>(w);
  CHECK(own >= q.size() * 95 / 100);
  const auto b8 = fs::file_size(dir + "/v8.vocab"), b32 = fs::file_size(dir + "/v32.vocab");
  WARN("vocabulary of " << v.size() << " words, 128-D: uint8 file " << b8 << " bytes, float32 " << b32);
  CHECK(b8 * 3 < b32);
  // The 8-bit layout re-encodes to the same words (idempotent quantization).
  const auto again = q.to_bytes(VocabularyEncoding::Uint8);
  const Vocabulary q2 = Vocabulary::from_bytes(again.data(), again.size(), "again");
  CHECK(cv::norm(q2.exemplars(), q.exemplars(), cv::NORM_INF) <= 1e-6);
}

TEST_CASE("vocabulary file: one shared copy per content hash, float32 used in place from the mapping") {
  const std::string dir = test::temp_dir("vocabulary_file_share");
  const Vocabulary v = small_vocabulary(200, 3);
  save_vocabulary_file(dir + "/a.vocab", v, LocalFeatureOptions{}, VocabularyEncoding::Float32);
  fs::copy_file(dir + "/a.vocab", dir + "/copy.vocab", fs::copy_options::overwrite_existing);
  auto a = open_vocabulary_file(dir + "/a.vocab");
  auto b = open_vocabulary_file(dir + "/a.vocab");
  auto c = open_vocabulary_file(dir + "/copy.vocab");
  CHECK(a == b);
  CHECK(a == c);  // same content, same hash: the same words in memory
  CHECK(a->exemplars().u == nullptr);  // not owned by the Mat: a view of the mapped file
  CHECK(cv::norm(a->exemplars(), v.exemplars(), cv::NORM_INF) == 0);
  a.reset();
  b.reset();
  c.reset();
  // All holders gone: the next open maps and reads the file again (weak cache).
  save_vocabulary_file(dir + "/a.vocab", small_vocabulary(200, 4), LocalFeatureOptions{}, VocabularyEncoding::Float32);
  auto d = open_vocabulary_file(dir + "/a.vocab");
  CHECK(d->file().hash == vocabulary_file_ref(dir + "/a.vocab").hash);
  CHECK(d->file().hash != vocabulary_file_ref(dir + "/copy.vocab").hash);
  // A file that is not a vocabulary file: a clear error naming it.
  MapFileWriter w;
  w.add_section("meta", {'{', '}'});
  w.write(dir + "/not.vocab");
  CHECK_THROWS_WITH(open_vocabulary_file(dir + "/not.vocab"), Catch::Contains("not.vocab") && Catch::Contains("bolcf.vocabulary"));
}

TEST_CASE("vocabulary file: a map referencing its vocabulary round-trips, mismatch and missing file name both") {
  const std::string& dataset = test::facade_dataset();
  const auto seq = Sequence::Open(dataset);
  const std::string dir = test::temp_dir("vocabulary_file_ref");
  const std::string other = test::temp_dir("vocabulary_file_ref_other");
  const BolcfOptions opts = loop_options();
  auto ex = LocalFeatureExtractor::Create(opts.features);
  const Vocabulary trained = train_vocabulary(*seq, *ex, opts.vocabulary);
  save_vocabulary_file(dir + "/city.vocab", trained, opts.features);
  auto vocab = open_vocabulary_file(dir + "/city.vocab");
  const BolcfLocalizer loc = BolcfLocalizer::build(*seq, opts, vocab);
  MapFileWriter w;
  loc.save(w);
  w.write(dir + "/route.map");
  const MapFileReader r(dir + "/route.map");
  CHECK_FALSE(r.has_section("bolcf.vocabulary"));  // the words are not in the map
  MapVocabularyRef ref;
  REQUIRE(MapVocabularyRef::read(r, ref));
  CHECK(ref.hash == vocab->file().hash);
  CHECK(ref.file_name == "city.vocab");
  CHECK(ref.words == vocab->size());
  CHECK(r.file_size() < 2048 * seq->size());

  // Found beside the map, the same object the build used, same answers.
  const BolcfLocalizer back = BolcfLocalizer::load(r);
  CHECK(&back.vocabulary() == vocab.get());
  for (std::size_t i : {std::size_t(5), seq->size() / 2}) {
    const cv::Mat img = seq->load_image(i);
    const auto x = loc.localize(img), y = back.localize(img);
    REQUIRE(x.size() == y.size());
    for (std::size_t k = 0; k < x.size(); ++k) {
      CHECK(x[k].frame == y[k].frame);
      CHECK(x[k].distance == y[k].distance);
    }
  }
  // The map moved without its vocabulary: not found, a message saying how to give it.
  fs::copy_file(dir + "/route.map", other + "/route.map", fs::copy_options::overwrite_existing);
  fs::remove(other + "/city.vocab");
  const MapFileReader moved(other + "/route.map");
  const std::string missing = message_of([&] { BolcfLocalizer::load(moved); });
  CHECK_THAT(missing, Catch::Contains("city.vocab") && Catch::Contains("--vocabulary") &&
                         Catch::Contains(hash_hex(ref.hash)) && Catch::Contains(other + "/route.map"));
  // ... given by path, it loads.
  CHECK(BolcfLocalizer::load(moved, dir + "/city.vocab").index().size() == seq->size());
  // Another vocabulary beside it (the same words as float32: another file, another hash):
  // the error names the map, both files and both hashes.
  save_vocabulary_file(other + "/city.vocab", trained, opts.features, VocabularyEncoding::Float32);
  const std::string wrong = hash_hex(vocabulary_file_ref(other + "/city.vocab").hash);
  REQUIRE(wrong != hash_hex(ref.hash));
  const std::string mismatch = message_of([&] { BolcfLocalizer::load(moved); });
  CHECK_THAT(mismatch, Catch::Contains(other + "/route.map") && Catch::Contains(other + "/city.vocab") &&
                           Catch::Contains(hash_hex(ref.hash)) && Catch::Contains(wrong));
  // The same with the wrong file given by path.
  CHECK_THROWS_WITH(BolcfLocalizer::load(r, other + "/city.vocab"),
                    Catch::Contains(dir + "/route.map") && Catch::Contains(other + "/city.vocab") && Catch::Contains(wrong));
  // A map holding its own words ignores a given vocabulary file.
  const BolcfLocalizer own(LocalFeatureExtractor::Create(opts.features), std::make_shared<const Vocabulary>(small_vocabulary()));
  MapFileWriter ow;
  own.save(ow);
  ow.write(dir + "/own.map");
  const MapFileReader orr(dir + "/own.map");
  CHECK(orr.has_section("bolcf.vocabulary"));
  CHECK(BolcfLocalizer::load(orr, other + "/city.vocab").vocabulary().size() == own.vocabulary().size());
}

TEST_CASE("vocabulary file: the old layout (1) still loads, re-saves as it was, and names newer layouts") {
  // A layout-1 section as changedet wrote it before: root with 3 leaves, D = 4.
  ByteWriter w;
  w.put_u32(1);
  w.put_i32(4);
  w.put_u64(4);
  w.put_i32(1), w.put_i32(3);
  for (int i = 0; i < 3; ++i) w.put_i32(-1), w.put_i32(0);
  cv::Mat c = (cv::Mat_<float>(4, 4) << 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 1);
  w.put_mat(c);
  const auto bytes = w.take();
  const Vocabulary v = Vocabulary::from_bytes(bytes.data(), bytes.size(), "old");
  CHECK(v.size() == 3);
  CHECK(v.encode(c.ptr<float>(3)) == 2u);
  CHECK(v.to_bytes() == bytes);  // word numbers follow its node order: it keeps layout 1
  CHECK_THROWS_WITH(v.to_bytes(VocabularyEncoding::Uint8), Catch::Contains("re-train"));
  CHECK_THROWS_WITH(v.to_bytes(VocabularyEncoding::Pq16), Catch::Contains("re-train"));
  auto future = bytes;
  future[0] = 5;
  CHECK_THROWS_WITH(Vocabulary::from_bytes(future.data(), future.size(), "map.cdmap: section 'bolcf.vocabulary'"),
                    Catch::Contains("map.cdmap") && Catch::Contains("layout version 5") && Catch::Contains("newer"));
  // A word naming a first child: not what changedet wrote (it would not be written back as read).
  auto odd = bytes;
  odd[16 + 8] = 7;  // node 1 (a word): first child 7
  CHECK_THROWS_WITH(Vocabulary::from_bytes(odd.data(), odd.size(), "old"), Catch::Contains("node 1 is a word"));
}

TEST_CASE("vocabulary file: pq16 / pq32 round trip (bytes -> file -> mapping) keeps the nearest words and the codes") {
  // 3,000 words: above Vocabulary::kExactNearestWordsBelow, so the tree search is used.
  VocabularyOptions o;
  o.words = 3000;
  o.branching = 16;
  o.max_node_samples = 4000;
  VocabularyStats st;
  const Vocabulary v = Vocabulary::train(random_descriptors(6000, 128, 5), o, &st);
  REQUIRE(v.size() > Vocabulary::kExactNearestWordsBelow);
  const std::string dir = test::temp_dir("vocabulary_file_pq");
  const cv::Mat probes = random_descriptors(40, 128, 9);
  cv::Mat near(100, 128, CV_32F);
  {
    cv::RNG rng(10);
    for (int i = 0; i < near.rows; ++i) {
      cv::Mat noise(1, 128, CV_32F);
      rng.fill(noise, cv::RNG::NORMAL, 0, 0.01);
      cv::Mat r = near.row(i);
      r = v.exemplars().row((i * 29) % v.size()) + noise;
      r /= cv::norm(r);
    }
  }
  int found_float = 0;
  {
    std::vector<std::uint32_t> wa;
    std::vector<float> da;
    v.nearest_words(near, 1, 512, wa, da, WordSearch::VocabularyTree);
    for (int i = 0; i < near.rows; ++i) {
      double best = 1e300;
      for (int w = 0; w < v.size(); ++w) best = std::min(best, cv::norm(near.row(i), v.exemplars().row(w)));
      found_float += best == Approx(da[static_cast<std::size_t>(i)]).epsilon(1e-5);
    }
  }
  double err16 = 0, err32 = 0;
  for (const VocabularyEncoding enc : {VocabularyEncoding::Pq16, VocabularyEncoding::Pq32}) {
    const int m = enc == VocabularyEncoding::Pq16 ? 16 : 32;
    const auto bytes = v.to_bytes(enc);
    // Layout 4: header, u16 children a node, padding, u16 M, u16 256, 256 x D floats, M bytes a node.
    const std::size_t nodes = static_cast<std::size_t>(st.nodes);
    CHECK(bytes.size() == (16 + 2 * nodes + 3) / 4 * 4 + 4 + 256 * 128 * 4 + nodes * m);
    CHECK(v.to_bytes(enc) == bytes);  // deterministic training
    const Vocabulary mem = Vocabulary::from_bytes(bytes.data(), bytes.size(), "mem");
    CHECK(mem.encoding() == enc);
    CHECK(mem.pq_subvectors() == m);
    CHECK(mem.bound_projection().basis.empty());
    const std::string file = dir + "/" + to_string(enc) + ".vocab";
    CHECK(save_vocabulary_file(file, v, LocalFeatureOptions{}, enc) == fnv1a64(bytes.data(), bytes.size()));
    const auto mapped = open_vocabulary_file(file);
    REQUIRE(mapped->encoding() == enc);
    REQUIRE(mapped->size() == v.size());
    // The same codes, words and distances from the mapping as from the bytes in memory.
    for (int w = 0; w < v.size(); w += 97) CHECK(std::memcmp(mapped->pq_codes(w), mem.pq_codes(w), m) == 0);
    CHECK(mapped->encode(probes) == mem.encode(probes));
    for (const WordSearch ws : {WordSearch::VocabularyTree, WordSearch::Flann}) {
      std::vector<std::uint32_t> wa, wb;
      std::vector<float> da, db;
      mapped->nearest_words(probes, 16, 512, wa, da, ws);
      mem.nearest_words(probes, 16, 512, wb, db, ws);
      if (ws == WordSearch::VocabularyTree) {  // (Debian's FLANN seeds its trees from std::random_device)
        CHECK(wa == wb);
        CHECK(da == db);
      }
      // ADC distances are the distances to the decoded words.
      for (std::size_t i = 0; i < wa.size(); ++i)
        CHECK(da[i] == Approx(cv::norm(probes.row(static_cast<int>(i / 16)), mapped->exemplars().row(static_cast<int>(wa[i]))))
                           .epsilon(1e-4));
    }
    // Descriptors near words (as query features are): the tree search (best-bin-first, 512
    // checks) finds the ADC-nearest word about as often as it finds the nearest float word.
    const cv::Mat tables = mapped->pq_tables(near);
    std::vector<std::uint32_t> wa;
    std::vector<float> da;
    mapped->nearest_words(near, 1, 512, wa, da, WordSearch::VocabularyTree);
    int found = 0;
    for (int i = 0; i < near.rows; ++i) {
      float best = std::numeric_limits<float>::max();
      for (int w = 0; w < v.size(); ++w) best = std::min(best, mapped->pq_distance_sqr(tables.ptr<float>(i), w));
      found += std::sqrt(best) == Approx(da[static_cast<std::size_t>(i)]).epsilon(1e-6);
    }
    WARN(to_string(enc) << ": the tree search found the nearest word of " << found << " of " << near.rows
                        << " descriptors near words (float words: " << found_float << ")");
    CHECK(found >= found_float - near.rows / 10);
    // Re-saving writes the same codebook and codes: the same file, the same hash.
    const std::string again = dir + "/again.vocab";
    CHECK(save_vocabulary_file(again, *mapped, LocalFeatureOptions{}, enc) == mapped->file().hash);
    // Decoded to float32: the decoded words, exactly.
    const auto f32 = mapped->to_bytes(VocabularyEncoding::Float32);
    CHECK(cv::norm(Vocabulary::from_bytes(f32.data(), f32.size(), "f32").exemplars(), mapped->exemplars(), cv::NORM_INF) == 0);
    // Quantization error of the words relative to their length.
    double err = 0;
    for (int w = 0; w < v.size(); ++w)
      err += cv::norm(mapped->exemplars().row(w), v.exemplars().row(w)) / cv::norm(v.exemplars().row(w));
    (m == 16 ? err16 : err32) = err / v.size();
  }
  WARN("3,000 random unit 128-D words: mean relative quantization error pq16 " << err16 << ", pq32 " << err32);
  CHECK(err32 < err16);
  CHECK(err16 < 0.5);
  // A vocabulary of fewer than 256 rows per sub-space is coded without loss.
  const Vocabulary tiny = small_vocabulary(40);
  const auto tb = tiny.to_bytes(VocabularyEncoding::Pq16);
  CHECK(cv::norm(Vocabulary::from_bytes(tb.data(), tb.size(), "tiny").exemplars(), tiny.exemplars(), cv::NORM_INF) == 0);
}

TEST_CASE("vocabulary file: damaged pq files give errors naming the problem") {
  const Vocabulary v = small_vocabulary(60);
  const auto bytes = v.to_bytes(VocabularyEncoding::Pq16);
  const auto message = [](std::vector<std::uint8_t> b) {
    return message_of([&] { Vocabulary::from_bytes(b.data(), b.size(), "city.vocab: section 'bolcf.vocabulary'"); });
  };
  // Where the codebook header sits: after the u16 children counts, padded to 4 bytes.
  ByteReader r(bytes.data(), bytes.size(), "probe");
  r.get_u32(), r.get_i32();
  const std::size_t nodes = r.get_u64();
  const std::size_t at = (16 + 2 * nodes + 3) / 4 * 4;
  REQUIRE(bytes[at] == 16);
  // Truncated (codes missing), or trailing bytes.
  auto b = bytes;
  b.resize(b.size() - 5);
  CHECK_THAT(message(b), Catch::Contains("city.vocab") && Catch::Contains("codebook and codes") && Catch::Contains("expected"));
  b = bytes;
  b.push_back(0);
  CHECK_THAT(message(b), Catch::Contains("codebook and codes"));
  b = bytes;
  b.resize(at + 1);
  CHECK_THAT(message(b), Catch::Contains("city.vocab") && Catch::Contains("truncated"));
  // Bad codebook sizes: sub-vectors, centroids, more sub-vectors than dimensions.
  b = bytes;
  b[at] = 12;
  CHECK_THAT(message(b), Catch::Contains("12 sub-vectors") && Catch::Contains("16 or 32"));
  b = bytes;
  b[at + 2] = 128, b[at + 3] = 0;
  CHECK_THAT(message(b), Catch::Contains("128 centroids") && Catch::Contains("256 expected"));
  // A non-finite codebook value.
  b = bytes;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::memcpy(&b[at + 4 + 4 * 300], &nan, 4);
  CHECK_THAT(message(b), Catch::Contains("codebook value 300") && Catch::Contains("dimension 1"));
  // Too few dimensions for the sub-vectors, at saving and at reading.
  VocabularyOptions o;
  o.words = 8;
  o.branching = 4;
  const Vocabulary d8 = Vocabulary::train(random_descriptors(100, 8, 3), o);
  CHECK_THROWS_WITH(d8.to_bytes(VocabularyEncoding::Pq16), Catch::Contains("pq16") && Catch::Contains("at least 16 dimensions"));
  b = d8.to_bytes(VocabularyEncoding::Float32);
  b[0] = 4;
  CHECK_THROWS_AS(Vocabulary::from_bytes(b.data(), b.size(), "d8"), IoError);
  // A truncated file: the container says so, naming the file.
  const std::string dir = test::temp_dir("vocabulary_file_pq_bad");
  save_vocabulary_file(dir + "/city.vocab", v, LocalFeatureOptions{}, VocabularyEncoding::Pq16);
  fs::resize_file(dir + "/city.vocab", fs::file_size(dir + "/city.vocab") - 100);
  CHECK_THROWS_WITH(open_vocabulary_file(dir + "/city.vocab"), Catch::Contains("city.vocab") && Catch::Contains("truncated"));
  // Unknown encodings name the known ones.
  CHECK_THROWS_WITH(vocabulary_encoding_from_string("pq8"), Catch::Contains("pq16") && Catch::Contains("pq32"));
  CHECK(vocabulary_encoding_from_string("pq16") == VocabularyEncoding::Pq16);
}

TEST_CASE("vocabulary file: 8-bit and pq16 words give the float top-1 on the simulator's loop closures") {
  // The facade's loop (320x240, ~1.6 laps, tasks with exclusion 60). One vocabulary trained
  // on the map's frames, stored as float32, uint8 and pq16; each map indexed with its own file.
  const std::string& dataset = test::facade_dataset();
  const auto seq = Sequence::Open(dataset);
  const eval::TaskSet tasks = eval::TaskSet::Read(dataset + "/tasks.json");
  REQUIRE(tasks.tasks.size() >= 5);
  const std::string dir = test::temp_dir("vocabulary_file_top1");
  const BolcfOptions opts = loop_options();
  auto ex = LocalFeatureExtractor::Create(opts.features);
  const Vocabulary trained = train_vocabulary(*seq, *ex, opts.vocabulary);
  const VocabularyEncoding encodings[] = {VocabularyEncoding::Float32, VocabularyEncoding::Uint8, VocabularyEncoding::Pq16};
  std::vector<BolcfLocalizer> locs;
  for (const VocabularyEncoding e : encodings) {
    const std::string file = dir + "/" + to_string(e) + ".vocab";
    save_vocabulary_file(file, trained, opts.features, e);
    locs.push_back(BolcfLocalizer::build(*seq, opts, open_vocabulary_file(file)));
    REQUIRE(locs.back().vocabulary().encoding() == e);
  }
  const auto correct = [&](int frame, const eval::Task& t) {
    const Pose& qp = t.query_pose ? *t.query_pose : *seq->frame(static_cast<std::size_t>(t.query_frame)).pose;
    return (seq->frame(static_cast<std::size_t>(frame)).pose->center() - qp.center()).norm() <= 10.0;
  };
  int same[3] = {0, 0, 0}, near[3] = {0, 0, 0}, right[3] = {0, 0, 0};
  for (const auto& t : tasks.tasks) {
    const cv::Mat img = read_image_file(dataset + "/" + t.query, 1);
    QueryOptions q;
    q.exclude_frame = t.query_frame;
    q.exclusion = tasks.exclusion;
    std::vector<std::vector<QueryResult>> res;
    for (const auto& l : locs) {
      res.push_back(l.localize(img, q));
      REQUIRE(!res.back().empty());
    }
    for (int e = 0; e < 3; ++e) {
      same[e] += res[e][0].frame == res[0][0].frame;
      near[e] += std::abs(res[e][0].frame - res[0][0].frame) <= 2;
      right[e] += correct(res[e][0].frame, t);
    }
  }
  const int n = static_cast<int>(tasks.tasks.size());
  WARN("loop closures: " << n << " queries, top-1 correct float " << right[0] << ", uint8 " << right[1] << ", pq16 "
                         << right[2] << "; same top-1 frame as float: uint8 " << same[1] << ", pq16 " << same[2]
                         << "; within 2 frames of it: uint8 " << near[1] << ", pq16 " << near[2]);
  // Tolerance, for each quantized encoding: the top-1 correctness differs from the float
  // one's by at most one query in 20 (and at most one query overall on small sets); the
  // top-1 frame is within 2 frames of the float one's in >= 80 % (at 10 Hz neighbouring
  // frames are near-ties, which pq16's coarser words swap: the very same frame was 15/15
  // for uint8 and 10-13/15 for pq16, depending on how the map's frames were decoded).
  for (int e = 1; e < 3; ++e) {
    INFO(to_string(encodings[e]));
    CHECK(std::abs(right[0] - right[e]) <= std::max(1, n / 20));
    CHECK(near[e] * 10 >= n * 8);
    if (encodings[e] == VocabularyEncoding::Uint8) CHECK(same[e] * 10 >= n * 8);
  }
}
