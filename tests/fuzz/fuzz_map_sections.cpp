// Fuzz target: every section parser a map load runs, each on its own.
//
// Input: a list of map sections (fuzz::parse_section_list: u8 name length, name, u32 size,
// payload). The target writes them into a valid map container with fresh CRCs
// (MapFileWriter), so the fuzzed bytes reach the parsers, and runs every parser whose
// section is present, independently of the others:
//   motion_prior.vocabulary  MotionVocabulary::load / from_bytes, nearest-word queries
//   bolcf.vocabulary         Vocabulary::load / from_bytes (layouts 1-3), encode, nearest_words
//   bolcf.vocabulary_ref     MapVocabularyRef::from_bytes (a map's reference to its vocabulary file)
//   bolcf.index              BolcfIndex::load (with the input's vocabulary, else a small
//                            built-in one), exact and fast queries
//   bolcf.extractor          LocalFeatureOptions::from_json; a cheap dense extractor is run
//   sbow.projection/index/kf KeyframeStore and every keyframe's load (layouts 1 and 2; a
//                            layout 2 keyframe saved again gives its bytes back), RandomProjection
//   egomotion.odometry       load_odometry
//   image_difference.background  BackgroundModel::Read, evidence of a small image, change_blobs
//   sbow.calibration         ScoreCalibration::Read (layouts 1 and 2), round trip, false_alarm monotone and in (0, 1]
// Round trips are invariants: what a parser accepts, its writer must write back to the
// same bytes (or, where the parser normalises, to bytes that parse to the same value).
#include <cmath>
#include <cstring>

#include <opencv2/imgproc.hpp>

#include "changedet/bolcf.hpp"
#include "changedet/core.hpp"
#include "changedet/egomotion.hpp"
#include "changedet/image_difference.hpp"
#include "changedet/motion_prior.hpp"
#include "changedet/sbow.hpp"
#include "fuzz_util.hpp"
#include "fuzz_vocabulary.hpp"

