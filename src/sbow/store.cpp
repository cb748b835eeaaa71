// Per-image features, the extractor, and the keyframe store as map-file sections.
#include <algorithm>
#include <cmath>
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

std::vector<std::uint8_t> serialize_keyframe(const ImageFeatures& f) {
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
  return w.take();
}

}  // namespace

void save_keyframes(MapFileWriter& writer, const RandomProjection& projection,
                    const std::vector<ImageFeatures>& keyframes) {
  std::set<int> frames;
  for (const ImageFeatures& f : keyframes) {
    f.check();
    CHANGEDET_CHECK(f.frame >= 0, "save_keyframes: keyframe frame index must be >= 0, got " << f.frame);
    CHANGEDET_CHECK(frames.insert(f.frame).second, "save_keyframes: frame " << f.frame << " given twice");
    CHANGEDET_CHECK(f.empty() || f.codes.bits() == projection.bits(),
                    "save_keyframes: frame " << f.frame << " has " << f.codes.bits() << "-bit codes, the projection "
                                             << projection.bits());
  }
  writer.add_section("sbow.projection", projection.serialize());
  ByteWriter idx;
  idx.put_u32(1);
  idx.put_u64(keyframes.size());
  for (const ImageFeatures& f : keyframes) {
    idx.put_i32(f.frame);
    idx.put_u8(f.anomaly ? 1 : 0);
    idx.put_i32(f.image_width);
    idx.put_i32(f.image_height);
    idx.put_u64(f.keypoints.size());
  }
  writer.add_section("sbow.index", idx.take());
  for (const ImageFeatures& f : keyframes) {
    ImageFeatures g = f;
    if (g.codes.bits() == 0) g.codes = BinaryCodes(projection.bits(), 0);
    writer.add_section(kf_section(f.frame), serialize_keyframe(g));
  }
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
  CHANGEDET_IO_CHECK(version == 1, r.context() << ": unknown layout version " << version);
  const std::size_t n = r.get_count(4 + 1 + 4 + 4 + 8, "keyframe");
  std::set<int> seen;
  for (std::size_t i = 0; i < n; ++i) {
    Entry e;
    e.frame = r.get_i32();
    e.anomaly = r.get_u8() != 0;
    e.image_width = r.get_i32();
    e.image_height = r.get_i32();
    e.features = static_cast<std::size_t>(r.get_u64());
    CHANGEDET_IO_CHECK(e.frame >= 0 && seen.insert(e.frame).second,
                       r.context() << ": bad or repeated keyframe frame " << e.frame);
    CHANGEDET_IO_CHECK(reader.has_section(kf_section(e.frame)),
                       r.context() << ": keyframe " << e.frame << " has no section '" << kf_section(e.frame) << "'");
    // Bounded by what the file holds: a feature takes 20 bytes plus its code in its section.
    const std::uint64_t kf_bytes = reader.info(kf_section(e.frame)).size;
    const std::uint64_t per_feature = 20 + 8 * static_cast<std::uint64_t>((projection_.bits() + 63) / 64);
    CHANGEDET_IO_CHECK(e.features <= kf_bytes / per_feature,
                       r.context() << ": keyframe " << e.frame << " claims " << e.features << " features, its section of "
                                   << kf_bytes << " bytes holds at most " << kf_bytes / per_feature);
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
  CHANGEDET_IO_CHECK(version == 1, r.context() << ": unknown layout version " << version);
  ImageFeatures f;
  f.frame = r.get_i32();
  CHANGEDET_IO_CHECK(f.frame == frame, r.context() << ": holds frame " << f.frame << ", expected " << frame);
  const int bits = r.get_i32();
  CHANGEDET_IO_CHECK(bits == projection_.bits(),
                     r.context() << ": " << bits << "-bit codes, the projection has " << projection_.bits());
  const std::size_t words = static_cast<std::size_t>((bits + 63) / 64);
  const std::size_t n = r.get_count(5 * 4 + words * 8, "feature");
  CHANGEDET_IO_CHECK(n == it->features, r.context() << ": " << n << " features, the index says " << it->features);
  f.anomaly = it->anomaly;
  f.image_width = it->image_width;
  f.image_height = it->image_height;
  f.keypoints.resize(n);
  for (Keypoint& k : f.keypoints) {
    k.x = r.get_f32();
    k.y = r.get_f32();
    k.scale = r.get_f32();
    k.angle = r.get_f32();
    k.response = r.get_f32();
    CHANGEDET_IO_CHECK(std::isfinite(k.x) && std::isfinite(k.y) && std::isfinite(k.scale) && k.scale > 0,
                       r.context() << ": keypoint with non-finite or non-positive values");
    // An extractor's keypoints lie in its image; far outside it a map is damaged (and
    // positions near 1e30 would overflow the grid arithmetic of the scorers).
    // (A map written without image sizes is bounded by the largest image a map may hold.)
    const float w = static_cast<float>(f.image_width > 0 ? f.image_width : kMaxImageSide);
    const float h = static_cast<float>(f.image_height > 0 ? f.image_height : kMaxImageSide);
    CHANGEDET_IO_CHECK(k.x >= -w && k.x <= 2 * w && k.y >= -h && k.y <= 2 * h && k.scale <= 4 * std::max(w, h),
                       r.context() << ": keypoint (" << k.x << ", " << k.y << ", scale " << k.scale
                                   << ") outside its " << f.image_width << "x" << f.image_height << " image");
  }
  f.codes = BinaryCodes(bits, n);
  for (std::size_t i = 0; i < n; ++i) {
    std::uint64_t* w = f.codes.row(i);
    for (std::size_t j = 0; j < words; ++j) w[j] = r.get_u64();
    if (bits % 64) {
      CHANGEDET_IO_CHECK((w[words - 1] >> (bits % 64)) == 0, r.context() << ": code " << i << " has padding bits set");
    }
  }
  r.expect_end();
  return f;
}

}  // namespace changedet::sbow
