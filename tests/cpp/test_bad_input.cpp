// Bad input at every public C++ entry point (issue #9): each input gets a clear error
// (an exception naming the value) or a documented behaviour that the test checks. Every
// input tried is printed as a "[tried]" line (reliability.hpp) for docs/reliability.md.
#include <algorithm>
#include <array>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <mutex>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/changedet.hpp"
#include "changedet/sim.hpp"
#include "facade_fixture.hpp"
#include "reliability.hpp"
#include "test_util.hpp"

using namespace changedet;
namespace fs = std::filesystem;

namespace {

const float kNaN = std::numeric_limits<float>::quiet_NaN();
const float kInf = std::numeric_limits<float>::infinity();

// A textured test image (smooth noise), the kind of frame every component accepts.
cv::Mat textured(int w = 320, int h = 240, int type = CV_8UC3, int seed = 1) {
  cv::Mat m(h, w, type);
  cv::RNG rng(seed);
  rng.fill(m, cv::RNG::UNIFORM, 0, 256);
  cv::GaussianBlur(m, m, cv::Size(0, 0), 1.5);
  return m;
}

// A 20000 x 20000 image header. The entry points must refuse it from its size alone: the
// pixels behind it are a small buffer, so a missing size check reads out of bounds and the
// test fails (under ASan at once).
cv::Mat huge_image() {
  static unsigned char buffer[64] = {0};
  return cv::Mat(20000, 20000, CV_8UC1, buffer);
}

// Sky: a smooth vertical gradient, no corner anywhere.
cv::Mat sky(int w = 320, int h = 240) {
  cv::Mat m(h, w, CV_8UC3);
  for (int y = 0; y < h; ++y) m.row(y).setTo(cv::Scalar(230, 200 - 40.0 * y / h, 150 - 60.0 * y / h));
  return m;
}

struct BadImage {
  std::string name;
  cv::Mat image;
};

// The images every image entry point must refuse with std::invalid_argument.
std::vector<BadImage> refused_images() {
  return {{"empty image", cv::Mat()},
          {"16-bit image (CV_16UC1)", cv::Mat(64, 64, CV_16UC1, cv::Scalar(1000))},
          {"float image (CV_32FC3)", cv::Mat(64, 64, CV_32FC3, cv::Scalar::all(0.5))},
          {"2-channel image (CV_8UC2)", cv::Mat(64, 64, CV_8UC2, cv::Scalar::all(9))},
          {"20000x20000 image", huge_image()}};
}

std::string needle_for(const std::string& name) {
  if (name.find("empty") != std::string::npos) return "empty";
  if (name.find("20000") != std::string::npos) return "20000x20000";
  if (name.find("2-channel") != std::string::npos) return "CV_8UC2";
  if (name.find("16-bit") != std::string::npos) return "CV_16UC1";
  return "CV_32FC3";
}

template <typename F>
void refuses_bad_images(const std::string& entry, F&& f) {
  for (const auto& b : refused_images()) CHANGEDET_REJECTS_ARG(entry, b.name, f(b.image), needle_for(b.name));
}

// A folder sequence of `n` images written by `make(i)`, with calib.txt.
std::string write_sequence(const std::string& name, int n, const std::function<cv::Mat(int)>& make) {
  const std::string dir = test::temp_dir(name);
  fs::create_directories(dir + "/images");
  cv::Mat first;
  for (int i = 0; i < n; ++i) {
    const cv::Mat m = make(i);
    if (i == 0) first = m;
    char file[32];
    std::snprintf(file, sizeof file, "/images/%06d.png", i);
    REQUIRE(cv::imwrite(dir + file, m));
  }
  std::ofstream(dir + "/calib.txt") << 0.8 * first.cols << " " << 0.8 * first.cols << " " << first.cols / 2.0 << " "
                                    << first.rows / 2.0 << "\n";
  return dir;
}

// Frames of the facade loop (a moving camera in the simulated town), as a short sequence.
std::string loop_excerpt(const std::string& name, int n) {
  const auto seq = Sequence::Open(test::facade_dataset());
  return write_sequence(name, n, [&](int i) { return seq->load_image(static_cast<std::size_t>(i)); });
}

ChangeDetectorOptions tiny_options() {
  ChangeDetectorOptions o;
  o.motion_prior.database_size = 500;
  o.motion_prior.rounds = 2;
  o.motion_prior.words = 50;
  o.bolcf.vocabulary.words = 64;
  return o;
}

}  // namespace

// ---- core ------------------------------------------------------------------------------

TEST_CASE("bad input: check_image and the image limits", "[bad_input][core]") {
  refuses_bad_images("check_image", [](const cv::Mat& m) { check_image(m, "check_image"); });
  CHANGEDET_REJECTS_ARG("check_image", "1x1 image with min_side 16", check_image(cv::Mat(1, 1, CV_8UC1), "q", 16),
                        "too small");
  static unsigned char buf[64];
  CHANGEDET_REJECTS_ARG("check_image", "16385x10 image (side limit)", check_image(cv::Mat(10, 16385, CV_8UC1, buf), "q"),
                        "16385x10");
  CHANGEDET_REJECTS_ARG("check_image", "3-D matrix", check_image(cv::Mat(std::vector<int>{4, 4, 4}, CV_8UC1), "q"),
                        "2-D");
  check_image(cv::Mat(1, 1, CV_8UC4), "q");
  check_image(textured(8000, 5000, CV_8UC1), "q");
  test::tried("check_image", "1x1 BGRA, 8000x5000 gray", "accepted (limits: 16384 per side, 40e6 pixels)");
}

TEST_CASE("bad input: every image entry point refuses a 20000x20000 frame", "[bad_input]") {
  // Before the limit, such a frame was processed: SBoW extraction peaks near 80 bytes a
  // pixel (1.0 GB measured at 4096x3072), ~32 GB here.
  const cv::Mat huge = huge_image();
  const auto refuses = [&](const std::string& entry, const std::function<void()>& f) {
    CHANGEDET_REJECTS_ARG(entry, "20000x20000 image", f(), "20000x20000");
  };
  refuses("KltTracker::process", [&] { KltTracker().process(huge); });
  refuses("LocalFeatureExtractor::extract", [&] { LocalFeatureExtractor::Create({})->extract(huge); });
  refuses("sbow::FeatureExtractor::extract", [&] { sbow::FeatureExtractor().extract(huge); });
  refuses("sbow::render_overlay", [&] { sbow::render_overlay(huge, {}); });
  test::fixed("No image size limit: a 20000x20000 frame went into the tracker, BoLCF and SBoW (about 32 GB at "
              "SBoW's ~80 bytes a pixel). Now every image entry point refuses more than 16384 px a side or 40e6 px "
              "(check_image), Python before copying the array");
}

