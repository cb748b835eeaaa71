// The keyframe store's section layouts: layout 2 (8-byte packed keypoints) round trips and
// quantize_keypoints, layout 1 maps (written here byte by byte, as builds before layout 2
// wrote them) still loading, and damaged layout 2 sections raising errors that say what is
// wrong.
#include <cmath>
#include <cstring>
#include <functional>
#include <random>
#include <set>

#include "changedet/sbow.hpp"
#include "test_util.hpp"

using namespace changedet;
using namespace changedet::sbow;

namespace {

using Bytes = std::vector<std::uint8_t>;

// Keypoints of every kind the extractor and describe() make: sub-pixel positions, scales
// from 0.8 to 2^10, angles in [0, 360) or -1, responses of both signs over many decades.
ImageFeatures float_features(int n, int bits, int frame, int width, int height, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  ImageFeatures f;
  f.frame = frame;
  f.image_width = width;
  f.image_height = height;
  const double w = width > 0 ? width : kMaxImageSide, h = height > 0 ? height : kMaxImageSide;
  f.codes = BinaryCodes(bits, n);
  for (int i = 0; i < n; ++i) {
    Keypoint k;
    k.x = static_cast<float>(u(rng) * (w - 1));
    k.y = static_cast<float>(u(rng) * (h - 1));
    k.scale = static_cast<float>(0.8 * std::exp2(u(rng) * 10));
    k.angle = i % 3 == 0 ? -1.0f : static_cast<float>(u(rng) * 360);
    k.response = static_cast<float>((i % 2 ? -1 : 1) * std::exp2(u(rng) * 60 - 30));
    f.keypoints.push_back(k);
    for (int b = 0; b < bits; ++b) f.codes.set_bit(i, b, rng() & 1);
  }
  return f;
}

bool same_keypoints(const ImageFeatures& a, const ImageFeatures& b) {
  if (a.keypoints.size() != b.keypoints.size()) return false;
  return a.keypoints.empty() ||
         std::memcmp(a.keypoints.data(), b.keypoints.data(), a.keypoints.size() * sizeof(Keypoint)) == 0;
}

// All sections of a map file.
std::vector<std::pair<std::string, Bytes>> sections_of(const std::string& path) {
  const MapFileReader r(path);
  std::vector<std::pair<std::string, Bytes>> out;
  for (const auto& s : r.sections()) out.emplace_back(s.name, r.read(s.name));
  return out;
}

// Writes `sections` (with one changed by `edit`) to `path` with fresh CRCs, so the damage
// reaches the section parsers.
void write_edited(const std::vector<std::pair<std::string, Bytes>>& sections, const std::string& path,
                  const std::string& name, const std::function<void(Bytes&)>& edit) {
  MapFileWriter w;
  bool found = false;
  for (auto [n, b] : sections) {
    if (n == name) {
      edit(b);
      found = true;
    }
    w.add_section(n, b);
  }
  REQUIRE(found);
  w.write(path);
}

void put_u16(Bytes& b, std::size_t at, std::uint16_t v) {
  b[at] = static_cast<std::uint8_t>(v & 0xFF);
  b[at + 1] = static_cast<std::uint8_t>(v >> 8);
}

}  // namespace

TEST_CASE("quantize_keypoints: layout 2's grid, within its error bounds, idempotent", "[sbow]") {
  struct Size {
    int w, h;
    double step;  // the position step the layout documents
  };
  for (const Size s : {Size{640, 480, 1.0 / 64}, Size{1920, 1080, 1.0 / 32}, Size{kMaxImageSide, 100, 0.25},
                       Size{100, 50, 1.0 / 256}, Size{0, 0, 0.25}}) {
    INFO(s.w << "x" << s.h);
    const ImageFeatures f = float_features(500, 128, 3, s.w, s.h, 11);
    ImageFeatures q = f;
    REQUIRE(quantize_keypoints(q));
    REQUIRE(q.codes.data() == f.codes.data());
    for (std::size_t i = 0; i < f.size(); ++i) {
      const Keypoint &a = f.keypoints[i], &b = q.keypoints[i];
      REQUIRE(std::abs(a.x - b.x) <= s.step / 2);
      REQUIRE(std::abs(a.y - b.y) <= s.step / 2);
      REQUIRE(std::fmod(b.x / s.step, 1.0) == 0);
      REQUIRE(std::abs(std::log2(b.scale / a.scale)) <= 1.0 / 32 + 1e-6);
      if (a.angle == -1) {
        REQUIRE(b.angle == -1);
      } else {
        const double d = std::abs(a.angle - b.angle);
        REQUIRE(std::min(d, 360 - d) <= 180.0 / 255 + 1e-4);
      }
      REQUIRE(std::signbit(a.response) == std::signbit(b.response));
      REQUIRE(std::abs(a.response - b.response) <= std::abs(a.response) / 256);
    }
    ImageFeatures again = q;
    REQUIRE(quantize_keypoints(again));
    REQUIRE(same_keypoints(again, q));
  }
}

