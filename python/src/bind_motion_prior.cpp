// Python bindings of the motion prior: options, learner, clustering, vocabulary.
// Motions are numpy arrays of shape (N, 4): x_start, y_start, x_end, y_end in pixels.
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "changedet/core.hpp"
#include "changedet/motion_prior.hpp"
#include "progress.hpp"
#include "registry.hpp"

namespace py = pybind11;
using namespace changedet;

namespace {

std::vector<MotionFeature> motions_from_numpy(const py::array& a, const char* what) {
  const auto f = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(a);
  if (!f) throw py::value_error(std::string(what) + ": expected a numeric array of shape (N, 4)");
  if (f.ndim() == 1 && f.shape(0) == 4) {
    auto r = f.unchecked<1>();
    return {MotionFeature(r(0), r(1), r(2), r(3))};
  }
  if (f.ndim() != 2 || f.shape(1) != 4)
    throw py::value_error(std::string(what) + ": expected an array of shape (N, 4) or (4,)");
  std::vector<MotionFeature> out(static_cast<std::size_t>(f.shape(0)));
  auto r = f.unchecked<2>();
  for (py::ssize_t i = 0; i < f.shape(0); ++i)
    out[static_cast<std::size_t>(i)] = MotionFeature(r(i, 0), r(i, 1), r(i, 2), r(i, 3));
  return out;
}

py::array_t<float> motions_to_numpy(const std::vector<MotionFeature>& v) {
  py::array_t<float> a({static_cast<py::ssize_t>(v.size()), py::ssize_t(4)});
  auto r = a.mutable_unchecked<2>();
  for (std::size_t i = 0; i < v.size(); ++i) {
    r(i, 0) = v[i].x0;
    r(i, 1) = v[i].y0;
    r(i, 2) = v[i].x1;
    r(i, 3) = v[i].y1;
  }
  return a;
}

}  // namespace

