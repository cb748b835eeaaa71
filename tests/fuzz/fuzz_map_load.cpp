// Fuzz target: ChangeDetector::load end to end, then queries on the loaded map.
//
// Input: a list of map sections (fuzz::parse_section_list), written into a valid container
// with fresh CRCs, so the fuzzed bytes reach every parser a load runs (meta JSON,
// map.frames, egomotion.odometry, motion_prior.vocabulary, bolcf.*, sbow.*). The map is
// loaded with its own parameters and with given query options; an accepted map must then
// serve keyframe features (lazily parsed sbow.kf.<frame> sections), motion-prior tests and,
// when its extractor and image size are small, detect on a test image of the map's size.
#include <cmath>

#include <opencv2/imgproc.hpp>

#include "changedet/changedet.hpp"
#include "fuzz_util.hpp"

namespace {

using namespace changedet;

// A textured test image of the map's size (queries must have it), made once per size.
cv::Mat probe_image(cv::Size size) {
  static cv::Mat base = [] {
    cv::Mat m(480, 640, CV_8UC3);
    cv::RNG rng(11);
    rng.fill(m, cv::RNG::UNIFORM, 0, 256);
    cv::GaussianBlur(m, m, cv::Size(0, 0), 2.0);
    for (int k = 0; k < 12; ++k) {
      cv::rectangle(m, cv::Rect(20 + 50 * k, 30 + 31 * (k % 5), 28, 40), cv::Scalar(240, 240, 240), cv::FILLED);
      cv::circle(m, cv::Point(40 + 47 * k, 300 - 17 * (k % 7)), 14, cv::Scalar(20, 30, 40), cv::FILLED);
    }
    return m;
  }();
  cv::Mat out;
  cv::resize(base, out, size, 0, 0, cv::INTER_AREA);
  return out;
}

// The extractor stored in the map runs on every query; only cheap ones are run here.
bool cheap_to_query(const ChangeDetector& d) {
  const LocalFeatureOptions& o = d.localizer().extractor().options();
  const cv::Size s = d.image_size();
  return o.type == "dense_rootsift" && o.grid_cols * o.grid_rows <= 1024 && o.image_width <= 640 &&
         d.localizer().vocabulary().size() <= 100000 && s.width >= 16 && s.width <= 640 && s.height >= 16 &&
         s.height <= 480;
}

void exercise(const ChangeDetector& d) {
  fuzz::expect(d.has_map(), "loaded detector has no map");
  const auto& frames = d.frames();
  for (std::size_t i = 0; i < frames.size(); ++i) {
    fuzz::expect(frames[i].index == static_cast<int>(i), "frame index differs from its position");
    if (frames[i].pose) fuzz::expect(frames[i].pose->finite(), "non-finite pose accepted");
  }
  const std::vector<int> kf = d.keyframes();
  for (std::size_t i = 0; i < kf.size() && i < 16; ++i) {
    fuzz::accepts([&] {
      const sbow::ImageFeatures f = d.keyframe_features(kf[i]);
      fuzz::expect(f.frame == kf[i], "keyframe features of another frame");
      f.check();
    });
  }
  if (const auto prior = d.motion_prior()) {
    fuzz::accepts([&] { prior->is_anomalous(5.f, 6.f, 7.f, 8.f, std::max(1, d.image_size().width)); });
  }
  std::vector<QueryResult> fake;
  for (int f : {0, 3, 1000000}) fake.push_back({f, 1.0});
  for (int r : d.references_for(fake))
    fuzz::expect(std::find(kf.begin(), kf.end(), r) != kf.end(), "reference that is not a keyframe");
  if (!cheap_to_query(d)) return;
  fuzz::accepts([&] {
    const DetectionResult res = d.detect(probe_image(d.image_size()));
    fuzz::expect(!res.localization.empty() || d.localizer().index().size() == 0, "detect: no localization");
    for (int r : res.references)
      fuzz::expect(std::find(kf.begin(), kf.end(), r) != kf.end(), "detect: reference that is not a keyframe");
    for (const auto& f : res.features)
      fuzz::expect(!std::isnan(f.likelihood), "detect: NaN likelihood");
  });
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  fuzz::clear_temp_dir();
  MapFileWriter w;
  for (const auto& [name, bytes] : fuzz::parse_section_list(data, size)) w.add_section(name, bytes);
  const std::string path = fuzz::temp_dir() + "/load.map";
  w.write(path);
  fuzz::accepts([&] { exercise(ChangeDetector::load(path)); });
  fuzz::accepts([&] {
    ChangeDetectorOptions q;
    q.localization.top_r = 3;
    q.scorer.k = 2;
    exercise(ChangeDetector::load(path, q));
  });
  return 0;
}