TEST_CASE("quantize_keypoints: every code of layout 2 is a distinct value that quantizes to itself", "[sbow]") {
  // 65536 keypoints, the i-th at code i of every u16 field (and i mod 256 of the u8 ones).
  // The largest image: positions in 1/4 px, and every scale code within its 4 x 16384 bound.
  ImageFeatures f;
  f.image_width = kMaxImageSide;
  f.image_height = kMaxImageSide;
  f.codes = BinaryCodes(64, 65536);
  for (std::uint32_t i = 0; i < 65536; ++i) {
    Keypoint k;
    k.x = static_cast<float>(i / 4.0);
    k.y = static_cast<float>((65535 - i) / 4.0);
    k.scale = static_cast<float>(std::exp2((i % 256) / 16.0 - 2));
    k.angle = i % 256 == 255 ? -1.0f : static_cast<float>((i % 256) * 360.0 / 255);
    // bfloat16 code i; the 256 codes of exponent 255 (inf, NaN) become 0.
    const std::uint32_t bits = (i & 0x7F80u) == 0x7F80u ? 0 : i << 16;
    std::memcpy(&k.response, &bits, 4);
    f.keypoints.push_back(k);
  }
  ImageFeatures q = f;
  REQUIRE(quantize_keypoints(q));
  std::set<float> xs, scales, angles;
  std::set<std::uint32_t> responses;
  for (const Keypoint& k : q.keypoints) {
    xs.insert(k.x);
    scales.insert(k.scale);
    angles.insert(k.angle);
    std::uint32_t b;
    std::memcpy(&b, &k.response, 4);
    responses.insert(b);
  }
  REQUIRE(xs.size() == 65536);
  REQUIRE(scales.size() == 256);
  REQUIRE(angles.size() == 256);
  REQUIRE(responses.size() == 65536 - 256);
  REQUIRE(same_keypoints(q, f));  // the grid's values are kept exactly
  ImageFeatures again = q;
  REQUIRE(quantize_keypoints(again));
  REQUIRE(same_keypoints(again, q));
  // Saved and loaded: exactly those values, 8 bytes a keypoint (+ 8 of its 64-bit code).
  q.frame = 7;
  const std::string path = test::temp_dir("sbow_store_codes") + "/m.map";
  MapFileWriter w;
  save_keyframes(w, RandomProjection(64, 1), {q});
  w.write(path);
  const MapFileReader r(path);
  REQUIRE(r.info("sbow.kf.7").size == 21 + 65536 * (8 + 8));
  const KeyframeStore store(r);
  REQUIRE(store.entries()[0].layout == KeyframeLayout::Packed);
  REQUIRE(same_keypoints(store.load(7), q));
}

TEST_CASE("keyframe store layout 2: round trip, the built features are the loaded ones", "[sbow]") {
  const RandomProjection proj(128, 5);
  std::vector<ImageFeatures> kfs = {float_features(260, 128, 0, 640, 480, 1), float_features(0, 128, 5, 640, 480, 2),
                                    float_features(300, 128, 10, 1920, 1080, 3), float_features(40, 128, 15, 0, 0, 4)};
  kfs[1].codes = BinaryCodes(128, 0);
  kfs[2].anomaly = true;
  const std::string path = test::temp_dir("sbow_store_v2") + "/m.map";
  MapFileWriter w;
  save_keyframes(w, proj, kfs);
  w.write(path);
  const MapFileReader r(path);
  const KeyframeStore store(r);
  REQUIRE(store.entries().size() == 4);
  REQUIRE(store.entries()[2].anomaly);
  REQUIRE(!store.entries()[0].anomaly);
  for (std::size_t i = 0; i < kfs.size(); ++i) {
    INFO("keyframe " << kfs[i].frame);
    REQUIRE(store.entries()[i].layout == KeyframeLayout::Packed);
    REQUIRE(r.info("sbow.kf." + std::to_string(kfs[i].frame)).size == 21 + kfs[i].size() * (8 + 16));
    const ImageFeatures loaded = store.load(kfs[i].frame);
    ImageFeatures q = kfs[i];
    REQUIRE(quantize_keypoints(q));
    REQUIRE(same_keypoints(loaded, q));
    REQUIRE(loaded.codes.data() == kfs[i].codes.data());
    REQUIRE(loaded.image_width == kfs[i].image_width);
    REQUIRE(loaded.anomaly == kfs[i].anomaly);
    REQUIRE(!same_keypoints(loaded, kfs[i]) == (kfs[i].size() > 0));
  }
  // Saving the loaded features again writes the same bytes.
  std::vector<ImageFeatures> loaded;
  for (const ImageFeatures& f : kfs) loaded.push_back(store.load(f.frame));
  MapFileWriter w2;
  save_keyframes(w2, proj, loaded);
  const std::string path2 = test::temp_dir("sbow_store_v2b") + "/m.map";
  w2.write(path2);
  const MapFileReader r2(path2);
  for (const auto& s : r.sections()) REQUIRE(r2.read(s.name) == r.read(s.name));
}