TEST_CASE("bad input: sequence readers", "[bad_input][core]") {
  const std::string root = test::temp_dir("bad_sequence");
  CHANGEDET_REJECTS_IO("Sequence::Open", "missing path", Sequence::Open(root + "/nope"), "no such file");
  CHANGEDET_REJECTS_IO("Sequence::Open", "empty folder", Sequence::Open(root), "not a sequence folder");
  fs::create_directories(root + "/images");
  {
    const auto empty = Sequence::Open(root);
    REQUIRE(empty->size() == 0);
    test::tried("Sequence::Open", "images/ without images", "a sequence of 0 frames (build_map refuses it)");
  }
  for (int i = 0; i < 3; ++i) cv::imwrite(root + "/images/00000" + std::to_string(i) + ".png", textured(32, 24));
  std::ofstream(root + "/poses.txt") << "1 0 0 0 0 1 0 0 0 0 1 0\n";
  CHANGEDET_REJECTS_IO("Sequence::Open", "poses.txt with 1 pose for 3 images", Sequence::Open(root), "1 poses for 3 images");
  std::ofstream(root + "/poses.txt") << "1 0 0 0 0 1 0 0 0 0 1 nan\n1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n";
  CHANGEDET_REJECTS_IO("Sequence::Open", "poses.txt with NaN", Sequence::Open(root), "non-finite");
  fs::remove(root + "/poses.txt");
  std::ofstream(root + "/calib.txt") << "0 0 16 12\n";
  CHANGEDET_REJECTS_IO("Sequence::Open", "calib.txt with fx = 0", Sequence::Open(root), "fx");
  std::ofstream(root + "/calib.txt") << "20 20 16 12\n";
  const auto seq = Sequence::Open(root);
  REQUIRE(seq->size() == 3);
  CHANGEDET_REJECTS_ARG("Sequence::load_image", "index beyond the sequence", seq->load_image(3), "out of range");
  fs::remove(root + "/images/000001.png");
  CHANGEDET_REJECTS_IO("Sequence::load_image", "image deleted after open", seq->load_image(1), "000001.png");
  std::ofstream(root + "/images/000002.png") << "not a png at all";
  CHANGEDET_REJECTS_IO("Sequence::load_image", "corrupt image file", seq->load_image(2), "000002.png");
  CHANGEDET_REJECTS_IO("read_poses_file", "missing file", read_poses_file(root + "/none.txt"), "none.txt");
  CHANGEDET_REJECTS_IO("VideoSequence", "a text file as a video", Sequence::Open(root + "/calib.txt"), "calib.txt");
}

TEST_CASE("bad input: image files", "[bad_input][core]") {
  const std::string dir = test::temp_dir("bad_image_files");
  const cv::Mat img = textured(96, 64);
  std::vector<std::uint8_t> png, jpg;
  REQUIRE(cv::imencode(".png", img, png));
  REQUIRE(cv::imencode(".jpg", img, jpg));
  const auto write = [&](const std::string& name, const std::vector<std::uint8_t>& b) {
    std::ofstream(dir + "/" + name, std::ios::binary).write(reinterpret_cast<const char*>(b.data()), b.size());
    return dir + "/" + name;
  };
  REQUIRE(cv::norm(read_image_file(write("ok.png", png)), img, cv::NORM_INF) == 0);
  REQUIRE(read_image_file(write("ok.jpg", jpg)).size() == img.size());
  REQUIRE(read_image_file(dir + "/ok.png", cv::IMREAD_GRAYSCALE).channels() == 1);
  test::tried("read_image_file", "valid PNG and JPEG", "decoded as cv::imread does");

  // What OpenCV alone does with a truncated JPEG: a partly grey image and a libjpeg warning.
  const std::vector<std::uint8_t> half_jpg(jpg.begin(), jpg.begin() + jpg.size() / 2);
  const bool opencv_decodes_truncated_jpeg = !cv::imdecode(half_jpg, cv::IMREAD_COLOR).empty();
  CHANGEDET_REJECTS_IO("read_image_file", "JPEG cut in half", read_image_file(write("half.jpg", half_jpg)),
                       "truncated JPEG");
  const std::vector<std::uint8_t> half_png(png.begin(), png.begin() + png.size() / 2);
  CHANGEDET_REJECTS_IO("read_image_file", "PNG cut in half", read_image_file(write("half.png", half_png)), "half.png");
  std::vector<std::uint8_t> flipped = png;
  flipped[flipped.size() / 2] ^= 0x10;
  CHANGEDET_REJECTS_IO("read_image_file", "PNG with one flipped bit", read_image_file(write("flip.png", flipped)), "CRC");
  // A valid PNG whose header says 100000 x 100000 (CRC fixed up): refused before decoding.
  std::vector<std::uint8_t> huge = png;
  for (int k = 0; k < 2; ++k) {
    const std::uint32_t v = 100000;
    for (int i = 0; i < 4; ++i) huge[16 + 4 * k + i] = static_cast<std::uint8_t>(v >> (24 - 8 * i));
  }
  const std::uint32_t crc = crc32(&huge[12], 17);
  for (int i = 0; i < 4; ++i) huge[29 + i] = static_cast<std::uint8_t>(crc >> (24 - 8 * i));
  CHANGEDET_REJECTS_IO("read_image_file", "PNG header declaring 100000x100000", read_image_file(write("huge.png", huge)),
                       "100000x100000");
  CHANGEDET_REJECTS_IO("read_image_file", "missing file", read_image_file(dir + "/none.png"), "none.png");
  CHANGEDET_REJECTS_IO("read_image_file", "empty file", read_image_file(write("empty.png", {})), "empty");
  CHANGEDET_REJECTS_IO("read_image_file", "text file named .png", read_image_file(write("text.png", {'h', 'i'})),
                       "cannot decode");
  test::fixed(std::string("Image files went to cv::imread unchecked: a missing file printed an OpenCV warning, a "
                          "corrupt PNG libpng's error (extra stderr lines beside the CLI's one), ") +
              (opencv_decodes_truncated_jpeg ? "a truncated JPEG decoded into a partly grey image (a silent wrong frame), "
                                             : "") +
              "a PNG header of 100000x100000 asked for a 30 GB buffer. read_image_file (sequences, the CLI, the "
              "evaluation) refuses them first, IoError naming the file");
}