namespace {

using namespace changedet;
using Bytes = std::vector<std::uint8_t>;

bool same(const Bytes& a, const std::uint8_t* b, std::size_t n) {
  return a.size() == n && (n == 0 || std::memcmp(a.data(), b, n) == 0);
}

// A few deterministic test vectors of dimension d.
cv::Mat probe_rows(int rows, int d) {
  cv::Mat m(rows, d, CV_32F);
  cv::RNG rng(12345);
  rng.fill(m, cv::RNG::UNIFORM, 0.0, 1.0);
  return m;
}

// A small fixed vocabulary (16 words, D = 8) for index sections given without one.
std::shared_ptr<const Vocabulary> builtin_vocabulary() {
  static const auto v = [] {
    VocabularyOptions o;
    o.words = 16;
    o.branching = 4;
    o.max_node_samples = 64;
    return std::make_shared<const Vocabulary>(Vocabulary::train(probe_rows(256, 8), o));
  }();
  return v;
}

// A small textured test image (gray, 96 x 72).
const cv::Mat& probe_image() {
  static const cv::Mat img = [] {
    cv::Mat m(72, 96, CV_8U);
    cv::RNG rng(7);
    rng.fill(m, cv::RNG::UNIFORM, 0, 256);
    cv::GaussianBlur(m, m, cv::Size(0, 0), 1.5);
    cv::rectangle(m, cv::Rect(20, 15, 30, 25), cv::Scalar(250), cv::FILLED);
    cv::circle(m, cv::Point(70, 45), 12, cv::Scalar(10), cv::FILLED);
    return m;
  }();
  return img;
}

void fuzz_motion_vocabulary(const MapFileReader& r, const Bytes& bytes) {
  const MotionVocabulary v = MotionVocabulary::load(r);
  const MotionVocabulary direct = MotionVocabulary::from_bytes(bytes.data(), bytes.size(), "direct");
  fuzz::expect(direct.size() == v.size(), "motion vocabulary: load and from_bytes disagree");
  fuzz::expect(same(v.to_bytes(), bytes.data(), bytes.size()), "motion vocabulary: to_bytes does not round-trip");
  for (int w : {1, 640, 4096}) {
    const double t = v.threshold_px(w);
    fuzz::expect(std::isfinite(t) && t > 0, "motion vocabulary: threshold not a positive number");
    int word = -2;
    const double d = v.nearest_distance(MotionFeature(10.f, 20.f, 30.f, 40.f), w, &word);
    fuzz::expect(v.empty() ? (word == -1 && std::isinf(d)) : (word >= 0 && word < static_cast<int>(v.size()) && d >= 0),
                 "motion vocabulary: nearest word out of range");
    v.is_anomalous(1.f, 2.f, 3.f, 4.f, w);
  }
}

std::shared_ptr<const Vocabulary> fuzz_vocabulary(const MapFileReader& r, const Bytes& bytes) {
  auto v = std::make_shared<const Vocabulary>(Vocabulary::load(r));
  fuzz::check_vocabulary(*v, bytes, probe_rows(3, v->dimension()));
  return v;
}

void fuzz_index(const MapFileReader& r, std::shared_ptr<const Vocabulary> vocab) {
  const BolcfIndex idx = BolcfIndex::load(r, vocab);
  const Bytes b = idx.to_bytes();
  const BolcfIndex again = BolcfIndex::from_bytes(b.data(), b.size(), "round trip", vocab);
  fuzz::expect(again.to_bytes() == b, "index: to_bytes/from_bytes is not idempotent");
  if (idx.size() == 0) return;
  const cv::Mat q = probe_rows(4, vocab->dimension());
  for (bool exact : {true, false}) {
    QueryOptions o;
    o.exact = exact;
    o.top_r = 3;
    const auto res = idx.query(q, o);
    fuzz::expect(res.size() <= std::min<std::size_t>(3, idx.size()), "index: more results than asked");
    for (std::size_t i = 0; i < res.size(); ++i) {
      fuzz::expect(std::find(idx.frames().begin(), idx.frames().end(), res[i].frame) != idx.frames().end(),
                   "index: result frame not in the index");
      fuzz::expect(i == 0 || res[i - 1].distance <= res[i].distance, "index: results not sorted");
    }
  }
}

void fuzz_extractor(const Bytes& bytes) {
  const std::string text(bytes.begin(), bytes.end());
  LocalFeatureOptions o;
  try {
    o = LocalFeatureOptions::from_json(Json::parse(text, "bolcf.extractor"));
  } catch (const std::invalid_argument&) {
    return;
  }
  const LocalFeatureOptions again = LocalFeatureOptions::from_json(Json::parse(o.to_json().dump()));
  fuzz::expect(again.to_json().dump() == o.to_json().dump(), "extractor options: JSON does not round-trip");
  // Run the built-in extractor when it is cheap (the dnn type would read a model file).
  if (o.type != "dense_rootsift" || o.grid_cols * o.grid_rows > 1024 || o.image_width > 640) return;
  const auto ex = LocalFeatureExtractor::Create(o);
  const LocalFeatures f = ex->extract(probe_image());
  fuzz::expect(f.descriptors.rows == static_cast<int>(f.size()) && f.dimension() == ex->dimension(),
               "extractor: descriptor matrix does not match positions x dimension");
  fuzz::expect(f.size() == 0 || cv::checkRange(f.descriptors), "extractor: non-finite descriptors");
}

void fuzz_projection(const Bytes& bytes) {
  const auto p = sbow::RandomProjection::deserialize(bytes.data(), bytes.size(), "sbow.projection");
  fuzz::expect(same(p.serialize(), bytes.data(), bytes.size()), "projection: serialize does not round-trip");
  const sbow::BinaryCodes c = p.project(probe_rows(2, p.dim()));
  fuzz::expect(c.size() == 2 && c.bits() == p.bits(), "projection: wrong code count or length");
}

void fuzz_keyframes(const MapFileReader& r) {
  const sbow::KeyframeStore store(r);
  for (const auto& e : store.entries()) {
    fuzz::accepts([&] {
      const sbow::ImageFeatures f = store.load(e.frame);
      fuzz::expect(f.frame == e.frame && f.size() == e.features, "keyframe store: loaded features differ from the index");
      fuzz::expect(f.codes.size() == f.size() && f.codes.bits() == store.projection().bits(),
                   "keyframe store: codes do not match keypoints");
      f.check();
      if (e.layout != sbow::KeyframeLayout::Packed) return;
      // Layout 2 holds quantized keypoints: quantizing them again changes nothing, and
      // saving them writes the section's bytes back.
      sbow::ImageFeatures q = f;
      fuzz::expect(sbow::quantize_keypoints(q), "keyframe store: loaded layout 2 keypoints do not fit layout 2");
      fuzz::expect(q.keypoints.size() == f.keypoints.size() &&
                       (f.keypoints.empty() ||
                        std::memcmp(q.keypoints.data(), f.keypoints.data(), f.size() * sizeof(Keypoint)) == 0),
                   "keyframe store: quantize_keypoints changes loaded layout 2 keypoints");
      MapFileWriter w;
      sbow::save_keyframes(w, store.projection(), {f});
      const std::string path = fuzz::temp_dir() + "/keyframe.map";
      w.write(path);
      const std::string name = "sbow.kf." + std::to_string(e.frame);
      fuzz::expect(MapFileReader(path).read(name) == r.read(name), "keyframe store: layout 2 does not round-trip");
    });
  }
}

void fuzz_odometry(const MapFileReader& r) {
  const std::vector<OdometryFrame> frames = load_odometry(r);
  MapFileWriter w;
  save_odometry(w, frames);
  const std::string path = fuzz::temp_dir() + "/odometry.map";
  w.write(path);
  const MapFileReader r2(path);
  const Bytes once = r2.read("egomotion.odometry");
  const std::vector<OdometryFrame> again = load_odometry(r2);
  MapFileWriter w2;
  save_odometry(w2, again);
  w2.write(path);
  fuzz::expect(MapFileReader(path).read("egomotion.odometry") == once, "odometry: save/load is not idempotent");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  fuzz::clear_temp_dir();
  const auto sections = fuzz::parse_section_list(data, size);
  MapFileWriter w;
  for (const auto& [name, bytes] : sections) w.add_section(name, bytes);
  const std::string path = fuzz::temp_dir() + "/sections.map";
  w.write(path);
  const MapFileReader r(path);
  const auto bytes_of = [&](const std::string& name) { return r.read(name); };

  if (r.has_section(MotionVocabulary::kSection)) {
    const Bytes b = bytes_of(MotionVocabulary::kSection);
    fuzz::accepts([&] { fuzz_motion_vocabulary(r, b); });
  }
  std::shared_ptr<const Vocabulary> vocab = builtin_vocabulary();
  if (r.has_section("bolcf.vocabulary")) {
    const Bytes b = bytes_of("bolcf.vocabulary");
    fuzz::accepts([&] { vocab = fuzz_vocabulary(r, b); });
  }
  if (r.has_section(MapVocabularyRef::kSection)) {
    const Bytes b = bytes_of(MapVocabularyRef::kSection);
    fuzz::accepts([&] {
      const MapVocabularyRef ref = MapVocabularyRef::from_bytes(b.data(), b.size(), "ref");
      fuzz::expect(ref.to_bytes() == b, "vocabulary reference: to_bytes does not round-trip");
      fuzz::expect(ref.file_name.find('/') == std::string::npos, "vocabulary reference: a path accepted as file name");
    });
  }
  if (r.has_section("bolcf.index")) fuzz::accepts([&] { fuzz_index(r, vocab); });
  if (r.has_section("bolcf.extractor")) {
    const Bytes b = bytes_of("bolcf.extractor");
    fuzz::accepts([&] { fuzz_extractor(b); });
  }
  if (r.has_section("sbow.projection")) {
    const Bytes b = bytes_of("sbow.projection");
    fuzz::accepts([&] { fuzz_projection(b); });
  }
  if (r.has_section("sbow.index")) fuzz::accepts([&] { fuzz_keyframes(r); });
  if (r.has_section("egomotion.odometry")) fuzz::accepts([&] { fuzz_odometry(r); });
  if (r.has_section(sbow::ScoreCalibration::kSection)) {
    const Bytes b = bytes_of(sbow::ScoreCalibration::kSection);
    fuzz::accepts([&] {
      const auto c = sbow::ScoreCalibration::Read(b.data(), b.size(), "calibration");
      // Layout 2 round-trips byte for byte; layout 1 (no revision) is written as layout 2 and
      // reads back the same, as revision 1.
      const std::vector<std::uint8_t> again = c.bytes();
      if (b.size() >= 4 && b[0] == 2) fuzz::expect(again == b, "calibration: bytes() does not round-trip");
      const auto back = sbow::ScoreCalibration::Read(again.data(), again.size(), "calibration again");
      fuzz::expect(back.samples() == c.samples() && back.quantiles() == c.quantiles() &&
                       back.scorer_revision() == c.scorer_revision(),
                   "calibration: written and read again differs");
      fuzz::expect(b[0] != 1 || c.scorer_revision() == 1, "calibration: layout 1 read as a revision other than 1");
      float last = 1.0f;
      for (const auto& [level, score] : c.quantiles())
        for (float s : {score - 1.0f, score, score + 0.5f}) {
          const float fa = c.false_alarm(s);
          fuzz::expect(fa > 0 && fa <= 1, "calibration: false_alarm outside (0, 1]");
          (void)level;
          if (s == score) {
            fuzz::expect(fa <= last + 1e-6f, "calibration: false_alarm not decreasing");
            last = fa;
          }
        }
    });
  }
  if (r.has_section(imgdiff::BackgroundModel::kSection)) {
    const Bytes b = bytes_of(imgdiff::BackgroundModel::kSection);
    fuzz::accepts([&] {
      const auto model = imgdiff::BackgroundModel::Read(b.data(), b.size(), "background");
      fuzz::expect(model.bytes() == b, "background: bytes() does not round-trip");
      // Evidence of a small image of another size, and its blobs, must not fail on any model.
      const cv::Mat evidence = model.evidence(probe_image());
      fuzz::expect(evidence.size() == probe_image().size(), "background: evidence of another size");
      imgdiff::change_blobs(evidence, 2.0f, 4);
    });
  }
  return 0;
}