TEST_CASE("keyframe store: keypoints layout 2 cannot hold are stored in layout 1, lossless", "[sbow]") {
  const RandomProjection proj(64, 5);
  std::vector<ImageFeatures> kfs;
  for (int c = 0; c < 6; ++c) {
    ImageFeatures f = float_features(30, 64, 10 * c, 640, 480, 20 + c);
    Keypoint& k = f.keypoints[7];
    switch (c) {
      case 0: k.x = -2.0f; break;                 // outside the image (the loader allows -w..2w)
      case 1: k.x = 1100.0f; break;               // beyond 65535 / 64 px
      case 2: k.scale = 0.2f; break;              // below 2^-2
      case 3: k.angle = -90.0f; break;            // neither -1 nor in [0, 360]
      case 4: k.response = std::nanf(""); break;  // not finite
      case 5: k.response = 3.4e38f; break;        // overflows bfloat16
    }
    ImageFeatures q = f;
    REQUIRE(!quantize_keypoints(q));
    REQUIRE(same_keypoints(q, f));
    kfs.push_back(f);
  }
  kfs.push_back(float_features(30, 64, 60, 640, 480, 30));  // fits
  const std::string path = test::temp_dir("sbow_store_mixed") + "/m.map";
  MapFileWriter w;
  save_keyframes(w, proj, kfs);
  w.write(path);
  const MapFileReader r(path);
  const KeyframeStore store(r);
  for (std::size_t i = 0; i < kfs.size(); ++i) {
    const bool fits = i + 1 == kfs.size();
    REQUIRE(store.entries()[i].layout == (fits ? KeyframeLayout::Packed : KeyframeLayout::Float32));
    const ImageFeatures loaded = store.load(kfs[i].frame);
    if (fits) {
      REQUIRE(loaded.size() == 30);
    } else {
      REQUIRE(r.info("sbow.kf." + std::to_string(kfs[i].frame)).size == 20 + 30 * (20 + 8));
      REQUIRE(loaded.keypoints.size() == kfs[i].keypoints.size());
      for (std::size_t j = 0; j < loaded.size(); ++j) {
        const Keypoint &a = loaded.keypoints[j], &b = kfs[i].keypoints[j];
        REQUIRE(a.x == b.x);
        REQUIRE(a.y == b.y);
        REQUIRE(a.scale == b.scale);
        REQUIRE(a.angle == b.angle);
        REQUIRE((a.response == b.response || (std::isnan(a.response) && std::isnan(b.response))));
      }
    }
  }
  // Layout Float32 on request: every keyframe as it is.
  MapFileWriter w1;
  save_keyframes(w1, proj, {kfs.back()}, KeyframeLayout::Float32);
  w1.write(path);
  const MapFileReader r1(path);
  const KeyframeStore s1(r1);
  REQUIRE(s1.entries()[0].layout == KeyframeLayout::Float32);
  REQUIRE(same_keypoints(s1.load(60), kfs.back()));
  REQUIRE_THROWS_WITH(save_keyframes(w1, proj, {kfs.back()}, static_cast<KeyframeLayout>(3)),
                      Catch::Contains("unknown layout 3"));
}

