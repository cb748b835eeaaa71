// Per-image features, the extractor, and the keyframe store as map-file sections.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <set>

#include "changedet/sbow.hpp"

namespace changedet::sbow {

void ImageFeatures::check() const {
  CHANGEDET_CHECK(codes.size() == keypoints.size(),
                  "ImageFeatures (frame " << frame << "): " << keypoints.size() << " keypoints but " << codes.size()
                                          << " codes");
  CHANGEDET_CHECK(image_width >= 0 && image_height >= 0,
                  "ImageFeatures (frame " << frame << "): negative image size " << image_width << "x" << image_height);
  for (std::size_t i = 0; i < keypoints.size(); ++i) {
    const Keypoint& k = keypoints[i];
    CHANGEDET_CHECK(std::isfinite(k.x) && std::isfinite(k.y) && std::isfinite(k.scale) && k.scale > 0,
                    "ImageFeatures (frame " << frame << "): keypoint " << i << " at (" << k.x << ", " << k.y
                                            << ") scale " << k.scale << " is not usable");
  }
}

FeatureExtractor::FeatureExtractor(RandomProjection projection, const ExtractorOptions& options)
    : projection_(std::move(projection)), options_(options), detector_(HarrisLaplace::create(options.detector)) {
  CHANGEDET_CHECK(projection_.dim() == 128,
                  "FeatureExtractor: the projection must take 128-D SIFT, it takes " << projection_.dim());
}

ImageFeatures FeatureExtractor::extract(const cv::Mat& image, cv::Mat* sift_descriptors) const {
  CHANGEDET_CHECK(!image.empty(), "FeatureExtractor::extract: empty image");
  std::vector<cv::KeyPoint> kps;
  cv::Mat desc;
  // detectAndCompute is const in effect (no state); the cv::Feature2D signature is not.
  detector_->detectAndCompute(image, cv::noArray(), kps, desc, false);
  ImageFeatures f;
  f.image_width = image.cols;
  f.image_height = image.rows;
  f.keypoints.reserve(kps.size());
  for (const cv::KeyPoint& k : kps) {
    Keypoint p;
    p.x = k.pt.x;
    p.y = k.pt.y;
    p.scale = 0.5f * k.size;
    p.angle = k.angle;
    p.response = k.response;
    f.keypoints.push_back(p);
  }
  f.codes = projection_.project(desc);
  if (f.codes.bits() == 0) f.codes = BinaryCodes(projection_.bits(), 0);
  if (sift_descriptors) *sift_descriptors = desc;
  return f;
}

ImageFeatures FeatureExtractor::describe(const cv::Mat& image, const std::vector<Keypoint>& keypoints) const {
  CHANGEDET_CHECK(!image.empty(), "FeatureExtractor::describe: empty image");
  std::vector<cv::KeyPoint> kps;
  kps.reserve(keypoints.size());
  for (const Keypoint& k : keypoints) {
    CHANGEDET_CHECK(std::isfinite(k.x) && std::isfinite(k.y) && std::isfinite(k.scale) && k.scale > 0,
                    "FeatureExtractor::describe: keypoint at (" << k.x << ", " << k.y << ") of scale " << k.scale);
    kps.push_back(HarrisLaplace::keypoint(k.x, k.y, k.scale));
  }
  cv::Mat desc;
  if (!kps.empty()) detector_->compute(image, kps, desc);
  ImageFeatures f;
  f.image_width = image.cols;
  f.image_height = image.rows;
  f.keypoints = keypoints;
  for (Keypoint& k : f.keypoints) k.angle = -1;
  f.codes = kps.empty() ? BinaryCodes(projection_.bits(), 0) : projection_.project(desc);
  if (f.codes.bits() == 0) f.codes = BinaryCodes(projection_.bits(), 0);
  return f;
}

namespace {

std::string kf_section(int frame) { return "sbow.kf." + std::to_string(frame); }

constexpr std::uint32_t kIndexLayout = 2;  // sbow.index: 1 = no per-keyframe layout byte (all Float32)
constexpr std::uint32_t kNewestKeyframeLayout = 2;

// ---- Layout 2 (Packed): 8 bytes a keypoint -----------------------------------------------
// x, y: u16 in units of 2^-shift px; scale: u8 c, sigma = 2^(c / 16 - 2); angle: u8, 255 = none
// (-1), else c * 360 / 255 degrees; response: the high 16 bits of its float32 (bfloat16),
// rounded to nearest even.
constexpr int kMaxPositionShift = 8;
constexpr int kScaleStepsPerOctave = 16;
constexpr int kScaleMinLog2 = -2;  // code 0 = 2^-2 px
constexpr std::uint8_t kNoAngle = 255;
constexpr std::size_t kPackedBytes = 8;
constexpr std::size_t kFloat32Bytes = 20;

struct PackedKeypoint {
  std::uint16_t x = 0, y = 0;
  std::uint8_t scale = 0, angle = kNoAngle;
  std::uint16_t response = 0;
};

// Positions in units of 2^-shift px: the finest power of two whose 65536 steps span the
// image's longer side (kMaxImageSide when the size is not known), at most 2^-8 px.
// 640x480: 1/64 px; 1920x1080: 1/32 px; 16384: 1/4 px.
int position_shift(int width, int height) {
  std::int64_t side = std::max(width, height);
  if (side <= 0) side = kMaxImageSide;
  int shift = 0;
  while (shift < kMaxPositionShift && (side << (shift + 1)) <= 65536) ++shift;
  return shift;
}

const std::array<float, 256>& scale_table() {
  static const std::array<float, 256> t = [] {
    std::array<float, 256> a{};
    for (int c = 0; c < 256; ++c)
      a[c] = static_cast<float>(std::exp2(static_cast<double>(c) / kScaleStepsPerOctave + kScaleMinLog2));
    return a;
  }();
  return t;
}

bool pack_position(float v, int shift, std::uint16_t* out) {
  if (!std::isfinite(v)) return false;
  const double c = std::round(std::ldexp(static_cast<double>(v), shift));
  if (!(c >= 0 && c <= 65535)) return false;
  *out = static_cast<std::uint16_t>(c);
  return true;
}

bool pack(const Keypoint& k, int shift, PackedKeypoint* out) {
  PackedKeypoint p;
  if (!pack_position(k.x, shift, &p.x) || !pack_position(k.y, shift, &p.y)) return false;
  if (!(std::isfinite(k.scale) && k.scale > 0)) return false;
  const double sc = std::round((std::log2(static_cast<double>(k.scale)) - kScaleMinLog2) * kScaleStepsPerOctave);
  if (!(sc >= 0 && sc <= 255)) return false;
  p.scale = static_cast<std::uint8_t>(sc);
  if (k.angle == -1.0f) {
    p.angle = kNoAngle;
  } else {
    if (!(k.angle >= 0 && k.angle <= 360)) return false;  // also false for NaN
    p.angle = static_cast<std::uint8_t>(static_cast<int>(std::lround(k.angle * (255.0 / 360.0))) % 255);
  }
  if (!std::isfinite(k.response)) return false;
  std::uint32_t bits;
  std::memcpy(&bits, &k.response, 4);
  const std::uint32_t rounded = (bits + 0x7FFFu + ((bits >> 16) & 1u)) >> 16;
  if ((rounded & 0x7F80u) == 0x7F80u) return false;  // rounds to infinity
  p.response = static_cast<std::uint16_t>(rounded);
  *out = p;
  return true;
}

Keypoint unpack(const PackedKeypoint& p, int shift) {
  Keypoint k;
  k.x = static_cast<float>(std::ldexp(static_cast<double>(p.x), -shift));
  k.y = static_cast<float>(std::ldexp(static_cast<double>(p.y), -shift));
  k.scale = scale_table()[p.scale];
  k.angle = p.angle == kNoAngle ? -1.0f : static_cast<float>(p.angle * (360.0 / 255.0));
  const std::uint32_t bits = static_cast<std::uint32_t>(p.response) << 16;
  std::memcpy(&k.response, &bits, 4);
  return k;
}

// The packed keypoints of f, or false when one does not fit.
bool pack_all(const ImageFeatures& f, std::vector<PackedKeypoint>* out) {
  const int shift = position_shift(f.image_width, f.image_height);
  out->resize(f.keypoints.size());
  for (std::size_t i = 0; i < f.keypoints.size(); ++i)
    if (!pack(f.keypoints[i], shift, &(*out)[i])) return false;
  return true;
}

void put_header(ByteWriter& w, KeyframeLayout layout, const ImageFeatures& f) {
  w.put_u32(static_cast<std::uint32_t>(layout));
  w.put_i32(f.frame);
  w.put_i32(f.codes.bits());
}

std::vector<std::uint8_t> serialize_float32(const ImageFeatures& f) {
  ByteWriter w;
  put_header(w, KeyframeLayout::Float32, f);
  w.put_u64(f.keypoints.size());
  for (const Keypoint& k : f.keypoints) {
    w.put_f32(k.x);
    w.put_f32(k.y);
    w.put_f32(k.scale);
    w.put_f32(k.angle);
    w.put_f32(k.response);
  }
  for (std::uint64_t v : f.codes.data()) w.put_u64(v);
  return w.take();
}

std::vector<std::uint8_t> serialize_packed(const ImageFeatures& f, const std::vector<PackedKeypoint>& packed) {
  ByteWriter w;
  put_header(w, KeyframeLayout::Packed, f);
  w.put_u8(static_cast<std::uint8_t>(position_shift(f.image_width, f.image_height)));
  w.put_u64(packed.size());
  for (const PackedKeypoint& p : packed) {
    w.put_u16(p.x);
    w.put_u16(p.y);
    w.put_u8(p.scale);
    w.put_u8(p.angle);
    w.put_u16(p.response);
  }
  for (std::uint64_t v : f.codes.data()) w.put_u64(v);
  return w.take();
}

std::size_t keypoint_bytes(KeyframeLayout layout) {
  return layout == KeyframeLayout::Packed ? kPackedBytes : kFloat32Bytes;
}

}  // namespace

bool quantize_keypoints(ImageFeatures& f) {
  std::vector<PackedKeypoint> packed;
  if (!pack_all(f, &packed)) return false;
  const int shift = position_shift(f.image_width, f.image_height);
  for (std::size_t i = 0; i < packed.size(); ++i) f.keypoints[i] = unpack(packed[i], shift);
  return true;
}

void save_keyframes(MapFileWriter& writer, const RandomProjection& projection,
                    const std::vector<ImageFeatures>& keyframes, KeyframeLayout layout) {
  CHANGEDET_CHECK(layout == KeyframeLayout::Float32 || layout == KeyframeLayout::Packed,
                  "save_keyframes: unknown layout " << static_cast<int>(layout));
  std::set<int> frames;
  for (const ImageFeatures& f : keyframes) {
    f.check();
    CHANGEDET_CHECK(f.frame >= 0, "save_keyframes: keyframe frame index must be >= 0, got " << f.frame);
    CHANGEDET_CHECK(frames.insert(f.frame).second, "save_keyframes: frame " << f.frame << " given twice");
    CHANGEDET_CHECK(f.empty() || f.codes.bits() == projection.bits(),
                    "save_keyframes: frame " << f.frame << " has " << f.codes.bits() << "-bit codes, the projection "
                                             << projection.bits());
  }
  std::vector<std::vector<std::uint8_t>> sections;
  std::vector<KeyframeLayout> layouts;
  std::vector<PackedKeypoint> packed;
  for (const ImageFeatures& f : keyframes) {
    ImageFeatures g = f;
    if (g.codes.bits() == 0) g.codes = BinaryCodes(projection.bits(), 0);
    if (layout == KeyframeLayout::Packed && pack_all(g, &packed)) {
      sections.push_back(serialize_packed(g, packed));
      layouts.push_back(KeyframeLayout::Packed);
    } else {
      sections.push_back(serialize_float32(g));
      layouts.push_back(KeyframeLayout::Float32);
    }
  }
  writer.add_section("sbow.projection", projection.serialize());
  ByteWriter idx;
  idx.put_u32(kIndexLayout);
  idx.put_u64(keyframes.size());
  for (std::size_t i = 0; i < keyframes.size(); ++i) {
    const ImageFeatures& f = keyframes[i];
    idx.put_i32(f.frame);
    idx.put_u8(f.anomaly ? 1 : 0);
    idx.put_i32(f.image_width);
    idx.put_i32(f.image_height);
    idx.put_u64(f.keypoints.size());
    idx.put_u8(static_cast<std::uint8_t>(layouts[i]));
  }
  writer.add_section("sbow.index", idx.take());
  for (std::size_t i = 0; i < keyframes.size(); ++i) writer.add_section(kf_section(keyframes[i].frame), std::move(sections[i]));
}

KeyframeStore::KeyframeStore(const MapFileReader& reader)
    : reader_(&reader),
      projection_([&] {
        CHANGEDET_IO_CHECK(reader.has_section("sbow.projection"),
                           reader.path() << ": no section 'sbow.projection' (map built without SBoW features?)");
        const auto v = reader.view("sbow.projection");
        return RandomProjection::deserialize(v.data, v.size, reader.path() + ": section 'sbow.projection'");
      }()) {
  CHANGEDET_IO_CHECK(reader.has_section("sbow.index"), reader.path() << ": no section 'sbow.index'");
  const auto v = reader.view("sbow.index");
  ByteReader r(v.data, v.size, reader.path() + ": section 'sbow.index'");
  const std::uint32_t version = r.get_u32();
  CHANGEDET_IO_CHECK(version == 1 || version == 2,
                     r.context() << ": unknown layout version " << version
                                 << (version > kIndexLayout ? " (a newer changedet wrote it)" : "")
                                 << "; this build reads layouts 1 and 2");
  const std::size_t n = r.get_count(4 + 1 + 4 + 4 + 8 + (version >= 2 ? 1 : 0), "keyframe");
  std::set<int> seen;
  for (std::size_t i = 0; i < n; ++i) {
    Entry e;
    e.frame = r.get_i32();
    const std::uint8_t anomaly = r.get_u8();
    e.anomaly = anomaly != 0;
    e.image_width = r.get_i32();
    e.image_height = r.get_i32();
    e.features = static_cast<std::size_t>(r.get_u64());
    if (version >= 2) {
      CHANGEDET_IO_CHECK(anomaly <= 1, r.context() << ": keyframe " << e.frame << " has anomaly flag " << int(anomaly));
      const std::uint8_t layout = r.get_u8();
      CHANGEDET_IO_CHECK(layout >= 1 && layout <= kNewestKeyframeLayout,
                         r.context() << ": keyframe " << e.frame << " has section layout " << int(layout)
                                     << (layout > kNewestKeyframeLayout ? " (a newer changedet wrote it)" : "")
                                     << "; this build reads layouts 1 and 2");
      e.layout = static_cast<KeyframeLayout>(layout);
    }
    CHANGEDET_IO_CHECK(e.frame >= 0 && seen.insert(e.frame).second,
                       r.context() << ": bad or repeated keyframe frame " << e.frame);
    CHANGEDET_IO_CHECK(reader.has_section(kf_section(e.frame)),
                       r.context() << ": keyframe " << e.frame << " has no section '" << kf_section(e.frame) << "'");
    // Bounded by what the file holds: a feature takes its keypoint's bytes (20 in layout 1,
    // 8 in layout 2) plus its code in its section.
    const std::uint64_t kf_bytes = reader.info(kf_section(e.frame)).size;
    const std::uint64_t per_feature =
        keypoint_bytes(e.layout) + 8 * static_cast<std::uint64_t>((projection_.bits() + 63) / 64);
    CHANGEDET_IO_CHECK(e.features <= kf_bytes / per_feature,
                       r.context() << ": keyframe " << e.frame << " claims " << e.features << " features, its section of "
                                   << kf_bytes << " bytes (layout " << static_cast<int>(e.layout) << ") holds at most "
                                   << kf_bytes / per_feature);
    CHANGEDET_IO_CHECK(e.image_width >= 0 && e.image_height >= 0 && e.image_width <= kMaxImageSide &&
                           e.image_height <= kMaxImageSide,
                       r.context() << ": keyframe " << e.frame << " has image size " << e.image_width << "x"
                                   << e.image_height);
    entries_.push_back(e);
  }
  r.expect_end();
}

bool KeyframeStore::has(int frame) const {
  return std::any_of(entries_.begin(), entries_.end(), [&](const Entry& e) { return e.frame == frame; });
}

ImageFeatures KeyframeStore::load(int frame) const {
  auto it = std::find_if(entries_.begin(), entries_.end(), [&](const Entry& e) { return e.frame == frame; });
  CHANGEDET_IO_CHECK(it != entries_.end(), reader_->path() << ": frame " << frame << " is not an SBoW keyframe");
  const std::string name = kf_section(frame);
  const auto v = reader_->view(name);
  ByteReader r(v.data, v.size, reader_->path() + ": section '" + name + "'");
  const std::uint32_t version = r.get_u32();
  CHANGEDET_IO_CHECK(version == 1 || version == 2,
                     r.context() << ": unknown layout version " << version
                                 << (version > kNewestKeyframeLayout ? " (a newer changedet wrote it)" : "")
                                 << "; this build reads layouts 1 and 2");
  CHANGEDET_IO_CHECK(version == static_cast<std::uint32_t>(it->layout),
                     r.context() << ": layout " << version << ", the index 'sbow.index' says "
                                 << static_cast<int>(it->layout));
  const KeyframeLayout layout = it->layout;
  ImageFeatures f;
  f.frame = r.get_i32();
  CHANGEDET_IO_CHECK(f.frame == frame, r.context() << ": holds frame " << f.frame << ", expected " << frame);
  const int bits = r.get_i32();
  CHANGEDET_IO_CHECK(bits == projection_.bits(),
                     r.context() << ": " << bits << "-bit codes, the projection has " << projection_.bits());
  f.anomaly = it->anomaly;
  f.image_width = it->image_width;
  f.image_height = it->image_height;
  int shift = 0;
  if (layout == KeyframeLayout::Packed) {
    shift = r.get_u8();
    const int expected = position_shift(f.image_width, f.image_height);
    CHANGEDET_IO_CHECK(shift == expected, r.context() << ": position step 2^-" << shift << " px, a "
                                                      << f.image_width << "x" << f.image_height
                                                      << " image's is 2^-" << expected);
  }
  const std::size_t words = static_cast<std::size_t>((bits + 63) / 64);
  const std::size_t n = r.get_count(keypoint_bytes(layout) + words * 8, "feature");
  CHANGEDET_IO_CHECK(n == it->features, r.context() << ": " << n << " features, the index says " << it->features);
  f.keypoints.resize(n);
  // An extractor's keypoints lie in its image; far outside it a map is damaged (and
  // positions near 1e30 would overflow the grid arithmetic of the scorers).
  // (A map written without image sizes is bounded by the largest image a map may hold.)
  const float w = static_cast<float>(f.image_width > 0 ? f.image_width : kMaxImageSide);
  const float h = static_cast<float>(f.image_height > 0 ? f.image_height : kMaxImageSide);
  for (std::size_t i = 0; i < n; ++i) {
    Keypoint& k = f.keypoints[i];
    if (layout == KeyframeLayout::Packed) {
      PackedKeypoint p;
      p.x = r.get_u16();
      p.y = r.get_u16();
      p.scale = r.get_u8();
      p.angle = r.get_u8();
      p.response = r.get_u16();
      CHANGEDET_IO_CHECK((p.response & 0x7F80u) != 0x7F80u,
                         r.context() << ": keypoint " << i << " has a non-finite response (bfloat16 0x" << std::hex
                                     << p.response << std::dec << ")");
      k = unpack(p, shift);
    } else {
      k.x = r.get_f32();
      k.y = r.get_f32();
      k.scale = r.get_f32();
      k.angle = r.get_f32();
      k.response = r.get_f32();
    }
    CHANGEDET_IO_CHECK(std::isfinite(k.x) && std::isfinite(k.y) && std::isfinite(k.scale) && k.scale > 0,
                       r.context() << ": keypoint with non-finite or non-positive values");
    CHANGEDET_IO_CHECK(k.x >= -w && k.x <= 2 * w && k.y >= -h && k.y <= 2 * h && k.scale <= 4 * std::max(w, h),
                       r.context() << ": keypoint (" << k.x << ", " << k.y << ", scale " << k.scale
                                   << ") outside its " << f.image_width << "x" << f.image_height << " image");
  }
  f.codes = BinaryCodes(bits, n);
  for (std::size_t i = 0; i < n; ++i) {
    std::uint64_t* cw = f.codes.row(i);
    for (std::size_t j = 0; j < words; ++j) cw[j] = r.get_u64();
    if (bits % 64) {
      CHANGEDET_IO_CHECK((cw[words - 1] >> (bits % 64)) == 0, r.context() << ": code " << i << " has padding bits set");
    }
  }
  r.expect_end();
  return f;
}

}  // namespace changedet::sbow
