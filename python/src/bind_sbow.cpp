// Python bindings of the SBoW change scorer: Harris-Laplace, binary codes, Hamming K-NN,
// the keyframe store, the scorer and the overlay. Keypoints cross as float32 arrays
// (N, 4) = x, y, scale (sigma), response; codes as uint8 arrays (N, ceil(B / 8)).
#include <sstream>

#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <opencv2/imgproc.hpp>

#include "changedet/sbow.hpp"
#include "numpy_cv.hpp"
#include "registry.hpp"

namespace py = pybind11;
using namespace changedet;
using namespace changedet::sbow;

namespace {

py::array_t<float> keypoints_to_numpy(const std::vector<cv::KeyPoint>& kps) {
  py::array_t<float> a({static_cast<py::ssize_t>(kps.size()), py::ssize_t(4)});
  auto r = a.mutable_unchecked<2>();
  for (std::size_t i = 0; i < kps.size(); ++i) {
    r(i, 0) = kps[i].pt.x;
    r(i, 1) = kps[i].pt.y;
    r(i, 2) = 0.5f * kps[i].size;
    r(i, 3) = kps[i].response;
  }
  return a;
}

std::vector<cv::KeyPoint> keypoints_from_numpy(const py::array& a, const char* what) {
  const cv::Mat m = python::matrix_from_numpy(a, CV_32F, what);
  if (m.empty()) return {};
  if (m.cols < 3)
    throw py::value_error(std::string(what) + ": expected shape (N, 3+) with columns x, y, scale, got " +
                          std::to_string(m.cols) + " columns");
  std::vector<cv::KeyPoint> kps;
  for (int i = 0; i < m.rows; ++i)
    kps.push_back(HarrisLaplace::keypoint(m.at<float>(i, 0), m.at<float>(i, 1), m.at<float>(i, 2),
                                          m.cols > 3 ? m.at<float>(i, 3) : 0.0f));
  return kps;
}

py::array_t<float> features_keypoints(const ImageFeatures& f) {
  py::array_t<float> a({static_cast<py::ssize_t>(f.keypoints.size()), py::ssize_t(5)});
  auto r = a.mutable_unchecked<2>();
  for (std::size_t i = 0; i < f.keypoints.size(); ++i) {
    const Keypoint& k = f.keypoints[i];
    r(i, 0) = k.x;
    r(i, 1) = k.y;
    r(i, 2) = k.scale;
    r(i, 3) = k.angle;
    r(i, 4) = k.response;
  }
  return a;
}

py::tuple knn_to_numpy(const KnnResult& r) {
  py::array_t<int> idx({static_cast<py::ssize_t>(r.queries), static_cast<py::ssize_t>(r.k)});
  py::array_t<int> dist({static_cast<py::ssize_t>(r.queries), static_cast<py::ssize_t>(r.k)});
  std::copy(r.index.begin(), r.index.end(), idx.mutable_data());
  std::copy(r.distance.begin(), r.distance.end(), dist.mutable_data());
  return py::make_tuple(idx, dist);
}

cv::Mat gray_or_bgr(const py::array& a) {
  cv::Mat m = python::image_from_numpy(a, "image");
  if (m.channels() == 4) cv::cvtColor(m, m, cv::COLOR_BGRA2BGR);
  return m;
}

}  // namespace