namespace {

// The sections a build before layout 2 wrote: sbow.index layout 1 (no layout byte) and
// sbow.kf.<frame> layout 1 (f32 keypoints), byte by byte as that build's save_keyframes.
std::vector<std::pair<std::string, Bytes>> layout1_sections(const RandomProjection& proj,
                                                            const std::vector<ImageFeatures>& kfs) {
  std::vector<std::pair<std::string, Bytes>> out;
  out.emplace_back("sbow.projection", proj.serialize());
  ByteWriter idx;
  idx.put_u32(1);
  idx.put_u64(kfs.size());
  for (const ImageFeatures& f : kfs) {
    idx.put_i32(f.frame);
    idx.put_u8(f.anomaly ? 1 : 0);
    idx.put_i32(f.image_width);
    idx.put_i32(f.image_height);
    idx.put_u64(f.keypoints.size());
  }
  out.emplace_back("sbow.index", idx.take());
  for (const ImageFeatures& f : kfs) {
    ByteWriter w;
    w.put_u32(1);
    w.put_i32(f.frame);
    w.put_i32(f.codes.bits());
    w.put_u64(f.keypoints.size());
    for (const Keypoint& k : f.keypoints) {
      w.put_f32(k.x);
      w.put_f32(k.y);
      w.put_f32(k.scale);
      w.put_f32(k.angle);
      w.put_f32(k.response);
    }
    for (std::uint64_t v : f.codes.data()) w.put_u64(v);
    out.emplace_back("sbow.kf." + std::to_string(f.frame), w.take());
  }
  return out;
}

void write_sections(const std::vector<std::pair<std::string, Bytes>>& sections, const std::string& path) {
  MapFileWriter w;
  for (const auto& [n, b] : sections) w.add_section(n, b);
  w.write(path);
}

}  // namespace

TEST_CASE("keyframe store: maps of layout 1 still load, bounded by layout 1's 20 bytes a keypoint", "[sbow]") {
  const RandomProjection proj(128, 9);
  std::vector<ImageFeatures> kfs = {float_features(120, 128, 0, 640, 480, 1), float_features(60, 128, 5, 640, 480, 2)};
  kfs[1].anomaly = true;
  const std::string dir = test::temp_dir("sbow_store_v1");
  const auto sections = layout1_sections(proj, kfs);
  write_sections(sections, dir + "/v1.map");
  {
    const MapFileReader r(dir + "/v1.map");
    const KeyframeStore store(r);
    REQUIRE(store.entries().size() == 2);
    REQUIRE(store.entries()[1].anomaly);
    for (std::size_t i = 0; i < kfs.size(); ++i) {
      REQUIRE(store.entries()[i].layout == KeyframeLayout::Float32);
      const ImageFeatures f = store.load(kfs[i].frame);
      REQUIRE(same_keypoints(f, kfs[i]));  // lossless
      REQUIRE(f.codes.data() == kfs[i].codes.data());
    }
    // Re-saved by this build: layout 2, the quantized keypoints.
    std::vector<ImageFeatures> loaded;
    for (const ImageFeatures& k : kfs) loaded.push_back(store.load(k.frame));
    MapFileWriter w;
    save_keyframes(w, proj, loaded);
    w.write(dir + "/resaved.map");
    const MapFileReader r2(dir + "/resaved.map");
    const KeyframeStore s2(r2);
    REQUIRE(s2.entries()[0].layout == KeyframeLayout::Packed);
    ImageFeatures q = kfs[0];
    quantize_keypoints(q);
    REQUIRE(same_keypoints(s2.load(0), q));
    REQUIRE(r.info("sbow.kf.0").size == 20 + 120 * 36);
    REQUIRE(r2.info("sbow.kf.0").size == 21 + 120 * 24);
  }
  // An index of layout 1 claiming more features than 20 + 16 bytes each allow (though as
  // many as layout 2's 8 + 16 would) is refused before anything is read.
  write_edited(sections, dir + "/claims.map", "sbow.index", [](Bytes& b) {
    const std::uint64_t n = 121;  // the section holds 120 of 36 bytes; 121 * 24 would fit
    std::memcpy(&b[12 + 13], &n, 8);
  });
  const MapFileReader r(dir + "/claims.map");
  REQUIRE_THROWS_WITH(KeyframeStore(r), Catch::Contains("claims 121 features") && Catch::Contains("at most 120"));
}