CHANGEDET_PYTHON_BINDINGS(10, motion_prior) {
  py::enum_<MotionSearch>(m, "MotionSearch", "How the clustering's 1-NN searches are done.")
      .value("KD_TREE", MotionSearch::kKdTree)
      .value("BRUTE_FORCE", MotionSearch::kBruteForce);

  auto opts = py::class_<MotionPriorOptions>(
      m, "MotionPriorOptions",
      "Parameters of the motion prior (SPEC.md defaults). Keyword arguments set fields: "
      "MotionPriorOptions(database_size=10000, rounds=100, words=1000, tm=0). tm=0 (default) calibrates "
      "Tm on held-out training motions so that tm_false_alarm of them are anomalous; tm=10 is the paper's.");
  opts.def(py::init([](const py::kwargs& kw) {
             MotionPriorOptions o;
             py::object self = py::cast(o);
             for (const auto& item : kw) {
               const std::string k = py::str(item.first);
               if (!py::hasattr(self, k.c_str())) throw py::value_error("MotionPriorOptions: unknown field '" + k + "'");
               self.attr(k.c_str()) = item.second;
             }
             o = self.cast<MotionPriorOptions>();
             o.check();
             return o;
           }))
      .def("check", &MotionPriorOptions::check, "Raises ValueError naming the first bad field.");
#define CD_FIELD(name) opts.def_readwrite(#name, &MotionPriorOptions::name)
  CD_FIELD(database_size);
  CD_FIELD(rounds);
  CD_FIELD(words);
  CD_FIELD(tm);
  CD_FIELD(tm_false_alarm);
  CD_FIELD(calibration_features);
  CD_FIELD(reference_width);
  CD_FIELD(unit_offset);
  CD_FIELD(unit_length);
  CD_FIELD(use_poses);
  CD_FIELD(skip_anomaly);
  CD_FIELD(both_directions);
  CD_FIELD(all_offsets);
  CD_FIELD(start_stride);
  CD_FIELD(max_features);
  CD_FIELD(seed);
  CD_FIELD(search);
  CD_FIELD(threads);
#undef CD_FIELD

  py::class_<MotionPriorStats>(m, "MotionPriorStats", "What learning did.")
      .def_readonly("tracks", &MotionPriorStats::tracks)
      .def_readonly("features_seen", &MotionPriorStats::features_seen)
      .def_readonly("features_skipped_anomaly", &MotionPriorStats::features_skipped_anomaly)
      .def_readonly("features_skipped_invalid", &MotionPriorStats::features_skipped_invalid)
      .def_readonly("features_stored", &MotionPriorStats::features_stored)
      .def_readonly("unit_length", &MotionPriorStats::unit_length)
      .def_readonly("database_size", &MotionPriorStats::database_size)
      .def_readonly("rounds", &MotionPriorStats::rounds)
      .def_readonly("words", &MotionPriorStats::words)
      .def_readonly("pass_histogram", &MotionPriorStats::pass_histogram)
      .def_readonly("min_word_passes", &MotionPriorStats::min_word_passes)
      .def_readonly("mutual_share", &MotionPriorStats::mutual_share)
      .def_readonly("collect_ms", &MotionPriorStats::collect_ms)
      .def_readonly("cluster_ms", &MotionPriorStats::cluster_ms)
      .def_readonly("tm", &MotionPriorStats::tm, "Tm of the vocabulary (pixels of a reference_width-wide image)")
      .def_readonly("tm_calibrated", &MotionPriorStats::tm_calibrated)
      .def_readonly("calibration_features", &MotionPriorStats::calibration_features)
      .def_readonly("calibration_q50", &MotionPriorStats::calibration_q50)
      .def_readonly("calibration_q90", &MotionPriorStats::calibration_q90)
      .def_readonly("calibration_q95", &MotionPriorStats::calibration_q95)
      .def_readonly("calibration_q99", &MotionPriorStats::calibration_q99);

  py::class_<MotionVocabulary, MotionAnomalyTest, std::shared_ptr<MotionVocabulary>>(m, "MotionVocabulary",
                                                  "Motion words with a kd-tree; the query-time anomaly test.")
      .def(py::init<>())
      .def(py::init([](const py::array& words, int image_width, double tm, int reference_width) {
             return MotionVocabulary(motions_from_numpy(words, "MotionVocabulary(words)"), image_width, tm,
                                     reference_width);
           }),
           py::arg("words"), py::arg("image_width"), py::arg("tm") = 10.0, py::arg("reference_width") = 1024)
      .def("__len__", &MotionVocabulary::size)
      .def_property_readonly("words", [](const MotionVocabulary& v) { return motions_to_numpy(v.words()); })
      .def_property_readonly("image_width", &MotionVocabulary::image_width)
      .def_property_readonly("tm", &MotionVocabulary::tm)
      .def_property_readonly("reference_width", &MotionVocabulary::reference_width)
      .def("threshold_px", &MotionVocabulary::threshold_px, py::arg("image_width"),
           "Tm in pixels of an image this wide.")
      .def(
          "nearest_distance",
          [](const MotionVocabulary& v, const py::array& q, int image_width) -> py::object {
            const auto f = motions_from_numpy(q, "nearest_distance(q)");
            std::vector<double> d;
            {
              py::gil_scoped_release release;
              d = v.nearest_distances(f, image_width);
            }
            if (q.ndim() == 1) return py::float_(d[0]);
            return py::array_t<double>(static_cast<py::ssize_t>(d.size()), d.data());
          },
          py::arg("q"), py::arg("image_width"),
          "Distance to the nearest word (pixels of this image) for one motion (4,) or many (N, 4).")
      .def(
          "nearest_word",
          [](const MotionVocabulary& v, const py::array& q, int image_width) {
            const auto f = motions_from_numpy(q, "nearest_word(q)");
            if (f.size() != 1) throw py::value_error("nearest_word: expected one motion of shape (4,)");
            int w = -1;
            const double d = v.nearest_distance(f[0], image_width, &w);
            return py::make_tuple(w, d);
          },
          py::arg("q"), py::arg("image_width"), "(index of the nearest word or -1, its distance).")
      .def(
          "is_anomalous",
          [](const MotionVocabulary& v, float xq, float yq, float xr, float yr, int image_width) {
            return v.is_anomalous(xq, yq, xr, yr, image_width);
          },
          py::arg("xq"), py::arg("yq"), py::arg("xr"), py::arg("yr"), py::arg("image_width"))
      .def(
          "anomalous",
          [](const MotionVocabulary& v, const py::array& q, int image_width) {
            const auto f = motions_from_numpy(q, "anomalous(q)");
            std::vector<double> d;
            double t = 0;
            {
              py::gil_scoped_release release;
              d = v.nearest_distances(f, image_width);
              t = v.threshold_px(image_width);
            }
            py::array_t<bool> out(static_cast<py::ssize_t>(d.size()));
            auto r = out.mutable_unchecked<1>();
            for (std::size_t i = 0; i < d.size(); ++i) r(i) = d[i] > t;
            return out;
          },
          py::arg("q"), py::arg("image_width"), "is_anomalous for many motions (N, 4): a bool array.")
      .def("to_bytes",
           [](const MotionVocabulary& v) {
             const auto b = v.to_bytes();
             return py::bytes(reinterpret_cast<const char*>(b.data()), b.size());
           })
      .def_static(
          "from_bytes",
          [](const py::bytes& b, const std::string& context) {
            const std::string s = b;
            return MotionVocabulary::from_bytes(reinterpret_cast<const std::uint8_t*>(s.data()), s.size(), context);
          },
          py::arg("data"), py::arg("context") = "motion vocabulary")
      .def("save", &MotionVocabulary::save, py::arg("map"), "Adds the section 'motion_prior.vocabulary'.")
      .def_static("load", &MotionVocabulary::load, py::arg("map"), "Reads it back; IoError when missing or corrupt.")
      .def("__repr__", [](const MotionVocabulary& v) {
        return "MotionVocabulary(" + std::to_string(v.size()) + " words, image_width=" +
               std::to_string(v.image_width()) + ", tm=" + std::to_string(v.tm()) + ")";
      });
  m.attr("MotionVocabulary").attr("SECTION") = MotionVocabulary::kSection;

  py::class_<MotionPriorLearner>(m, "MotionPriorLearner", "Collects motion features from tracks, learns the vocabulary.")
      .def(py::init([](const py::object& options) {
             return MotionPriorLearner(options.is_none() ? MotionPriorOptions() : options.cast<MotionPriorOptions>());
           }),
           py::arg("options") = py::none())
      .def_property_readonly("options", &MotionPriorLearner::options)
      .def(
          "add_tracks",
          [](MotionPriorLearner& l, const std::vector<Track>& tracks, const py::object& anomaly, int image_width,
             const py::object& poses) {
            const std::vector<bool> a = anomaly.is_none() ? std::vector<bool>() : anomaly.cast<std::vector<bool>>();
            const std::vector<Pose> p = poses.is_none() ? std::vector<Pose>() : poses.cast<std::vector<Pose>>();
            py::gil_scoped_release release;
            l.add_tracks(tracks, a, image_width, p);
          },
          py::arg("tracks"), py::arg("anomaly") = py::none(), py::arg("image_width"), py::arg("poses") = py::none(),
          "Adds one sequence's tracks; anomaly[f] flags anomaly ego-motion frames; poses give a metric unit.")
      .def(
          "add_features",
          [](MotionPriorLearner& l, const py::array& f, int image_width) {
            l.add_features(motions_from_numpy(f, "add_features"), image_width);
          },
          py::arg("features"), py::arg("image_width"))
      .def_property_readonly("features", [](const MotionPriorLearner& l) { return motions_to_numpy(l.features()); })
      .def_property_readonly("image_width", &MotionPriorLearner::image_width)
      .def(
          "learn",
          [](MotionPriorLearner& l, py::object progress) {
            const auto cb = python::progress_callback<std::size_t, std::size_t>(progress);
            py::gil_scoped_release release;
            return l.learn(cb);
          },
          py::arg("progress") = py::none(),
          "Clusters the features into the vocabulary; progress(round, rounds) after every round, "
          "Ctrl-C stops it there (KeyboardInterrupt).")
      .def_property_readonly("stats", &MotionPriorLearner::stats)
      .def("clear", &MotionPriorLearner::clear)
      .def(
          "unit_end_frames",
          [](const MotionPriorLearner& l, int frame_count, const py::object& poses) {
            const std::vector<Pose> p = poses.is_none() ? std::vector<Pose>() : poses.cast<std::vector<Pose>>();
            return l.unit_end_frames(frame_count, p);
          },
          py::arg("frame_count"), py::arg("poses") = py::none());

  m.def(
      "cluster_motion_features",
      [](const py::array& features, const py::object& options) {
        const auto f = motions_from_numpy(features, "cluster_motion_features");
        const MotionPriorOptions o = options.is_none() ? MotionPriorOptions() : options.cast<MotionPriorOptions>();
        MotionPriorStats stats;
        std::vector<int> passes;
        std::vector<std::size_t> idx;
        {
          py::gil_scoped_release release;
          idx = cluster_motion_features(f, o, &stats, &passes);
        }
        std::vector<std::int64_t> idx64(idx.begin(), idx.end());
        return py::make_tuple(py::array_t<std::int64_t>(static_cast<py::ssize_t>(idx64.size()), idx64.data()),
                              py::array_t<int>(static_cast<py::ssize_t>(passes.size()), passes.data()), stats);
      },
      py::arg("features"), py::arg("options") = py::none(),
      "Mutual-NN consistency clustering: (word indices, most passes first; pass count per feature; stats).");
}