CHANGEDET_PYTHON_BINDINGS(10, sbow) {
  py::class_<HarrisLaplaceOptions>(m, "HarrisLaplaceOptions", "Harris-Laplace parameters (defaults: docs/sbow.md).")
      .def(py::init<>())
      .def_readwrite("sigma0", &HarrisLaplaceOptions::sigma0)
      .def_readwrite("scales_per_octave", &HarrisLaplaceOptions::scales_per_octave)
      .def_readwrite("octaves", &HarrisLaplaceOptions::octaves)
      .def_readwrite("min_octave_size", &HarrisLaplaceOptions::min_octave_size)
      .def_readwrite("differentiation_ratio", &HarrisLaplaceOptions::differentiation_ratio)
      .def_readwrite("alpha", &HarrisLaplaceOptions::alpha)
      .def_readwrite("harris_threshold", &HarrisLaplaceOptions::harris_threshold)
      .def_readwrite("laplacian_threshold", &HarrisLaplaceOptions::laplacian_threshold)
      .def_readwrite("max_features", &HarrisLaplaceOptions::max_features)
      .def_readwrite("border", &HarrisLaplaceOptions::border)
      .def("check", &HarrisLaplaceOptions::check);

  py::class_<HarrisLaplace, std::shared_ptr<HarrisLaplace>>(m, "HarrisLaplace",
                                                          "Harris-Laplace keypoints (our own) with SIFT descriptors.")
      .def(py::init([](const HarrisLaplaceOptions& o) { return std::make_shared<HarrisLaplace>(o); }),
           py::arg("options") = HarrisLaplaceOptions())
      .def_property_readonly("options", &HarrisLaplace::options)
      .def(
          "detect",
          [](HarrisLaplace& d, const py::array& image, const py::object& mask) {
            const cv::Mat img = gray_or_bgr(image);
            cv::Mat msk;
            if (!mask.is_none()) msk = python::image_from_numpy(mask.cast<py::array>(), "mask");
            std::vector<cv::KeyPoint> kps;
            {
              py::gil_scoped_release release;
              d.detect(img, kps, msk);
            }
            return keypoints_to_numpy(kps);
          },
          py::arg("image"), py::arg("mask") = py::none(),
          "Keypoints, strongest first, as float32 (N, 4): x, y, scale (sigma), response.")
      .def(
          "compute",
          [](HarrisLaplace& d, const py::array& image, const py::array& keypoints) {
            const cv::Mat img = gray_or_bgr(image);
            std::vector<cv::KeyPoint> kps = keypoints_from_numpy(keypoints, "keypoints");
            cv::Mat desc;
            {
              py::gil_scoped_release release;
              d.compute(img, kps, desc);
            }
            return python::mat_to_numpy(desc);
          },
          py::arg("image"), py::arg("keypoints"), "SIFT descriptors (N, 128) float32 of keypoints (N, 3+).")
      .def(
          "detect_and_compute",
          [](HarrisLaplace& d, const py::array& image, const py::object& mask) {
            const cv::Mat img = gray_or_bgr(image);
            cv::Mat msk;
            if (!mask.is_none()) msk = python::image_from_numpy(mask.cast<py::array>(), "mask");
            std::vector<cv::KeyPoint> kps;
            cv::Mat desc;
            {
              py::gil_scoped_release release;
              d.detectAndCompute(img, msk, kps, desc);
            }
            return py::make_tuple(keypoints_to_numpy(kps), python::mat_to_numpy(desc));
          },
          py::arg("image"), py::arg("mask") = py::none(), "(keypoints (N, 4), descriptors (N, 128)).");

  py::class_<RepeatabilityResult>(m, "RepeatabilityResult")
      .def_readonly("repeatability", &RepeatabilityResult::repeatability)
      .def_readonly("correspondences", &RepeatabilityResult::correspondences)
      .def_readonly("common1", &RepeatabilityResult::common1)
      .def_readonly("common2", &RepeatabilityResult::common2)
      .def("__repr__", [](const RepeatabilityResult& r) {
        return "RepeatabilityResult(repeatability=" + std::to_string(r.repeatability) +
               ", correspondences=" + std::to_string(r.correspondences) + ")";
      });
  m.def(
      "repeatability",
      [](const py::array& k1, const py::array& k2, const py::array& H, std::pair<int, int> size1,
         std::pair<int, int> size2, double max_overlap_error) {
        const cv::Mat h = python::matrix_from_numpy(H, CV_64F, "H");
        if (h.rows != 3 || h.cols != 3) throw py::value_error("H: expected shape (3, 3)");
        const auto a = keypoints_from_numpy(k1, "keypoints1"), b = keypoints_from_numpy(k2, "keypoints2");
        py::gil_scoped_release release;
        return repeatability(a, b, cv::Matx33d(h), cv::Size(size1.first, size1.second),
                             cv::Size(size2.first, size2.second), max_overlap_error);
      },
      py::arg("keypoints1"), py::arg("keypoints2"), py::arg("H"), py::arg("size1"), py::arg("size2"),
      py::arg("max_overlap_error") = 0.4,
      "Detector repeatability (overlap error protocol); keypoints (N, 3+) x, y, scale; sizes (width, height).");

  py::class_<BinaryCodes>(m, "BinaryCodes", "Packed binary codes (bit b of a code in byte b // 8, LSB first).")
      .def(py::init([](const py::array& packed, int bits) {
             return BinaryCodes::from_mat(python::matrix_from_numpy(packed, CV_8U, "packed"), bits);
           }),
           py::arg("packed"), py::arg("bits"), "From a uint8 array (N, ceil(bits / 8)).")
      .def_property_readonly("bits", &BinaryCodes::bits)
      .def("__len__", &BinaryCodes::size)
      .def("to_numpy", [](const BinaryCodes& c) { return python::mat_to_numpy(c.to_mat()); },
           "uint8 array (N, ceil(bits / 8)), the layout cv::BFMatcher(NORM_HAMMING) reads.")
      .def("append", &BinaryCodes::append, py::arg("other"));
  m.def("hamming", &hamming, py::arg("a"), py::arg("i"), py::arg("b"), py::arg("j"),
        "Hamming distance of code a[i] and code b[j].");

  py::class_<RandomProjection>(m, "RandomProjection", "Seeded Gaussian projection 128-D SIFT -> B sign bits.")
      .def(py::init<int, std::uint64_t, int>(), py::arg("bits") = 128,
           py::arg("seed") = RandomProjection::kDefaultSeed, py::arg("dim") = 128)
      .def_property_readonly("bits", &RandomProjection::bits)
      .def_property_readonly("dim", &RandomProjection::dim)
      .def_property_readonly("seed", &RandomProjection::seed)
      .def_property_readonly("matrix", [](const RandomProjection& p) { return python::mat_to_numpy(p.matrix()); })
      .def(
          "project",
          [](const RandomProjection& p, const py::array& d) {
            const cv::Mat m = python::matrix_from_numpy(d, CV_32F, "descriptors");
            py::gil_scoped_release release;
            return p.project(m);
          },
          py::arg("descriptors"), "float32 (N, dim) -> BinaryCodes.");

  m.def(
      "hamming_knn",
      [](const BinaryCodes& q, const BinaryCodes& r, int k) {
        KnnResult res;
        {
          py::gil_scoped_release release;
          res = hamming_knn(q, r, k);
        }
        return knn_to_numpy(res);
      },
      py::arg("queries"), py::arg("references"), py::arg("k") = 10,
      "Exact Hamming K-NN: (index, distance), int32 (Q, k), by (distance, index); -1 pads missing.");
  m.def(
      "hamming_knn_brute_force",
      [](const BinaryCodes& q, const BinaryCodes& r, int k) {
        KnnResult res;
        {
          py::gil_scoped_release release;
          res = hamming_knn_brute_force(q, r, k);
        }
        return knn_to_numpy(res);
      },
      py::arg("queries"), py::arg("references"), py::arg("k") = 10, "The plain full-sort reference of hamming_knn.");

  py::class_<ImageFeatures>(m, "ImageFeatures", "SBoW features of one image: keypoints and binary codes.")
      .def(py::init<>())
      .def_readwrite("frame", &ImageFeatures::frame)
      .def_readwrite("anomaly", &ImageFeatures::anomaly)
      .def_readwrite("image_width", &ImageFeatures::image_width)
      .def_readwrite("image_height", &ImageFeatures::image_height)
      .def_readwrite("codes", &ImageFeatures::codes)
      .def_property(
          "keypoints", &features_keypoints,
          [](ImageFeatures& f, const py::array& a) {
            const cv::Mat m = python::matrix_from_numpy(a, CV_32F, "keypoints");
            if (!m.empty() && m.cols < 3)
              throw py::value_error("keypoints: expected shape (N, 3..5): x, y, scale[, angle, response]");
            f.keypoints.clear();
            for (int i = 0; i < m.rows; ++i) {
              Keypoint k;
              k.x = m.at<float>(i, 0);
              k.y = m.at<float>(i, 1);
              k.scale = m.at<float>(i, 2);
              if (m.cols > 3) k.angle = m.at<float>(i, 3);
              if (m.cols > 4) k.response = m.at<float>(i, 4);
              f.keypoints.push_back(k);
            }
          },
          "float32 (N, 5): x, y, scale, angle, response.")
      .def("__len__", &ImageFeatures::size)
      .def("check", &ImageFeatures::check);

  py::class_<FeatureExtractor>(m, "FeatureExtractor", "Image -> Harris-Laplace -> SIFT -> binary codes.")
      .def(py::init([](const RandomProjection& p, const HarrisLaplaceOptions& d) {
             ExtractorOptions o;
             o.detector = d;
             return FeatureExtractor(p, o);
           }),
           py::arg("projection") = RandomProjection(), py::arg("detector") = HarrisLaplaceOptions())
      .def_property_readonly("projection", &FeatureExtractor::projection)
      .def(
          "extract",
          [](const FeatureExtractor& e, const py::array& image, int frame, bool with_descriptors) -> py::object {
            const cv::Mat img = gray_or_bgr(image);
            ImageFeatures f;
            cv::Mat desc;
            {
              py::gil_scoped_release release;
              f = e.extract(img, with_descriptors ? &desc : nullptr);
            }
            f.frame = frame;
            if (with_descriptors) return py::make_tuple(f, python::mat_to_numpy(desc));
            return py::cast(f);
          },
          py::arg("image"), py::arg("frame") = -1, py::arg("with_descriptors") = false,
          "ImageFeatures of a uint8 image (or (features, SIFT descriptors) with with_descriptors=True).");

  py::enum_<KeyframeLayout>(m, "KeyframeLayout", "Layouts of a keyframe's section sbow.kf.<frame>.")
      .value("Float32", KeyframeLayout::Float32, "f32 keypoints, 20 bytes each, lossless")
      .value("Packed", KeyframeLayout::Packed, "8-byte keypoints (fixed-point position, log scale, bfloat16 response)");
  m.def("quantize_keypoints", &quantize_keypoints, py::arg("features"),
        "Rounds the keypoints in place to what layout Packed stores (what a saved map gives back); False "
        "(features unchanged) when a keypoint lies outside what Packed holds.");
  m.def("save_keyframes", &save_keyframes, py::arg("writer"), py::arg("projection"), py::arg("keyframes"),
        py::arg("layout") = KeyframeLayout::Packed,
        "Adds sections sbow.projection, sbow.index and sbow.kf.<frame> to a MapFileWriter (Packed: each "
        "keyframe whose keypoints fit, quantized; the others and every one with Float32 as they are).");

  py::class_<KeyframeStore::Entry>(m, "KeyframeEntry")
      .def_readonly("frame", &KeyframeStore::Entry::frame)
      .def_readonly("anomaly", &KeyframeStore::Entry::anomaly)
      .def_readonly("image_width", &KeyframeStore::Entry::image_width)
      .def_readonly("image_height", &KeyframeStore::Entry::image_height)
      .def_readonly("features", &KeyframeStore::Entry::features)
      .def_readonly("layout", &KeyframeStore::Entry::layout);
  py::class_<KeyframeStore>(m, "KeyframeStore", "Lazy per-keyframe reader of a map's SBoW sections.")
      .def(py::init<const MapFileReader&>(), py::arg("reader"), py::keep_alive<1, 2>())
      .def_property_readonly("projection", &KeyframeStore::projection)
      .def_property_readonly("entries", &KeyframeStore::entries)
      .def("has", &KeyframeStore::has, py::arg("frame"))
      .def("load", &KeyframeStore::load, py::arg("frame"), py::call_guard<py::gil_scoped_release>());

  py::class_<ScorerOptions>(m, "ScorerOptions")
      .def(py::init<>())
      .def_readwrite("k", &ScorerOptions::k)
      .def_readwrite("use_motion_prior", &ScorerOptions::use_motion_prior)
      .def_readwrite("skip_prior_on_anomaly_keyframes", &ScorerOptions::skip_prior_on_anomaly_keyframes)
      .def("check", &ScorerOptions::check);

  py::class_<FeatureScore>(m, "FeatureScore", "One query feature's likelihood of change and its explanation.")
      .def(py::init<>())
      .def_readwrite("x", &FeatureScore::x)
      .def_readwrite("y", &FeatureScore::y)
      .def_readwrite("scale", &FeatureScore::scale)
      .def_readwrite("likelihood", &FeatureScore::likelihood)
      .def_readwrite("hamming", &FeatureScore::hamming)
      .def_readwrite("anomalous_motion", &FeatureScore::anomalous_motion)
      .def_readwrite("reference", &FeatureScore::reference)
      .def_readwrite("reference_frame", &FeatureScore::reference_frame)
      .def_readwrite("reference_feature", &FeatureScore::reference_feature)
      .def_readwrite("unobserved", &FeatureScore::unobserved)
      .def("__repr__", [](const FeatureScore& s) {
        return "FeatureScore(x=" + std::to_string(s.x) + ", y=" + std::to_string(s.y) +
               ", likelihood=" + std::to_string(s.likelihood) + ", reference_frame=" +
               std::to_string(s.reference_frame) + ")";
      });

  py::class_<ScoreStats>(m, "ScoreStats")
      .def_readonly("query_features", &ScoreStats::query_features)
      .def_readonly("reference_features", &ScoreStats::reference_features)
      .def_readonly("motion_tests", &ScoreStats::motion_tests)
      .def_readonly("anomalous_matches", &ScoreStats::anomalous_matches)
      .def_readonly("ms_knn", &ScoreStats::ms_knn)
      .def_readonly("ms_total", &ScoreStats::ms_total);

  m.def(
      "score",
      [](const ImageFeatures& q, const std::vector<const ImageFeatures*>& refs, const MotionAnomalyTest* prior,
         const ScorerOptions& o) {
        ScoreStats st;
        std::vector<FeatureScore> s;
        {
          // A Python prior re-acquires the GIL in its override, so release it here.
          py::gil_scoped_release release;
          s = score(q, refs, prior, o, &st);
        }
        return py::make_tuple(s, st);
      },
      py::arg("query"), py::arg("references"), py::arg("prior") = py::none(), py::arg("options") = ScorerOptions(),
      "L(f) for every query feature against the reference keyframes: (list of FeatureScore, ScoreStats). "
      "prior=None is the no-prior mode.");
  m.def(
      "likelihoods",
      [](const std::vector<FeatureScore>& s) {
        py::array_t<float> a({static_cast<py::ssize_t>(s.size()), py::ssize_t(4)});
        auto r = a.mutable_unchecked<2>();
        for (std::size_t i = 0; i < s.size(); ++i) {
          r(i, 0) = s[i].x;
          r(i, 1) = s[i].y;
          r(i, 2) = s[i].scale;
          r(i, 3) = s[i].likelihood;
        }
        return a;
      },
      py::arg("scores"), "float32 (N, 4): x, y, scale, likelihood of a score() result.");

  py::class_<VerifiedScorerOptions>(m, "VerifiedScorerOptions",
                                    "Parameters of score_verified (lengths are fractions of the image width).")
      .def(py::init<>())
      .def_readwrite("k", &VerifiedScorerOptions::k)
      .def_readwrite("ratio", &VerifiedScorerOptions::ratio)
      .def_readwrite("max_match_bits", &VerifiedScorerOptions::max_match_bits)
      .def_readwrite("min_inliers", &VerifiedScorerOptions::min_inliers)
      .def_readwrite("ransac_iterations", &VerifiedScorerOptions::ransac_iterations)
      .def_readwrite("reference_inlier_share", &VerifiedScorerOptions::reference_inlier_share)
      .def_readwrite("epipolar", &VerifiedScorerOptions::epipolar)
      .def_readwrite("flow_neighbours", &VerifiedScorerOptions::flow_neighbours)
      .def_readwrite("search_radius", &VerifiedScorerOptions::search_radius)
      .def_readwrite("max_search_radius", &VerifiedScorerOptions::max_search_radius)
      .def_readwrite("scale_tolerance", &VerifiedScorerOptions::scale_tolerance)
      .def_readwrite("support_radius", &VerifiedScorerOptions::support_radius)
      .def_readwrite("support_neighbours", &VerifiedScorerOptions::support_neighbours)
      .def_readwrite("support_weight", &VerifiedScorerOptions::support_weight)
      .def_readwrite("paper_weight", &VerifiedScorerOptions::paper_weight)
      .def_readwrite("chance_correction", &VerifiedScorerOptions::chance_correction)
      .def_readwrite("chance_cap", &VerifiedScorerOptions::chance_cap)
      .def_readwrite("probes", &VerifiedScorerOptions::probes)
      .def_readwrite("max_probes", &VerifiedScorerOptions::max_probes)
      .def_readwrite("probe_inlier_share", &VerifiedScorerOptions::probe_inlier_share)
      .def("check", &VerifiedScorerOptions::check);

  py::class_<VerifiedScoreStats>(m, "VerifiedScoreStats")
      .def_readonly("query_features", &VerifiedScoreStats::query_features)
      .def_readonly("references_used", &VerifiedScoreStats::references_used)
      .def_readonly("tentative_matches", &VerifiedScoreStats::tentative_matches)
      .def_readonly("inliers", &VerifiedScoreStats::inliers)
      .def_readonly("verified", &VerifiedScoreStats::verified)
      .def_readonly("cost_median", &VerifiedScoreStats::cost_median)
      .def_readonly("ms_total", &VerifiedScoreStats::ms_total);

  m.def(
      "score_verified",
      [](const ImageFeatures& q, const std::vector<const ImageFeatures*>& refs, const MotionAnomalyTest* prior,
         const ScorerOptions& paper_options, const VerifiedScorerOptions& o) {
        VerifiedScoreStats st;
        std::vector<FeatureScore> s;
        {
          py::gil_scoped_release release;
          s = score_verified(q, refs, prior, paper_options, o, &st);
        }
        return py::make_tuple(s, st);
      },
      py::arg("query"), py::arg("references"), py::arg("prior") = py::none(),
      py::arg("paper_options") = ScorerOptions(), py::arg("options") = VerifiedScorerOptions(),
      "changedet's default change score of every query feature: (list of FeatureScore, VerifiedScoreStats).");
  m.def(
      "add_probe_points",
      [](const py::array& image, const ImageFeatures& q, const std::vector<const ImageFeatures*>& refs,
         const FeatureExtractor& ex, const VerifiedScorerOptions& o) {
        const cv::Mat img = gray_or_bgr(image);
        py::gil_scoped_release release;
        return add_probe_points(img, q, refs, ex, o);
      },
      py::arg("image"), py::arg("query"), py::arg("references"), py::arg("extractor"),
      py::arg("options") = VerifiedScorerOptions(),
      "The query's features followed by probe points where the references expect structure.");

  py::class_<ChangeRegion>(m, "ChangeRegion", "Scored features grouped into one change region.")
      .def_readonly("box", &ChangeRegion::box)
      .def_readonly("score", &ChangeRegion::score)
      .def_readonly("features", &ChangeRegion::features)
      .def_readonly("members", &ChangeRegion::members)
      .def_readonly("false_alarm", &ChangeRegion::false_alarm,
                    "share of the map's static features scoring as high as its best member (-1: uncalibrated)")
      .def("__repr__", [](const ChangeRegion& g) {
        std::ostringstream os;
        os << "ChangeRegion(box=[" << g.box.x0 << ", " << g.box.y0 << ", " << g.box.x1 << ", " << g.box.y1
           << "], score=" << g.score << ", features=" << g.features << ")";
        return os.str();
      });
  py::class_<ScoreCalibration, std::shared_ptr<ScoreCalibration>>(
      m, "ScoreCalibration", "How a map's static features score: score -> false-alarm rate.")
      .def_static("from_scores", &ScoreCalibration::FromScores, py::arg("scores"), py::arg("scorer_revision") = 1,
                  "from the scores of static features (at least 100)")
      .def("false_alarm", &ScoreCalibration::false_alarm, py::arg("score"),
           "share of static features scoring at least `score`")
      .def_property_readonly("samples", &ScoreCalibration::samples)
      .def_property_readonly("scorer_revision", &ScoreCalibration::scorer_revision,
                             "revision of the default scorer whose scores made it")
      .def_property_readonly("quantiles", &ScoreCalibration::quantiles, "(level, score) pairs, increasing")
      .def("__repr__", [](const ScoreCalibration& c) {
        return "<ScoreCalibration of " + std::to_string(c.samples()) + " static scores>";
      });
  py::class_<RegionOptions>(m, "RegionOptions")
      .def(py::init<>())
      .def_readwrite("min_score", &RegionOptions::min_score)
      .def_readwrite("min_z", &RegionOptions::min_z)
      .def_readwrite("link", &RegionOptions::link)
      .def_readwrite("box_margin", &RegionOptions::box_margin)
      .def("check", &RegionOptions::check);
  m.def(
      "group_regions",
      [](const std::vector<FeatureScore>& s, int width, int height, const RegionOptions& o) {
        return group_regions(s, cv::Size(width, height), o);
      },
      py::arg("scores"), py::arg("width"), py::arg("height"), py::arg("options") = RegionOptions(),
      "Change regions (best first) of scored features in an image of width x height.");

  py::class_<OverlayOptions>(m, "OverlayOptions")
      .def(py::init<>())
      .def_readwrite("alpha", &OverlayOptions::alpha)
      .def_readwrite("footprint", &OverlayOptions::footprint)
      .def_readwrite("clip_quantile", &OverlayOptions::clip_quantile)
      .def_readwrite("regions", &OverlayOptions::regions, "change regions drawn (best first)");
  m.def(
      "render_overlay",
      [](const py::array& image, const std::vector<FeatureScore>& s, const std::vector<Box>& boxes,
         const OverlayOptions& o, const std::vector<ChangeRegion>& regions) {
        const cv::Mat img = gray_or_bgr(image);
        cv::Mat out;
        {
          py::gil_scoped_release release;
          out = render_overlay(img, s, boxes, o, regions);
        }
        return python::mat_to_numpy(out);
      },
      py::arg("image"), py::arg("scores"), py::arg("gt_boxes") = std::vector<Box>(),
      py::arg("options") = OverlayOptions(), py::arg("regions") = std::vector<ChangeRegion>(),
      "Heatmap of the scores on the image (BGR uint8), GT boxes in white, change regions in magenta.");
  m.def(
      "write_overlay_png",
      [](const std::string& path, const py::array& image, const std::vector<FeatureScore>& s,
         const std::vector<Box>& boxes, const OverlayOptions& o, const std::vector<ChangeRegion>& regions) {
        const cv::Mat img = gray_or_bgr(image);
        py::gil_scoped_release release;
        write_overlay_png(path, img, s, boxes, o, regions);
      },
      py::arg("path"), py::arg("image"), py::arg("scores"), py::arg("gt_boxes") = std::vector<Box>(),
      py::arg("options") = OverlayOptions(), py::arg("regions") = std::vector<ChangeRegion>());
}