TEST_CASE("keyframe store: damaged layout 2 sections give errors naming what is wrong", "[sbow]") {
  // A keyframe of 60-bit codes (padding bits) in a 100x50 image (positions in 1/256 px).
  const RandomProjection proj(60, 3);
  ImageFeatures f = float_features(10, 60, 4, 100, 50, 7);
  const std::string dir = test::temp_dir("sbow_store_bad");
  MapFileWriter w;
  save_keyframes(w, proj, {f});
  w.write(dir + "/good.map");
  const auto sections = sections_of(dir + "/good.map");
  const std::string bad = dir + "/bad.map";
  const auto load_error = [&](const std::string& name, const std::function<void(Bytes&)>& edit) -> std::string {
    write_edited(sections, bad, name, edit);
    try {
      const MapFileReader r(bad);
      const KeyframeStore store(r);
      store.load(4);
    } catch (const IoError& e) {
      return e.what();
    }
    return "(no error)";
  };
  using Catch::Contains;
  // sbow.kf.4: u32 2 | i32 frame | i32 bits | u8 shift | u64 n | n x 8 bytes | n x 8 bytes of codes.
  const std::size_t kp = 21, codes = 21 + 10 * 8;
  CHECK_THAT(load_error("sbow.kf.4", [](Bytes& b) { b.pop_back(); }),
             Contains("'sbow.kf.4'") && Contains("feature count 10 exceeds"));
  // Cut short anywhere: refused by the index's bound before the section is read.
  CHECK_THAT(load_error("sbow.kf.4", [](Bytes& b) { b.resize(15); }),
             Contains("claims 10 features, its section of 15 bytes (layout 2) holds at most 0"));
  CHECK_THAT(load_error("sbow.kf.4", [](Bytes& b) { b.push_back(0); }), Contains("1 unexpected trailing bytes"));
  CHECK_THAT(load_error("sbow.kf.4", [](Bytes& b) { b[0] = 3; }), Contains("layout version 3 (a newer changedet"));
  CHECK_THAT(load_error("sbow.kf.4", [](Bytes& b) { b[0] = 1; }), Contains("layout 1, the index 'sbow.index' says 2"));
  CHECK_THAT(load_error("sbow.kf.4", [](Bytes& b) { b[12] = 6; }), Contains("position step 2^-6 px, a 100x50 image's is 2^-8"));
  CHECK_THAT(load_error("sbow.kf.4", [&](Bytes& b) { put_u16(b, kp + 8 * 3 + 6, 0x7F80); }),
             Contains("keypoint 3 has a non-finite response"));
  CHECK_THAT(load_error("sbow.kf.4", [&](Bytes& b) { put_u16(b, kp + 8 * 3 + 6, 0xFFC1); }),
             Contains("non-finite response"));
  CHECK_THAT(load_error("sbow.kf.4", [&](Bytes& b) { put_u16(b, kp + 8 * 2, 65535); }),
             Contains("outside its 100x50 image"));
  CHECK_THAT(load_error("sbow.kf.4", [&](Bytes& b) { b[codes + 8 * 5 + 7] |= 0x80; }),
             Contains("code 5 has padding bits set"));
  CHECK_THAT(load_error("sbow.kf.4", [](Bytes& b) { b[4] = 5; }), Contains("holds frame 5, expected 4"));
  // sbow.index: u32 2 | u64 n | per keyframe i32 frame, u8 anomaly, i32 w, i32 h, u64 features, u8 layout.
  const std::size_t e = 12;
  CHECK_THAT(load_error("sbow.index", [&](Bytes& b) { b[e + 21] = 3; }),
             Contains("section layout 3 (a newer changedet wrote it)"));
  CHECK_THAT(load_error("sbow.index", [&](Bytes& b) { b[e + 21] = 0; }), Contains("section layout 0"));
  CHECK_THAT(load_error("sbow.index", [&](Bytes& b) { b[e + 4] = 2; }), Contains("anomaly flag 2"));
  CHECK_THAT(load_error("sbow.index", [](Bytes& b) { b[0] = 7; }), Contains("layout version 7 (a newer changedet"));
  CHECK_THAT(load_error("sbow.index", [](Bytes& b) { b.pop_back(); }), Contains("truncated"));
  CHECK_THAT(load_error("sbow.index", [&](Bytes& b) { b[e + 13] = 12; }),
             Contains("claims 12 features") && Contains("(layout 2) holds at most 11"));
  // The section bytes were what the errors saw, not the file's CRCs: the good map loads.
  const MapFileReader r(dir + "/good.map");
  REQUIRE(KeyframeStore(r).load(4).size() == 10);
}
