// Python bindings of the facade: ChangeDetector, its options and results, the evaluation driver.
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "changedet/changedet.hpp"
#include "numpy_cv.hpp"
#include "progress.hpp"
#include "registry.hpp"

namespace py = pybind11;
using namespace changedet;

namespace {

py::dict ms_dict(const std::map<std::string, double>& ms) {
  py::dict d;
  for (const auto& [k, v] : ms) d[py::str(k)] = v;
  return d;
}

py::object json_to_python(const Json& j) {
  return py::module_::import("json").attr("loads")(j.dump());
}

}  // namespace

CHANGEDET_PYTHON_BINDINGS(30, facade) {
  py::class_<ChangeDetectorOptions>(m, "ChangeDetectorOptions",
                                    "Every pipeline parameter, grouped per component (defaults = SPEC.md).")
      .def(py::init<>())
      .def_readwrite("egomotion", &ChangeDetectorOptions::egomotion)
      .def_readwrite("motion_prior", &ChangeDetectorOptions::motion_prior)
      .def_readwrite("bolcf", &ChangeDetectorOptions::bolcf)
      .def_readwrite("localization", &ChangeDetectorOptions::localization)
      .def_readwrite("detector", &ChangeDetectorOptions::detector)
      .def_readwrite("bits", &ChangeDetectorOptions::bits, "B: bits per binary SIFT code")
      .def_readwrite("projection_seed", &ChangeDetectorOptions::projection_seed)
      .def_readwrite("scorer", &ChangeDetectorOptions::scorer, "the paper scorer's K and prior switches")
      .def_property(
          "scorer_kind", [](const ChangeDetectorOptions& o) { return std::string(scorer_name(o.scorer_kind)); },
          [](ChangeDetectorOptions& o, const std::string& v) { o.scorer_kind = parse_scorer(v); },
          "which scorer detect uses: 'verified' (default), 'paper', 'paper_noprior', 'random'")
      .def_readwrite("verified", &ChangeDetectorOptions::verified)
      .def_readwrite("regions", &ChangeDetectorOptions::regions)
      .def_readwrite("background", &ChangeDetectorOptions::background,
                     "a static camera's background model (BackgroundModelOptions)")
      .def_readwrite("registered", &ChangeDetectorOptions::registered,
                     "a moving camera's registered reference images (RegisteredEvidenceOptions)")
      .def_readwrite("calibration_keyframes", &ChangeDetectorOptions::calibration_keyframes,
                     "build_map calibrates the default scorer on this many keyframes (0: none)")
      .def_readwrite("calibration_references", &ChangeDetectorOptions::calibration_references,
                     "each against this many nearest other keyframes")
      .def_readwrite("learn_motion_prior", &ChangeDetectorOptions::learn_motion_prior)
      .def_readwrite("concurrent_stages", &ChangeDetectorOptions::concurrent_stages,
                     "detect: localize while extracting; build_map: BoLCF index beside the odometry (same results)")
      .def_readwrite("focal_guess", &ChangeDetectorOptions::focal_guess)
      .def_readwrite("unreadable_frames", &ChangeDetectorOptions::unreadable_frames,
                     "UnreadableFrames.FAIL (default) or SKIP: what build_map does with an unreadable image")
      .def("check", &ChangeDetectorOptions::check)
      .def("to_dict", [](const ChangeDetectorOptions& o) { return json_to_python(o.to_json()); })
      .def_static("read", &read_options_file, py::arg("path"), py::arg("base") = ChangeDetectorOptions{},
                  "Options from a YAML/JSON file (SPEC.md names: R, K, B, Tm, Tc, L, ...).");

  py::class_<MapBuildStats>(m, "MapBuildStats")
      .def_readonly("frames", &MapBuildStats::frames)
      .def_readonly("keyframes", &MapBuildStats::keyframes)
      .def_readonly("anomaly_frames", &MapBuildStats::anomaly_frames)
      .def_readonly("odometry_failures", &MapBuildStats::odometry_failures)
      .def_readonly("motion_words", &MapBuildStats::motion_words)
      .def_readonly("vocabulary_words", &MapBuildStats::vocabulary_words)
      .def_readonly("vocabulary_trained_on_map", &MapBuildStats::vocabulary_trained_on_map)
      .def_readonly("intrinsics_guessed", &MapBuildStats::intrinsics_guessed)
      .def_readonly("background_model", &MapBuildStats::background_model,
                    "the map is one static viewpoint and holds its background model")
      .def_readonly("calibration_samples", &MapBuildStats::calibration_samples,
                    "keyframe scores that calibrate the default scorer (0: none)")
      .def_readonly("skipped_frames", &MapBuildStats::skipped_frames, "frames left out (UnreadableFrames.SKIP)")
      .def_property_readonly("ms", [](const MapBuildStats& s) { return ms_dict(s.ms); });

  py::class_<DetectOptions>(m, "DetectOptions", "Which map frames a query may use (loop-closure protocol).")
      .def(py::init<>())
      .def_readwrite("exclude_frame", &DetectOptions::exclude_frame)
      .def_readwrite("exclusion", &DetectOptions::exclusion)
      .def_readwrite("top_r", &DetectOptions::top_r)
      .def_readwrite("use_motion_prior", &DetectOptions::use_motion_prior, "paper scorer: apply the motion prior")
      .def_property(
          "scorer", [](const DetectOptions& o) -> py::object {
            if (!o.scorer) return py::none();
            return py::str(scorer_name(*o.scorer));
          },
          [](DetectOptions& o, const py::object& v) {
            if (v.is_none()) o.scorer.reset();
            else o.scorer = parse_scorer(v.cast<std::string>());
          },
          "None (the detector's scorer) or 'verified' / 'default' / 'paper' / 'paper_noprior' / 'random'");

  py::class_<DetectionResult>(m, "DetectionResult", py::dynamic_attr(),
                              "Every query feature with its likelihood of change.")
      .def_property_readonly("xy",
                             [](const DetectionResult& r) {
                               py::array_t<float> a({static_cast<py::ssize_t>(r.features.size()), py::ssize_t(2)});
                               auto v = a.mutable_unchecked<2>();
                               for (std::size_t i = 0; i < r.features.size(); ++i) {
                                 v(i, 0) = r.features[i].x;
                                 v(i, 1) = r.features[i].y;
                               }
                               return a;
                             })
      .def_property_readonly("likelihood",
                             [](const DetectionResult& r) {
                               py::array_t<float> a(static_cast<py::ssize_t>(r.features.size()));
                               auto v = a.mutable_unchecked<1>();
                               for (std::size_t i = 0; i < r.features.size(); ++i) v(i) = r.features[i].likelihood;
                               return a;
                             })
      .def_property_readonly("scale",
                             [](const DetectionResult& r) {
                               py::array_t<float> a(static_cast<py::ssize_t>(r.features.size()));
                               auto v = a.mutable_unchecked<1>();
                               for (std::size_t i = 0; i < r.features.size(); ++i) v(i) = r.features[i].scale;
                               return a;
                             })
      .def_property_readonly("reference_frame",
                             [](const DetectionResult& r) {
                               py::array_t<int> a(static_cast<py::ssize_t>(r.features.size()));
                               auto v = a.mutable_unchecked<1>();
                               for (std::size_t i = 0; i < r.features.size(); ++i) v(i) = r.features[i].reference_frame;
                               return a;
                             })
      .def_readonly("features", &DetectionResult::features)
      .def_readonly("references", &DetectionResult::references)
      .def_property_readonly("localization",
                             [](const DetectionResult& r) {
                               py::list l;
                               for (const auto& q : r.localization) l.append(py::make_tuple(q.frame, q.distance));
                               return l;
                             })
      .def_readonly("regions", &DetectionResult::regions, "change regions, best first (list of ChangeRegion)")
      .def_readonly("registered_references", &DetectionResult::registered_references,
                    "reference images the default scorer registered onto the query (0: the features alone)")
      .def_readonly("registration_residual", &DetectionResult::registration_residual,
                    "median normalised difference of query and registered references (-1: none registered)")
      .def_property_readonly("boxes",
                             [](const DetectionResult& r) {
                               py::array_t<float> a({static_cast<py::ssize_t>(r.regions.size()), py::ssize_t(4)});
                               auto v = a.mutable_unchecked<2>();
                               for (std::size_t i = 0; i < r.regions.size(); ++i) {
                                 v(i, 0) = static_cast<float>(r.regions[i].box.x0);
                                 v(i, 1) = static_cast<float>(r.regions[i].box.y0);
                                 v(i, 2) = static_cast<float>(r.regions[i].box.x1);
                                 v(i, 3) = static_cast<float>(r.regions[i].box.y1);
                               }
                               return a;
                             },
                             "float32 (N, 4): the regions' boxes [x0, y0, x1, y1] in query pixels, best first")
      .def_property_readonly("region_scores",
                             [](const DetectionResult& r) {
                               py::array_t<float> a(static_cast<py::ssize_t>(r.regions.size()));
                               auto v = a.mutable_unchecked<1>();
                               for (std::size_t i = 0; i < r.regions.size(); ++i) v(i) = r.regions[i].score;
                               return a;
                             })
      .def_property_readonly("false_alarm",
                             [](const DetectionResult& r) {
                               py::array_t<float> a(static_cast<py::ssize_t>(r.false_alarm.size()));
                               auto v = a.mutable_unchecked<1>();
                               for (std::size_t i = 0; i < r.false_alarm.size(); ++i) v(i) = r.false_alarm[i];
                               return a;
                             },
                             "float32 (N,) per feature: the share of the map's static features scoring as high "
                             "(a calibrated false-alarm rate); empty when the map has no calibration")
      .def_property_readonly("scorer", [](const DetectionResult& r) { return std::string(scorer_name(r.scorer)); })
      .def_property_readonly("image_size",
                             [](const DetectionResult& r) { return py::make_tuple(r.image_size.width, r.image_size.height); })
      .def_property_readonly("ms", [](const DetectionResult& r) { return ms_dict(r.ms); })
      .def("__len__", [](const DetectionResult& r) { return r.features.size(); });

  py::class_<MapFrame>(m, "MapFrame")
      .def_readonly("index", &MapFrame::index)
      .def_readonly("timestamp", &MapFrame::timestamp)
      .def_readonly("image_path", &MapFrame::image_path)
      .def_readonly("pose", &MapFrame::pose)
      .def_readonly("keyframe", &MapFrame::keyframe)
      .def_readonly("anomaly", &MapFrame::anomaly)
      .def_readonly("curvature_deg", &MapFrame::curvature_deg);

  py::class_<ChangeDetector>(m, "ChangeDetector", py::dynamic_attr(),
                             "The whole pipeline: build a view-sequence map, then localize and score query images.")
      .def(py::init<ChangeDetectorOptions>(), py::arg("options") = ChangeDetectorOptions{})
      .def_property_readonly("options", &ChangeDetector::options)
      .def("set_options", [](ChangeDetector& d, const ChangeDetectorOptions& o) {
        o.check();
        d.mutable_options() = o;
      })
      .def(
          "build_map",
          [](ChangeDetector& d, const Sequence& seq, py::object progress) {
            const auto cb = python::progress_callback<const std::string&, std::size_t, std::size_t>(progress);
            py::gil_scoped_release release;
            return d.build_map(seq, cb);
          },
          py::arg("sequence"), py::arg("progress") = py::none(),
          "Ego-motion, motion prior, BoLCF vocabulary + index and SBoW keyframe features. "
          "progress(stage, done, total) is called after every frame of each stage (see "
          "changedet.progress.tqdm_callback); Ctrl-C raises KeyboardInterrupt within a frame or so "
          "and leaves the detector without a map.")
      .def(
          "add_frames",
          [](ChangeDetector& d, const Sequence& seq, std::size_t first, std::size_t count, py::object progress) {
            const auto cb = python::progress_callback<const std::string&, std::size_t, std::size_t>(progress);
            py::gil_scoped_release release;
            return d.add_frames(seq, first, count, cb);
          },
          py::arg("sequence"), py::arg("first") = 0, py::arg("count") = 0, py::arg("progress") = py::none())
      .def(
          "set_motion_prior",
          [](ChangeDetector& d, std::shared_ptr<MotionVocabulary> p) { d.set_motion_prior(std::move(p)); },
          py::arg("prior"), "Use a motion prior learned elsewhere (build_map then learns none).")
      .def(
          "set_vocabulary", [](ChangeDetector& d, std::shared_ptr<Vocabulary> v) { d.set_vocabulary(std::move(v)); },
          py::arg("vocabulary"), "Use a BoLCF vocabulary trained on an independent image set.")
      .def("save", &ChangeDetector::save, py::arg("path"), py::call_guard<py::gil_scoped_release>())
      .def_static(
          "load",
          [](const std::string& path, const std::optional<std::string>& vocabulary) {
            py::gil_scoped_release release;
            return ChangeDetector::load(path, vocabulary.value_or(std::string()));
          },
          py::arg("path"), py::arg("vocabulary") = py::none(),
          "Opens a map file. A map built with a vocabulary file references it (content hash + file name): give "
          "`vocabulary` (a path), else it is looked up beside the map; a different file raises IoError naming both "
          "hashes.")
      .def("has_map", &ChangeDetector::has_map)
      .def("__len__", &ChangeDetector::size)
      .def_property_readonly(
          "vocabulary_words",
          [](const ChangeDetector& d) { return d.has_map() ? d.localizer().vocabulary().size() : std::size_t(0); },
          "BoLCF vocabulary size (0 without a map)")
      .def_property_readonly(
          "motion_words", [](const ChangeDetector& d) { return d.motion_prior() ? d.motion_prior()->size() : std::size_t(0); },
          "motion prior vocabulary size (0 without a prior)")
      .def_property_readonly(
          "image_size", [](const ChangeDetector& d) { return py::make_tuple(d.image_size().width, d.image_size().height); },
          "(width, height) of the map's images; (0, 0) without a map")
      .def_property_readonly(
          "calibration",
          [](const ChangeDetector& d) {
            return d.calibration() ? std::make_shared<sbow::ScoreCalibration>(*d.calibration())
                                   : std::shared_ptr<sbow::ScoreCalibration>();
          },
          "the default scorer's ScoreCalibration on this map (None for maps built without one, or with a stale "
          "one: stale_calibration_revision)")
      .def_property_readonly("stale_calibration_revision", &ChangeDetector::stale_calibration_revision,
                             "revision of the scorer that made a calibration load() left out (0: none)")
      .def_readonly_static("scorer_revision", &ChangeDetector::kVerifiedScorerRevision,
                           "this build's default scorer revision (a map's calibration must match it)")
      .def_property_readonly(
          "background_model",
          [](const ChangeDetector& d) {
            return d.background_model() ? std::make_shared<imgdiff::BackgroundModel>(*d.background_model())
                                        : std::shared_ptr<imgdiff::BackgroundModel>();
          },
          "the static camera's BackgroundModel when the map is one static viewpoint, else None")
      .def_property_readonly("frames", &ChangeDetector::frames)
      .def("keyframes", &ChangeDetector::keyframes)
      .def_property_readonly("motion_prior",
                             [](const ChangeDetector& d) {
                               // A copy: Python owns it independently of the detector.
                               return d.motion_prior() ? std::make_shared<MotionVocabulary>(*d.motion_prior())
                                                       : std::shared_ptr<MotionVocabulary>();
                             })
      .def(
          "localize",
          [](const ChangeDetector& d, const py::array& image, int top_r, const DetectOptions& o) {
            const cv::Mat img = python::image_from_numpy(image);
            py::gil_scoped_release release;
            return d.localize(img, top_r, o);
          },
          py::arg("image"), py::arg("top_r") = 0, py::arg("options") = DetectOptions{},
          "Top-R map frames (best first) for a uint8 image.")
      .def(
          "detect",
          [](const ChangeDetector& d, const py::array& image, const DetectOptions& o) {
            const cv::Mat img = python::image_from_numpy(image);
            py::gil_scoped_release release;
            return d.detect(img, o);
          },
          py::arg("image"), py::arg("options") = DetectOptions{},
          "Localize, predict from the references, score every feature; returns a DetectionResult.");

  py::class_<EvaluationOptions>(m, "EvaluationOptions")
      .def(py::init<>())
      .def_readwrite("radius_m", &EvaluationOptions::radius_m)
      .def_readwrite("max_tasks", &EvaluationOptions::max_tasks)
      .def_readwrite("sweep_r", &EvaluationOptions::sweep_r, "also report IAIR for these R (key iair_vs_r)")
      .def_readwrite("sweep_bits", &EvaluationOptions::sweep_bits,
                     "also report IAIR with/without the prior for these B, 16..256 (key iair_vs_bits); the "
                     "references' SBoW features are re-extracted from the map's images once")
      .def_readwrite("sweep_keyframe_step", &EvaluationOptions::sweep_keyframe_step,
                     "also report the motion-prior effect with references every STEP-th frame (key "
                     "prior_effect_vs_keyframe_step); features of non-keyframes are extracted on demand")
      .def_readwrite("scorers", &EvaluationOptions::scorers,
                     "also compare these scorers (key scorers): verified, default, paper, paper_noprior, random, "
                     "flow_difference, median_background")
      .def_readwrite("map_sequence", &EvaluationOptions::map_sequence,
                     "folder of the map's frame images for those two sweeps and the image baselines ('' = the dataset folder)");

  m.def(
      "evaluate",
      [](const ChangeDetector& d, const std::string& dataset, const std::string& tasks_file,
         const EvaluationOptions& o, py::object progress) {
        const eval::TaskSet ts = eval::TaskSet::Read(tasks_file.empty() ? dataset + "/tasks.json" : tasks_file);
        const auto cb = python::progress_callback<const std::string&, std::size_t, std::size_t>(progress);
        EvaluationReport rep;
        {
          py::gil_scoped_release release;
          rep = evaluate_tasks(d, ts, dataset, o, cb);
        }
        return json_to_python(rep.to_json());
      },
      py::arg("detector"), py::arg("dataset"), py::arg("tasks") = "", py::arg("options") = EvaluationOptions{},
      py::arg("progress") = py::none(),
      "The paper's protocol on a dataset with tasks.json; returns the `changedet evaluate` JSON as a dict "
      "(changedet.evaluate wraps it in an EvaluationReport). progress(stage, done, total) after every task.");
}
