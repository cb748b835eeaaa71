// Vocabulary files as their own artefact (issue #16): 8-bit and float32 encodings, the
// process-wide sharing by content hash, maps that reference their vocabulary instead of
// storing it (round trip, lookup beside the map, hash mismatch, missing file), the old
// layout, and what 8-bit centroids cost in loop-closure localization on the simulator.
#include <filesystem>
#include <fstream>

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
  auto future = bytes;
  future[0] = 4;
  CHECK_THROWS_WITH(Vocabulary::from_bytes(future.data(), future.size(), "map.cdmap: section 'bolcf.vocabulary'"),
                    Catch::Contains("map.cdmap") && Catch::Contains("layout version 4") && Catch::Contains("newer"));
}

TEST_CASE("vocabulary file: 8-bit words give the float top-1 on the simulator's loop closures") {
  // The facade's loop (320x240, ~1.6 laps, tasks with exclusion 60). One vocabulary trained
  // on the map's frames, stored as float32 and as uint8; each map indexed with its own file.
  const std::string& dataset = test::facade_dataset();
  const auto seq = Sequence::Open(dataset);
  const eval::TaskSet tasks = eval::TaskSet::Read(dataset + "/tasks.json");
  REQUIRE(tasks.tasks.size() >= 5);
  const std::string dir = test::temp_dir("vocabulary_file_top1");
  const BolcfOptions opts = loop_options();
  auto ex = LocalFeatureExtractor::Create(opts.features);
  const Vocabulary trained = train_vocabulary(*seq, *ex, opts.vocabulary);
  save_vocabulary_file(dir + "/f.vocab", trained, opts.features, VocabularyEncoding::Float32);
  save_vocabulary_file(dir + "/q.vocab", trained, opts.features, VocabularyEncoding::Uint8);
  const BolcfLocalizer lf = BolcfLocalizer::build(*seq, opts, open_vocabulary_file(dir + "/f.vocab"));
  const BolcfLocalizer lq = BolcfLocalizer::build(*seq, opts, open_vocabulary_file(dir + "/q.vocab"));
  int same = 0, correct_f = 0, correct_q = 0;
  const auto correct = [&](int frame, const eval::Task& t) {
    const Pose& qp = t.query_pose ? *t.query_pose : *seq->frame(static_cast<std::size_t>(t.query_frame)).pose;
    return (seq->frame(static_cast<std::size_t>(frame)).pose->center() - qp.center()).norm() <= 10.0;
  };
  for (const auto& t : tasks.tasks) {
    const cv::Mat img = read_image_file(dataset + "/" + t.query, 1);
    QueryOptions q;
    q.exclude_frame = t.query_frame;
    q.exclusion = tasks.exclusion;
    const auto a = lf.localize(img, q), b = lq.localize(img, q);
    REQUIRE(!a.empty());
    REQUIRE(!b.empty());
    same += a[0].frame == b[0].frame;
    correct_f += correct(a[0].frame, t);
    correct_q += correct(b[0].frame, t);
  }
  const int n = static_cast<int>(tasks.tasks.size());
  WARN("loop closures: " << n << " queries, top-1 correct float " << correct_f << ", uint8 " << correct_q
                         << ", same top-1 frame " << same);
  // Tolerance: the top-1 correctness differs by at most one query in 20 (and at most one
  // query overall on small sets); the top-1 frame itself is the same in >= 80 % (near-ties
  // between neighbouring frames may swap).
  CHECK(std::abs(correct_f - correct_q) <= std::max(1, n / 20));
  CHECK(same * 5 >= n * 4);
}