TEST_CASE("bad input: core value types", "[bad_input][core]") {
  FeatureSet fs;
  fs.keypoints.resize(2);
  fs.descriptors = cv::Mat(2, 4, CV_32F, cv::Scalar(0));
  fs.descriptors.at<float>(1, 2) = kNaN;
  CHANGEDET_REJECTS_ARG("FeatureSet::check", "NaN descriptor", fs.check(), "NaN");
  fs.descriptors.at<float>(1, 2) = kInf;
  CHANGEDET_REJECTS_ARG("FeatureSet::check", "Inf descriptor", fs.check(), "Inf");
  fs.descriptors = cv::Mat(3, 4, CV_32F, cv::Scalar(0));
  CHANGEDET_REJECTS_ARG("FeatureSet::check", "3 descriptor rows for 2 keypoints", fs.check(), "2 keypoints");
  std::array<double, 12> p{1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
  p[3] = std::nan("");
  CHANGEDET_REJECTS_ARG("Pose::from_row_major", "NaN translation", Pose::from_row_major(p), "non-finite");
  CHANGEDET_REJECTS_ARG("CameraIntrinsics::check", "fx = NaN", CameraIntrinsics(std::nan(""), 1, 0, 0).check(), "fx");
  CHANGEDET_REJECTS_ARG("CameraIntrinsics::check", "fy = -1", CameraIntrinsics(1, -1, 0, 0).check(), "fy");
  const Box nan_box(std::nan(""), 0, 10, 10);
  REQUIRE(nan_box.clipped(100, 100).empty());
  test::tried("Box::clipped", "NaN corner", "an empty box (dropped by clip_boxes)");
}

TEST_CASE("bad input: map files", "[bad_input][core]") {
  const std::string dir = test::temp_dir("bad_map_files");
  CHANGEDET_REJECTS_IO("MapFileReader", "missing file", MapFileReader(dir + "/none.map"), "none.map");
  CHANGEDET_REJECTS_IO("MapFileReader", "a folder", MapFileReader(dir), "not a regular file");
  std::ofstream(dir + "/empty.map").flush();
  CHANGEDET_REJECTS_IO("MapFileReader", "empty file", MapFileReader(dir + "/empty.map"), "shorter than the 48-byte header");
  MapFileWriter w;
  w.add_section("x", {1, 2, 3});
  CHANGEDET_REJECTS_IO("MapFileWriter::write", "path in a missing folder", w.write(dir + "/no/such/dir/m.map"),
                       "cannot create temp file");
  CHANGEDET_REJECTS_IO("MapFileWriter::write", "path that is a folder", w.write(dir), dir);
  REQUIRE(fs::is_directory(dir));
  std::vector<std::uint8_t> bytes(16, 0xFF);
  ByteReader r(bytes, "test bytes");
  CHANGEDET_REJECTS_IO("ByteReader::get_count", "count 2^64-1 in 16 bytes", r.get_count(4, "thing"), "exceeds");
}

// ---- egomotion -------------------------------------------------------------------------

TEST_CASE("bad input: tracker and visual odometry", "[bad_input][egomotion]") {
  refuses_bad_images("KltTracker::process", [](const cv::Mat& m) { KltTracker().process(m); });
  const CameraIntrinsics cam(256, 256, 160, 120, 320, 240);
  refuses_bad_images("VisualOdometry::process", [&](const cv::Mat& m) { VisualOdometry(cam).process(m); });
  CHANGEDET_REJECTS_ARG("VisualOdometry", "camera with fx = NaN", VisualOdometry(CameraIntrinsics(std::nan(""), 1, 0, 0)),
                        "fx");
  {
    KltTracker t;
    const TrackerFrameStats s = t.process(cv::Mat(1, 1, CV_8UC1, cv::Scalar(7)));
    REQUIRE(s.active == 0);
    test::tried("KltTracker::process", "1x1 image", "no tracks (blank frame)");
  }
  {
    KltTracker t;
    t.process(textured());
    CHANGEDET_REJECTS_ARG("KltTracker::process", "frame size changing 320x240 -> 160x120",
                          t.process(textured(160, 120)), "160x120");
  }
  for (const auto& [name, img] : std::vector<std::pair<std::string, cv::Mat>>{
           {"all-black frames", cv::Mat(240, 320, CV_8UC3, cv::Scalar::all(0))},
           {"saturated frames", cv::Mat(240, 320, CV_8UC3, cv::Scalar::all(255))},
           {"sky frames (smooth gradient)", sky()}}) {
    VisualOdometry vo(cam);
    vo.process(textured());
    const OdometryFrame f1 = vo.process(img);
    const OdometryFrame f2 = vo.process(img);
    INFO(name << ": " << to_string(f1.status) << ", " << to_string(f2.status));
    REQUIRE(f2.status != OdometryStatus::Ok);
    REQUIRE(f2.R.allFinite());
    REQUIRE(f2.t.allFinite());
    REQUIRE(f2.t.norm() == 0);
    test::tried("VisualOdometry::process", name, "status " + to_string(f2.status) + ", identity motion, no NaN");
  }
  {
    VisualOdometry vo(cam);
    const OdometryFrame f = vo.process(textured(320, 240, CV_8UC4));
    REQUIRE(f.status == OdometryStatus::FirstFrame);
    test::tried("VisualOdometry::process", "4-channel (BGRA) frame", "accepted (converted to gray)");
  }
  std::vector<cv::Point2f> a(40), b(40);
  for (int i = 0; i < 40; ++i) a[i] = b[i] = cv::Point2f(float(i * 7 % 300), float(i * 13 % 220));
  b[5].x = kNaN;
  CHANGEDET_REJECTS_ARG("estimate_relative_motion", "NaN point", estimate_relative_motion(a, b, cam), "finite");
  b.pop_back();
  CHANGEDET_REJECTS_ARG("estimate_relative_motion", "39 points against 40", estimate_relative_motion(a, b, cam), "40");
  const std::vector<cv::Point2f> few(3, cv::Point2f(5, 5));
  REQUIRE(estimate_relative_motion(few, few, cam).status == OdometryStatus::TooFewTracks);
  test::tried("estimate_relative_motion", "3 correspondences", "status too_few_tracks");
  CHANGEDET_REJECTS_ARG("curvature", "odd window 3", curvature(std::vector<Pose>(20), 3), "3");
  std::vector<Eigen::Vector3d> c(20, Eigen::Vector3d::Zero());
  c[4].x() = std::nan("");
  CHANGEDET_REJECTS_ARG("curvature", "NaN camera centre", curvature(c, 10), "finite");
}

TEST_CASE("bad input: visual odometry over a sequence with a broken image", "[bad_input][egomotion]") {
  const std::string dir = write_sequence("bad_vo_seq", 6, [](int i) { return textured(160, 120, CV_8UC3, i); });
  std::ofstream(dir + "/images/000003.png") << "garbage";
  const auto seq = Sequence::Open(dir);
  VisualOdometry vo(*seq->intrinsics());
  CHANGEDET_REJECTS_IO("VisualOdometry::run", "sequence with a corrupt image", vo.run(*seq), "000003.png");
}

// ---- motion prior ----------------------------------------------------------------------

TEST_CASE("bad input: motion prior", "[bad_input][motion_prior]") {
  MotionPriorLearner learner;
  CHANGEDET_REJECTS_RUNTIME("MotionPriorLearner::learn", "no features collected", learner.learn(), "no");
  Track t;
  t.start_frame = 0;
  for (int i = 0; i < 30; ++i) t.points.emplace_back(100.f + i, 50.f);
  CHANGEDET_REJECTS_ARG("MotionPriorLearner::add_tracks", "image width 0", learner.add_tracks({t}, {}, 0), "width");
  CHANGEDET_REJECTS_ARG("MotionPriorLearner::add_tracks", "anomaly flags for 5 of 30 frames",
                        learner.add_tracks({t}, std::vector<bool>(5, false), 640), "anomaly");
  Track bad = t;
  bad.points[12].x = kNaN;
  learner.add_tracks({bad}, {}, 640);
  REQUIRE(learner.stats().features_skipped_invalid > 0);
  for (const auto& f : learner.features()) REQUIRE(f.finite());
  test::tried("MotionPriorLearner::add_tracks", "track with a NaN point",
              "features through it skipped, counted in features_skipped_invalid");
  CHANGEDET_REJECTS_ARG("MotionPriorLearner::add_features", "NaN feature",
                        learner.add_features({MotionFeature(1, 2, kNaN, 4)}, 640), "finite");
  CHANGEDET_REJECTS_ARG("MotionVocabulary", "NaN word", MotionVocabulary({MotionFeature(kNaN, 0, 0, 0)}, 640), "finite");
  CHANGEDET_REJECTS_ARG("MotionVocabulary", "image width 0", MotionVocabulary({MotionFeature(1, 0, 0, 0)}, 0), "width");
  const MotionVocabulary v({MotionFeature(10, 10, 12, 10), MotionFeature(50, 50, 55, 52)}, 640);
  CHANGEDET_REJECTS_ARG("MotionVocabulary::nearest_distance", "NaN query",
                        v.nearest_distance(MotionFeature(kNaN, 1, 1, 1), 640), "finite");
  CHANGEDET_REJECTS_ARG("MotionVocabulary::is_anomalous", "Inf query", v.is_anomalous(kInf, 1, 1, 1, 640), "finite");
  CHANGEDET_REJECTS_ARG("MotionVocabulary::is_anomalous", "image width 0", v.is_anomalous(1, 1, 1, 1, 0), "width");
  CHANGEDET_REJECTS_ARG("cluster_motion_features", "NaN feature",
                        cluster_motion_features({MotionFeature(kNaN, 0, 0, 0), MotionFeature(1, 1, 1, 1)}, {}), "finite");
  const MotionVocabulary empty;
  REQUIRE(empty.is_anomalous(1, 2, 3, 4, 640));
  test::tried("MotionVocabulary::is_anomalous", "empty vocabulary", "every motion anomalous (documented)");
}

// ---- BoLCF -----------------------------------------------------------------------------

TEST_CASE("bad input: BoLCF extractor, vocabulary and index", "[bad_input][bolcf]") {
  const auto ex = LocalFeatureExtractor::Create(LocalFeatureOptions{});
  refuses_bad_images("LocalFeatureExtractor::extract", [&](const cv::Mat& m) { ex->extract(m); });
  for (const auto& [name, img] : std::vector<std::pair<std::string, cv::Mat>>{
           {"1x1 image", cv::Mat(1, 1, CV_8UC3, cv::Scalar::all(80))},
           {"2000x1 strip", textured(2000, 1, CV_8UC1)},
           {"40x320 (8 times taller than wide)", textured(40, 320, CV_8UC1)},
           {"all-black image", cv::Mat(240, 320, CV_8UC3, cv::Scalar::all(0))},
           {"saturated image", cv::Mat(240, 320, CV_8UC3, cv::Scalar::all(255))},
           {"sky image", sky()}}) {
    INFO(name);
    const LocalFeatures f = ex->extract(img);
    REQUIRE(f.size() == 169);
    REQUIRE(cv::checkRange(f.descriptors));
    test::tried("LocalFeatureExtractor::extract", name, "169 finite descriptors");
  }
  CHANGEDET_REJECTS_ARG("LocalFeatureExtractor::extract", "1x2000 strip", ex->extract(textured(1, 2000, CV_8UC1)),
                        "640000 rows");
  CHANGEDET_REJECTS_ARG("LocalFeatureExtractor::extract", "16x16384 image (the facade's smallest side)",
                        ex->extract(textured(16, 16384, CV_8UC1)), "16x16384");
  test::fixed("LocalFeatureExtractor (dense RootSIFT) resized every image to 320 columns whatever its shape: a 1x2000 "
              "strip became 320x640000 (83 s and gigabytes in a test run), a 16x16384 facade query 320x327680; images "
              "more than 8 times taller than wide are now refused");
  {
    const cv::Mat bgr = textured();
    cv::Mat bgra;
    cv::cvtColor(bgr, bgra, cv::COLOR_BGR2BGRA);
    REQUIRE(cv::norm(ex->extract(bgr).descriptors, ex->extract(bgra).descriptors, cv::NORM_INF) == 0);
    const cv::Mat big = textured(640, 480);
    const cv::Mat roi = big(cv::Rect(10, 20, 320, 240));
    REQUIRE_FALSE(roi.isContinuous());
    REQUIRE(cv::norm(ex->extract(roi).descriptors, ex->extract(roi.clone()).descriptors, cv::NORM_INF) == 0);
    test::tried("LocalFeatureExtractor::extract", "BGRA image; non-contiguous ROI", "the same descriptors as BGR / a copy");
  }

  cv::Mat train(200, 8, CV_32F);
  cv::randu(train, 0, 1);
  const auto vocab = std::make_shared<const Vocabulary>(Vocabulary::train(train, [] {
    VocabularyOptions o;
    o.words = 16;
    o.branching = 4;
    return o;
  }()));
  cv::Mat nan_train = train.clone();
  nan_train.at<float>(7, 3) = kNaN;
  CHANGEDET_REJECTS_ARG("Vocabulary::train", "NaN descriptor", Vocabulary::train(nan_train), "NaN");
  CHANGEDET_REJECTS_ARG("Vocabulary::train", "1 descriptor", Vocabulary::train(train.rowRange(0, 1)), "2");
  cv::Mat d64;
  train.convertTo(d64, CV_64F);
  CHANGEDET_REJECTS_ARG("Vocabulary::train", "float64 descriptors", Vocabulary::train(d64), "CV_32F");
  CHANGEDET_REJECTS_ARG("Vocabulary::encode", "descriptors of dimension 9 for 8", vocab->encode(cv::Mat(3, 9, CV_32F, 0.f)),
                        "9");
  cv::Mat q = train.rowRange(0, 5).clone();
  q.at<float>(2, 2) = kNaN;
  CHANGEDET_REJECTS_ARG("Vocabulary::encode", "NaN descriptor", vocab->encode(q), "NaN");

  BolcfIndex index(vocab);
  for (int f = 0; f < 6; ++f) index.add_descriptors(f, train.rowRange(f * 30, f * 30 + 30));
  CHANGEDET_REJECTS_ARG("BolcfIndex::add", "code beyond the vocabulary", index.add(10, {9999}), "9999");
  CHANGEDET_REJECTS_ARG("BolcfIndex::add", "frame added twice", index.add(3, {1}), "3");
  CHANGEDET_REJECTS_ARG("BolcfIndex::query", "NaN query descriptor", index.query(q), "NaN");
  CHANGEDET_REJECTS_ARG("BolcfIndex::query", "query of dimension 9", index.query(cv::Mat(3, 9, CV_32F, 0.f)), "9");
  CHANGEDET_REJECTS_ARG("BolcfIndex::query", "no query descriptor", index.query(cv::Mat(0, 8, CV_32F)), "no");
  QueryOptions o;
  o.top_r = 0;
  CHANGEDET_REJECTS_ARG("BolcfIndex::query", "R = 0", index.query(train.rowRange(0, 5), o), "top_r");
  o.top_r = -3;
  CHANGEDET_REJECTS_ARG("BolcfIndex::query", "R = -3", index.query(train.rowRange(0, 5), o), "-3");
  for (const bool exact : {false, true}) {
    o.top_r = 100;
    o.exact = exact;
    const auto r = index.query(train.rowRange(0, 5), o);
    REQUIRE(r.size() == 6);
    test::tried("BolcfIndex::query", std::string("R = 100 on a 6-image index (") + (exact ? "exact" : "fast") + ")",
                "all 6 images, best first");
  }
  o.top_r = 5;
  o.exclude_frame = 2;
  o.exclusion = 100;
  REQUIRE(index.query(train.rowRange(0, 5), o).empty());
  test::tried("BolcfIndex::query", "exclusion covering every image", "an empty result");
}

// ---- SBoW ------------------------------------------------------------------------------

TEST_CASE("bad input: SBoW detector, codes and scorer", "[bad_input][sbow]") {
  auto hl = sbow::HarrisLaplace::create();
  refuses_bad_images("HarrisLaplace::detect", [&](const cv::Mat& m) {
    std::vector<cv::KeyPoint> k;
    hl->detect(m, k);
  });
  const sbow::FeatureExtractor fx;
  refuses_bad_images("sbow::FeatureExtractor::extract", [&](const cv::Mat& m) { fx.extract(m); });
  CHANGEDET_REJECTS_ARG("sbow::FeatureExtractor::extract", "1x1 image", fx.extract(cv::Mat(1, 1, CV_8UC1, cv::Scalar(3))),
                        "too small");
  for (const auto& [name, img] : std::vector<std::pair<std::string, cv::Mat>>{
           {"all-black image", cv::Mat(240, 320, CV_8UC3, cv::Scalar::all(0))},
           {"saturated image", cv::Mat(240, 320, CV_8UC3, cv::Scalar::all(255))},
           {"sky image", sky()}}) {
    const sbow::ImageFeatures f = fx.extract(img);
    REQUIRE(f.empty());
    REQUIRE(f.codes.bits() == 128);
    test::tried("sbow::FeatureExtractor::extract", name, "no features (an empty set with 128-bit codes)");
  }
  const sbow::RandomProjection p(128);
  cv::Mat d(4, 128, CV_32F, cv::Scalar(0.1f));
  d.at<float>(2, 100) = kNaN;
  CHANGEDET_REJECTS_ARG("RandomProjection::project", "NaN descriptor", p.project(d), "NaN");
  CHANGEDET_REJECTS_ARG("RandomProjection::project", "64-column descriptors", p.project(cv::Mat(4, 64, CV_32F, 0.f)), "64");
  CHANGEDET_REJECTS_ARG("RandomProjection::project", "float64 descriptors", p.project(cv::Mat(4, 128, CV_64F, 0.0)), "CV_32F");
  CHANGEDET_REJECTS_ARG("RandomProjection", "B = 7 bits", sbow::RandomProjection(7), "7");
  cv::Mat packed(2, 2, CV_8U, cv::Scalar(0xFF));
  CHANGEDET_REJECTS_ARG("BinaryCodes::from_mat", "padding bits set (12 bits in 2 bytes)", sbow::BinaryCodes::from_mat(packed, 12),
                        "beyond bit 11");
  const sbow::BinaryCodes a(128, 3), b(64, 3);
  CHANGEDET_REJECTS_ARG("hamming_knn", "codes of 128 and 64 bits", sbow::hamming_knn(a, b, 2), "64");
  CHANGEDET_REJECTS_ARG("hamming_knn", "K = 0", sbow::hamming_knn(a, a, 0), "0");
  const sbow::KnnResult few = sbow::hamming_knn(a, sbow::BinaryCodes(128, 1), 5);
  REQUIRE(few.index[1] == -1);
  test::tried("hamming_knn", "K = 5 with 1 reference", "missing neighbours have index -1 and distance -1");

  const cv::Mat town = Sequence::Open(test::facade_dataset())->load_image(30);
  const sbow::ImageFeatures query = fx.extract(town);
  REQUIRE(query.size() > 10);
  CHANGEDET_REJECTS_ARG("sbow::score", "a null reference", sbow::score(query, {nullptr}, nullptr), "null");
  sbow::ImageFeatures ref64 = query;
  ref64.codes = sbow::BinaryCodes(64, query.size());
  CHANGEDET_REJECTS_ARG("sbow::score", "reference with 64-bit codes", sbow::score(query, {&ref64}, nullptr), "64-bit");
  sbow::ImageFeatures nan_kp = query;
  nan_kp.keypoints[3].x = kNaN;
  CHANGEDET_REJECTS_ARG("sbow::score", "query keypoint at NaN", sbow::score(nan_kp, {&query}, nullptr), "(nan,");
  const MotionVocabulary prior({MotionFeature(10, 10, 12, 10)}, 320);
  {
    // A reference from a 640x480 image (positions doubled) and the query from 320x240: the
    // prior sees the reference positions in query pixels, exactly those of the same-size case.
    struct Recorder : MotionAnomalyTest {
      mutable std::mutex m;
      mutable std::vector<std::array<float, 4>> calls;
      bool is_anomalous(float xq, float yq, float xr, float yr, int) const override {
        std::lock_guard<std::mutex> l(m);
        calls.push_back({xq, yq, xr, yr});
        return false;
      }
    } same, other;
    // A neighbouring frame as the reference (against itself every match has d = 0: no test).
    const sbow::ImageFeatures ref = fx.extract(Sequence::Open(test::facade_dataset())->load_image(32));
    sbow::ImageFeatures big = ref;
    big.image_width = 640;
    big.image_height = 480;
    for (auto& k : big.keypoints) k.x *= 2, k.y *= 2;
    sbow::score(query, {&ref}, &same);
    sbow::score(query, {&big}, &other);
    std::sort(same.calls.begin(), same.calls.end());
    std::sort(other.calls.begin(), other.calls.end());
    REQUIRE_FALSE(same.calls.empty());
    REQUIRE(same.calls == other.calls);
    test::tried("sbow::score", "a reference from a 640x480 image, the query 320x240, with a motion prior",
                "reference positions scaled to query pixels for the prior (the same motions as at one size)");
    test::fixed("sbow::score handed the motion prior query and reference positions in pixels of images of "
                "different sizes (a reference keyframe from another camera size): now scaled to the query's");
  }
  const auto none = sbow::score(query, {}, &prior);
  REQUIRE(none.size() == query.size());
  for (const auto& s : none) {
    REQUIRE(s.likelihood == 256);
    REQUIRE(s.reference == -1);
  }
  test::tried("sbow::score", "no reference keyframe", "every feature likelihood 2B (nothing explains it), reference -1");
  sbow::ScorerOptions so;
  so.k = 0;
  CHANGEDET_REJECTS_ARG("sbow::score", "K = 0", sbow::score(query, {&query}, nullptr, so), "0");

  auto scores = sbow::score(query, {&query}, nullptr);
  scores[1].x = 5000;
  scores[2].y = -300;
  const cv::Mat ov = sbow::render_overlay(town, scores);
  REQUIRE(ov.size() == town.size());
  test::tried("sbow::render_overlay", "features outside the image", "drawn without them");
  auto nan_scores = scores;
  nan_scores[0].likelihood = kNaN;
  CHANGEDET_REJECTS_ARG("sbow::render_overlay", "NaN likelihood", sbow::render_overlay(town, nan_scores), "not finite");
  refuses_bad_images("sbow::render_overlay", [&](const cv::Mat& m) { sbow::render_overlay(m, scores); });
  cv::Mat town_bgra;
  cv::cvtColor(town, town_bgra, cv::COLOR_BGR2BGRA);
  REQUIRE(cv::norm(sbow::render_overlay(town_bgra, scores), ov, cv::NORM_INF) == 0);
  test::tried("sbow::render_overlay", "BGRA image", "the same picture as for BGR");
  test::fixed("sbow::render_overlay refused BGRA images (which every other entry point takes) with a message "
              "naming neither type nor size: now takes them, and check_image's messages");
  CHANGEDET_REJECTS_IO("sbow::write_overlay_png", "unwritable path",
                       sbow::write_overlay_png("/proc/no/such/overlay.png", textured(), scores), "overlay.png");
}

// ---- evaluation ------------------------------------------------------------------------

TEST_CASE("bad input: tasks and ranking", "[bad_input][evaluation]") {
  const std::string dir = test::temp_dir("bad_tasks");
  CHANGEDET_REJECTS_IO("TaskSet::Read", "missing file", eval::TaskSet::Read(dir + "/none.json"), "none.json");
  std::ofstream(dir + "/inv.json") << R"({"tasks": [{"query": "q.png", "query_frame": 3, "changes": [[10, 10, 5, 20]]}]})";
  CHANGEDET_REJECTS_IO("TaskSet::Read", "inverted box", eval::TaskSet::Read(dir + "/inv.json"), "task 0");
  std::ofstream(dir + "/neg.json") << R"({"tasks": [{"query": "q.png", "query_frame": -1}]})";
  CHANGEDET_REJECTS_IO("TaskSet::Read", "query_frame -1", eval::TaskSet::Read(dir + "/neg.json"), "query_frame");
  std::ofstream(dir + "/nq.json") << R"({"tasks": [{"query_frame": 1}]})";
  CHANGEDET_REJECTS_IO("TaskSet::Read", "task without query", eval::TaskSet::Read(dir + "/nq.json"), "query");
  std::ofstream(dir + "/out.json")
      << R"({"exclusion": 5, "tasks": [{"query": "q.png", "query_frame": 3, "changes": [[-50, -50, -10, -10], [300, 200, 900, 900], [10, 10, 20, 20]]}]})";
  const eval::TaskSet ts = eval::TaskSet::Read(dir + "/out.json");
  std::vector<Box> boxes = ts.tasks[0].changes;
  REQUIRE(eval::clip_boxes(boxes, 320, 240) == 1);
  REQUIRE(boxes.size() == 2);
  REQUIRE(boxes[0].x1 == 320);
  REQUIRE(boxes[0].y1 == 240);
  test::tried("TaskSet::Read + clip_boxes", "boxes partly and wholly outside a 320x240 image",
              "clipped to the image; the one wholly outside dropped and counted");
  CHANGEDET_REJECTS_ARG("clip_boxes", "image size 0x240", eval::clip_boxes(boxes, 0, 240), "0x240");
  std::vector<std::vector<eval::ScoredFeature>> f{{{1, 1, kNaN}}};
  CHANGEDET_REJECTS_ARG("merged_rank_iair", "NaN likelihood", eval::merged_rank_iair(f, {{Box(0, 0, 5, 5)}}), "non-finite");
  CHANGEDET_REJECTS_ARG("merged_rank_iair", "1 feature list for 2 box lists", eval::merged_rank_iair(f, {{}, {}}), "2 box");
}

// ---- sim -------------------------------------------------------------------------------

TEST_CASE("bad input: simulator options and frames", "[bad_input][sim]") {
  sim::Options o;
  o.width = 20000;
  o.height = 20000;
  CHANGEDET_REJECTS_ARG("sim::Simulator", "20000x20000 images", sim::Simulator(o), "20000x20000");
  o = sim::Options();
  o.width = 0;
  CHANGEDET_REJECTS_ARG("sim::Simulator", "width 0", sim::Simulator(o), "0x");
  o = sim::Options();
  o.frames = 0;
  CHANGEDET_REJECTS_ARG("sim::Simulator", "0 frames", sim::Simulator(o), "frames");
  o = sim::Options();
  o.frames = 20;
  o.width = 64;
  o.height = 48;
  const sim::Simulator s(o);
  CHANGEDET_REJECTS_ARG("sim::Simulator::render", "frame 20 of 20", s.render(0, 20), "20");
  CHANGEDET_REJECTS_ARG("sim::Simulator::render", "traversal 1 in loop mode", s.render(1, 0), "traversal");
  CHANGEDET_REJECTS_ARG("sim::mode_from_string", "'circle'", sim::mode_from_string("circle"), "circle");
}

// ---- facade ----------------------------------------------------------------------------

TEST_CASE("bad input: ChangeDetector queries", "[bad_input][facade]") {
  const ChangeDetector det = ChangeDetector::load(test::facade_map_path());
  const eval::TaskSet tasks = eval::TaskSet::Read(test::facade_dataset() + "/tasks.json");
  const cv::Mat query = cv::imread(test::facade_dataset() + "/" + tasks.tasks[0].query);
  REQUIRE(query.size() == det.image_size());

  refuses_bad_images("ChangeDetector::detect", [&](const cv::Mat& m) { det.detect(m); });
  refuses_bad_images("ChangeDetector::localize", [&](const cv::Mat& m) { det.localize(m); });
  refuses_bad_images("ChangeDetector::extract_query", [&](const cv::Mat& m) { det.extract_query(m); });
  CHANGEDET_REJECTS_ARG("ChangeDetector::detect", "1x1 image", det.detect(cv::Mat(1, 1, CV_8UC3, cv::Scalar::all(1))),
                        "1x1");
  // A query of another size is resized to the map's internally; results are in its own pixels.
  const DetectionResult big = det.detect(textured(640, 480));
  REQUIRE(big.image_size == cv::Size(640, 480));
  for (const auto& f : big.features) REQUIRE((f.x >= 0 && f.x < 640 && f.y >= 0 && f.y < 480));
  test::fixed("ChangeDetector::detect scored a query of another size than the map's images with the motion prior "
              "comparing query and keyframe positions in pixels of different images (and Tm learned in map pixels): "
              "refused for a while, now resized to the map's size with every result in the query's own pixels");
  CHANGEDET_REJECTS_ARG("ChangeDetector::localize", "R = -1", det.localize(query, -1), "-1");
  DetectOptions neg;
  neg.top_r = -2;
  CHANGEDET_REJECTS_ARG("ChangeDetector::detect", "DetectOptions.top_r = -2", det.detect(query, neg), "-2");
  test::fixed("A negative R (localize(image, -1), DetectOptions.top_r < 0) silently meant the map's R: now refused");
  CHANGEDET_REJECTS_ARG("ChangeDetector::keyframe_features", "a frame that is not a keyframe", det.keyframe_features(1),
                        "not a keyframe");
  const sbow::ImageFeatures q = det.extract_query(query);
  CHANGEDET_REJECTS_ARG("ChangeDetector::score_against", "reference frame 1 (not a keyframe)", det.score_against(q, {1}, true),
                        "not a keyframe");
  CHANGEDET_REJECTS_ARG("ChangeDetector::score_loaded", "a null reference", det.score_loaded(q, {nullptr}, true), "null");

  const DetectionResult base = det.detect(query);
  REQUIRE(base.features.size() > 20);
  {
    cv::Mat bgra, gray;
    cv::cvtColor(query, bgra, cv::COLOR_BGR2BGRA);
    const DetectionResult r = det.detect(bgra);
    REQUIRE(r.references == base.references);
    REQUIRE(r.features.size() == base.features.size());
    for (std::size_t i = 0; i < r.features.size(); ++i) REQUIRE(r.features[i].likelihood == base.features[i].likelihood);
    test::tried("ChangeDetector::detect", "4-channel (BGRA) image", "the same result as the BGR image");
    cv::Mat big(480, 640, CV_8UC3, cv::Scalar::all(0));
    query.copyTo(big(cv::Rect(7, 9, 320, 240)));
    const cv::Mat roi = big(cv::Rect(7, 9, 320, 240));
    REQUIRE_FALSE(roi.isContinuous());
    const DetectionResult rr = det.detect(roi);
    REQUIRE(rr.features.size() == base.features.size());
    for (std::size_t i = 0; i < rr.features.size(); ++i) REQUIRE(rr.features[i].likelihood == base.features[i].likelihood);
    test::tried("ChangeDetector::detect", "non-contiguous ROI", "the same result as a contiguous copy");
    cv::cvtColor(query, gray, cv::COLOR_BGR2GRAY);
    const DetectionResult g = det.detect(gray);
    REQUIRE(g.features.size() == base.features.size());
    test::tried("ChangeDetector::detect", "gray image", "the same features as BGR");
  }
  for (const auto& [name, img] : std::vector<std::pair<std::string, cv::Mat>>{
           {"all-black frame", cv::Mat(240, 320, CV_8UC3, cv::Scalar::all(0))},
           {"saturated frame", cv::Mat(240, 320, CV_8UC3, cv::Scalar::all(255))},
           {"sky frame", sky()}}) {
    const DetectionResult r = det.detect(img);
    REQUIRE(r.features.empty());
    REQUIRE(r.localization.size() == 10);
    for (const auto& l : r.localization) REQUIRE(std::isfinite(l.distance));
    test::tried("ChangeDetector::detect", name, "no features; R frames with finite NBNN distances");
  }
  {
    const auto all = det.localize(query, 100000);
    REQUIRE(all.size() == det.size());
    const auto dflt = det.localize(query, 0);
    REQUIRE(dflt.size() == 10);
    test::tried("ChangeDetector::localize", "R = 100000 (more than the map's frames)", "every map frame, best first");
    test::tried("ChangeDetector::localize", "R = 0", "the map's R (10)");
  }
  {
    DetectOptions all_out;
    all_out.exclude_frame = static_cast<int>(det.size() / 2);
    all_out.exclusion = static_cast<int>(det.size());
    const DetectionResult r = det.detect(query, all_out);
    REQUIRE(r.localization.empty());
    REQUIRE(r.references.empty());
    // The query's own points only: no probes and no image evidence without references.
    REQUIRE(r.features.size() == det.extract_query(query).size());
    REQUIRE(r.registered_references == 0);
    for (const auto& f : r.features) REQUIRE(f.likelihood == r.features.front().likelihood);
    REQUIRE(r.regions.empty());
    DetectOptions paper = all_out;
    paper.scorer = Scorer::Paper;
    for (const auto& f : det.detect(query, paper).features) REQUIRE(f.likelihood == 2 * det.options().bits);
    test::tried("ChangeDetector::detect", "exclusion covering the whole map",
                "no references; every feature the same score (paper: 2B, nothing explains it), no regions");
  }
}

TEST_CASE("bad input: a map without a motion prior", "[bad_input][facade]") {
  ChangeDetector det = ChangeDetector::load(test::facade_map_path());
  REQUIRE(det.motion_prior() != nullptr);
  det.set_motion_prior(nullptr);
  const std::string path = test::temp_dir("bad_no_prior") + "/no_prior.map";
  det.save(path);
  const ChangeDetector np = ChangeDetector::load(path);
  REQUIRE(np.motion_prior() == nullptr);
  const eval::TaskSet tasks = eval::TaskSet::Read(test::facade_dataset() + "/tasks.json");
  const cv::Mat query = cv::imread(test::facade_dataset() + "/" + tasks.tasks[0].query);
  const DetectionResult with = np.detect(query);
  DetectOptions off;
  off.use_motion_prior = false;
  const DetectionResult without = np.detect(query, off);
  REQUIRE(with.score_stats.motion_tests == 0);
  REQUIRE(with.features.size() == without.features.size());
  for (std::size_t i = 0; i < with.features.size(); ++i) {
    REQUIRE_FALSE(with.features[i].anomalous_motion);
    REQUIRE(with.features[i].likelihood == without.features[i].likelihood);
  }
  test::tried("ChangeDetector::detect", "map without a motion prior, prior asked for",
              "scored without it (M = 0), the same as use_motion_prior = false");
}

TEST_CASE("bad input: ChangeDetector build, save and load", "[bad_input][facade]") {
  ChangeDetector det(tiny_options());
  {
    const std::string one = loop_excerpt("bad_build_one", 1);
    CHANGEDET_REJECTS_ARG("ChangeDetector::build_map", "a 1-frame sequence", det.build_map(*Sequence::Open(one)), "2 frames");
  }
  CHANGEDET_REJECTS_RUNTIME("ChangeDetector::detect", "no map built or loaded", ChangeDetector().detect(textured()), "no map");
  CHANGEDET_REJECTS_RUNTIME("ChangeDetector::save", "no map built or loaded", ChangeDetector().save("/tmp/x.map"), "no map");
  {
    const std::string dark = write_sequence("bad_build_black", 12, [](int) { return cv::Mat(120, 160, CV_8UC3, cv::Scalar::all(0)); });
    CHANGEDET_REJECTS_RUNTIME("ChangeDetector::build_map", "12 all-black frames", det.build_map(*Sequence::Open(dark)),
                              "no features");
    test::fixed("build_map on frames without any feature (lens cap, black, saturated) made a map that explains "
                "nothing (every likelihood 2B): now a runtime_error naming the sequence");
  }
  const std::string dir = loop_excerpt("bad_build_broken", 24);
  std::ofstream(dir + "/images/000013.png") << "garbage";
  CHANGEDET_REJECTS_IO("ChangeDetector::build_map", "corrupt image (default: fail)", det.build_map(*Sequence::Open(dir)),
                       "000013.png");
  fs::remove(dir + "/images/000017.png");
  const auto seq = Sequence::Open(dir);  // lists 23 images; then one more disappears
  fs::remove(dir + "/images/000005.png");
  ChangeDetectorOptions skip = tiny_options();
  skip.unreadable_frames = UnreadableFrames::Skip;
  ChangeDetector ds(skip);
  const MapBuildStats st = ds.build_map(*seq);
  REQUIRE(st.frames == 21);
  REQUIRE(st.skipped_frames.size() == 2);
  REQUIRE(st.skipped_frames[0].index == 5);
  REQUIRE(st.skipped_frames[1].path.find("000013.png") != std::string::npos);
  REQUIRE(ds.size() == 21);
  for (const auto& f : ds.frames()) REQUIRE(f.image_path.find("000005.png") == std::string::npos);
  test::tried("ChangeDetector::build_map", "a deleted and a corrupt image (unreadable_frames = Skip)",
              "built from the 21 readable frames; MapBuildStats::skipped_frames names both");

  const std::string out = test::temp_dir("bad_save");
  CHANGEDET_REJECTS_IO("ChangeDetector::save", "path in a missing folder", ds.save(out + "/missing/m.map"), "missing/m.map");
  REQUIRE(fs::is_empty(out));
  ds.save(out + "/m.map");
  const cv::Mat other = textured(200, 100);
  CHANGEDET_REJECTS_ARG("ChangeDetector::add_frames", "frames of another size",
                        ds.add_frames(*Sequence::Open(write_sequence("bad_add", 3, [&](int) { return other; }))), "200x100");
}

TEST_CASE("bad input: loading maps whose sections disagree", "[bad_input][facade]") {
  // Sections that are each well-formed but do not fit together: what a bug in a writer or a
  // hand-made file could hold. The loader bounds every index by the map's frame count.
  const std::string src = test::facade_map_path();
  const MapFileReader in(src);
  const ChangeDetector det = ChangeDetector::load(src);
  const auto rewrite = [&](const std::string& name, const std::string& section, std::vector<std::uint8_t> bytes) {
    MapFileWriter w;
    for (const auto& s : in.sections()) w.add_section(s.name, s.name == section ? bytes : in.read(s.name));
    const std::string path = test::temp_dir("bad_sections_" + name) + "/m.map";
    w.write(path);
    return path;
  };
  if (det.calibration()) {
    // A calibration made by another revision of the default scorer (maps of an older build):
    // the map loads without it (no false-alarm rates) instead of misreading today's scores.
    REQUIRE(det.calibration()->scorer_revision() == ChangeDetector::kVerifiedScorerRevision);
    std::vector<float> old_scores;
    for (const auto& [level, score] : det.calibration()->quantiles()) old_scores.push_back(score);
    while (old_scores.size() < 200) old_scores.push_back(old_scores.back());
    const std::string p = rewrite("stale_calibration", sbow::ScoreCalibration::kSection,
                                  sbow::ScoreCalibration::FromScores(old_scores, 1).bytes());
    const ChangeDetector stale = ChangeDetector::load(p);
    REQUIRE(stale.calibration() == nullptr);
    REQUIRE(stale.stale_calibration_revision() == 1);
    REQUIRE(det.stale_calibration_revision() == 0);
    const DetectionResult r = stale.detect(cv::imread(det.frames()[det.keyframes()[1]].image_path));
    REQUIRE(r.false_alarm.empty());
    for (const auto& g : r.regions) REQUIRE(g.false_alarm == -1);
  }
  {
    BolcfIndex idx(det.localizer().index().vocabulary_ptr());
    for (std::size_t i = 0; i < det.localizer().index().size(); ++i)
      idx.add(det.localizer().index().frames()[i] + (i == 3 ? 100000 : 0), det.localizer().index().codes(i));
    const std::string p = rewrite("index", "bolcf.index", idx.to_bytes());
    CHANGEDET_REJECTS_IO("ChangeDetector::load", "BoLCF index holding frame 100003 of a smaller map", ChangeDetector::load(p),
                         "100003");
    test::fixed("ChangeDetector::load took the BoLCF index's frame numbers without bounding them by the map's frame "
                "count (a query could return a frame the map does not have): now IoError");
  }
  {
    std::vector<OdometryFrame> odo = det.odometry();
    odo.pop_back();
    MapFileWriter w;
    save_odometry(w, odo);
    const std::string tmp = test::temp_dir("bad_sections_odo_tmp") + "/o.map";
    w.write(tmp);
    const std::vector<std::uint8_t> bytes = MapFileReader(tmp).read("egomotion.odometry");
    const std::string p = rewrite("odo", "egomotion.odometry", bytes);
    CHANGEDET_REJECTS_IO("ChangeDetector::load", "odometry of one frame fewer than the map", ChangeDetector::load(p),
                         "odometry");
    test::fixed("ChangeDetector::load did not check the odometry section's frame count against the map's: now IoError");
  }
  {
    // meta: an image size and parameters from the file are bounded and checked.
    Json meta = Json::parse(std::string(reinterpret_cast<const char*>(in.view("meta").data), in.view("meta").size));
    Json big = meta;
    big["image_width"] = 5000000000.0;
    const auto as_bytes = [](const Json& j) {
      const std::string t = j.dump();
      return std::vector<std::uint8_t>(t.begin(), t.end());
    };
    CHANGEDET_REJECTS_IO("ChangeDetector::load", "meta image_width 5e9", ChangeDetector::load(rewrite("meta_w", "meta", as_bytes(big))),
                         "5000000000x240");
    Json bad_r = meta;
    bad_r["parameters"]["R"] = -4;
    CHANGEDET_REJECTS_IO("ChangeDetector::load", "meta parameter R = -4", ChangeDetector::load(rewrite("meta_r", "meta", as_bytes(bad_r))),
                         "-4");
    test::fixed("ChangeDetector::load cast the meta image size to int unchecked and took R, K, B, Tm, ... from the file "
                "without checking them: now bounded (1..16384 px) and checked, IoError naming the section");
  }
  {
    // sbow.index: a keyframe's feature count and image size are bounded by what its section holds.
    const auto v = in.view("sbow.index");
    ByteReader r(v.data, v.size, "sbow.index");
    ByteWriter w;
    const std::uint32_t layout = r.get_u32();  // 2: each keyframe ends with its section's layout byte
    w.put_u32(layout);
    const std::size_t n = r.get_count(layout >= 2 ? 22 : 21, "keyframe");
    w.put_u64(n);
    for (std::size_t i = 0; i < n; ++i) {
      w.put_i32(r.get_i32());
      w.put_u8(r.get_u8());
      const int width = r.get_i32(), height = r.get_i32();
      const std::uint64_t features = r.get_u64();
      w.put_i32(width);
      w.put_i32(height);
      w.put_u64(i == 2 ? features * 1000000 : features);
      if (layout >= 2) w.put_u8(r.get_u8());
    }
    r.expect_end();
    CHANGEDET_REJECTS_IO("KeyframeStore", "keyframe claiming a million times its features", ChangeDetector::load(rewrite("sbow_n", "sbow.index", w.take())),
                         "holds at most");
    test::fixed("sbow.index: a keyframe's feature count and image size were taken from the file unbounded: now "
                "bounded by the bytes of its sbow.kf section and 0..16384 px, IoError");
  }
  {
    // The section table: one entry whose name length (60000) runs beyond the 22-byte table.
    // Made by hand, with valid header and table CRCs so that the length itself is what fails.
    ByteWriter table;
    table.put<std::uint16_t>(60000);
    for (int i = 0; i < 20; ++i) table.put_u8(0);
    const std::vector<std::uint8_t> tb = table.take();
    ByteWriter h;
    h.put_bytes("CHGDMAP", 8);  // with its terminating zero: the 8-byte magic
    h.put_u32(1);
    h.put_u32(1);
    h.put_u64(48);
    h.put_u64(tb.size());
    h.put_u32(crc32(tb.data(), tb.size()));
    h.put_u32(0);
    h.put_u32(crc32(h.bytes().data(), 40));
    h.put_u32(0);
    std::vector<std::uint8_t> file = h.take();
    REQUIRE(file.size() == 48);
    file.insert(file.end(), tb.begin(), tb.end());
    const std::string path = test::temp_dir("bad_sections_table") + "/t.map";
    write_file_atomically(path, file.data(), file.size());
    CHANGEDET_REJECTS_IO("MapFileReader", "section name of 60000 bytes in a 22-byte table", MapFileReader(path),
                         "60000-byte name");
    test::fixed("MapFileReader sized a section name from the table before bounding it by the table's bytes (up to "
                "64 KiB, then a truncation error): now checked first");
  }
}

TEST_CASE("bad input: evaluate_tasks", "[bad_input][facade][evaluation]") {
  const ChangeDetector det = ChangeDetector::load(test::facade_map_path());
  const std::string data = test::facade_dataset();
  eval::TaskSet ts = eval::TaskSet::Read(data + "/tasks.json");
  ts.tasks.resize(2);
  eval::TaskSet missing = ts;
  missing.tasks[1].query = "query/none.png";
  CHANGEDET_REJECTS_IO("evaluate_tasks", "a task whose query image is missing", evaluate_tasks(det, missing, data),
                       "none.png");
  eval::TaskSet beyond = ts;
  beyond.tasks[0].query_frame = static_cast<int>(det.size()) + 50;
  CHANGEDET_REJECTS_ARG("evaluate_tasks", "query_frame beyond the map", evaluate_tasks(det, beyond, data),
                        std::to_string(det.size() + 50));
  test::fixed("evaluate_tasks ran tasks whose query_frame lies beyond the map (tasks of another dataset): their "
              "exclusion and frame-based localization check were meaningless; now refused naming the task");
  eval::TaskSet outside = ts;
  outside.tasks[0].changes.push_back(Box(1000, 1000, 1200, 1100));
  const EvaluationReport rep = evaluate_tasks(det, outside, data);
  REQUIRE(rep.boxes_dropped == 1);
  test::tried("evaluate_tasks", "a change box wholly outside the query image", "dropped, counted in boxes_dropped");
  EvaluationOptions eo;
  eo.radius_m = 0;
  CHANGEDET_REJECTS_ARG("evaluate_tasks", "radius 0", evaluate_tasks(det, ts, data, eo), "radius");
  CHANGEDET_REJECTS_ARG("evaluate_tasks", "a detector without a map", evaluate_tasks(ChangeDetector(), ts, data), "no map");
}
