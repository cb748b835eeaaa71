// Python bindings of the online detector (facade/stream.hpp, facade/evaluate_stream.hpp).
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "changedet/changedet.hpp"
#include "numpy_cv.hpp"
#include "progress.hpp"
#include "registry.hpp"

namespace py = pybind11;
using namespace changedet;

CHANGEDET_PYTHON_BINDINGS(31, stream) {
  py::class_<StreamOptions>(m, "StreamOptions", "The online detector's settings (filter, odometry, references).")
      .def(py::init<>())
      .def_readwrite("filter", &StreamOptions::filter)
      .def_readwrite("observation_top_k", &StreamOptions::observation_top_k,
                     "map frames whose NBNN distances the filter sees per frame")
      .def_readwrite("use_odometry", &StreamOptions::use_odometry,
                     "the stream's VO: a standstill does not move the belief")
      .def_readwrite("camera", &StreamOptions::camera, "the stream's camera for its VO (None: the map's focal guess)")
      .def_readwrite("detect_changes", &StreamOptions::detect_changes, "score changes on every frame")
      .def_readwrite("min_reference_weight", &StreamOptions::min_reference_weight,
                     "references: posterior keyframes of weight >= this times the best one's")
      .def_property(
          "references", [](const StreamOptions& o) { return std::string(stream_references_name(o.references)); },
          [](StreamOptions& o, const std::string& v) { o.references = parse_stream_references(v); },
          "'checked' (default: the frame's own top-R unless the posterior contradicts its top-1), 'posterior', "
          "'single'")
      .def_readwrite("veto_mass", &StreamOptions::veto_mass,
                     "checked references: the posterior mass near the frame's own top-1 below which it is overruled")
      .def_readwrite("detect", &StreamOptions::detect, "per-frame DetectOptions (scorer, top_r, exclusion)")
      .def("check", &StreamOptions::check);

  py::class_<StreamFrame>(m, "StreamFrame", py::dynamic_attr(), "What the online detector says about one frame.")
      .def_readonly("index", &StreamFrame::index, "0-based position in the stream")
      .def_readonly("timestamp", &StreamFrame::timestamp)
      .def_readonly("localization", &StreamFrame::localization, "the posterior's top map frames (FrameWeight), best first")
      .def_readonly("confidence", &StreamFrame::confidence)
      .def_readonly("lost", &StreamFrame::lost)
      .def_readonly("position", &StreamFrame::position, "arc length along the map of the best estimate")
      .def_readonly("advance", &StreamFrame::advance, "the motion predicted since the previous frame (map units)")
      .def_readonly("motion", &StreamFrame::motion, "the stream's VO status on this frame")
      .def_readonly("observation", &StreamFrame::observation, "this frame's own NBNN top (single-frame localization)")
      .def_readonly("detection", &StreamFrame::detection, "change scores and regions (a DetectionResult)")
      .def_readonly("references_from_posterior", &StreamFrame::references_from_posterior)
      .def_property_readonly("regions", [](const StreamFrame& f) { return f.detection.regions; })
      .def_property_readonly("features", [](const StreamFrame& f) { return f.detection.features; })
      .def_property_readonly("best_frame",
                             [](const StreamFrame& f) { return f.localization.empty() ? -1 : f.localization.front().frame; })
      .def_property_readonly("ms", [](const StreamFrame& f) {
        py::dict d;
        for (const auto& [k, v] : f.ms) d[py::str(k)] = v;
        return d;
      });

  py::class_<DetectionStream>(m, "DetectionStream",
                              "The online detector over a loaded map: push frames in time order.")
      .def(py::init<const ChangeDetector&, StreamOptions>(), py::arg("detector"), py::arg("options") = StreamOptions{},
           py::keep_alive<1, 2>())
      .def(
          "push",
          [](DetectionStream& s, const py::array& image, std::optional<double> timestamp) {
            const cv::Mat img = python::image_from_numpy(image, "DetectionStream.push");
            py::gil_scoped_release release;
            return s.push(img, timestamp);
          },
          py::arg("image"), py::arg("timestamp") = py::none(),
          "The next frame (uint8, any size) at `timestamp` seconds (None: one map frame interval after the "
          "previous one); returns a StreamFrame. ValueError on an empty image, a frame before the previous "
          "one in time, or a frame of another size than the stream's first; the stream is then unchanged.")
      .def("reset", &DetectionStream::reset, "forget the stream: uniform belief, odometry restarted, index 0")
      .def(
          "references", [](const DetectionStream& s, const DetectOptions& o) { return s.references(o); },
          py::arg("options") = DetectOptions{}, "the change references the posterior gives now")
      .def_property_readonly("frames", &DetectionStream::frames, "frames pushed since construction or reset")
      .def_property_readonly("filter", &DetectionStream::filter, py::return_value_policy::reference_internal)
      .def_property_readonly("map_speed", &DetectionStream::map_speed, "map units per second (the speed prior)")
      .def_static("map_positions", &DetectionStream::map_positions, py::arg("detector"),
                  "each map frame's arc length (metres with poses)");

  py::class_<StreamEvaluationOptions>(m, "StreamEvaluationOptions")
      .def(py::init<>())
      .def_readwrite("stream", &StreamEvaluationOptions::stream)
      .def_readwrite("tasks", &StreamEvaluationOptions::tasks)
      .def_readwrite("warmup_frames", &StreamEvaluationOptions::warmup_frames)
      .def_readwrite("kidnap_trials", &StreamEvaluationOptions::kidnap_trials)
      .def_readwrite("kidnap_jump", &StreamEvaluationOptions::kidnap_jump)
      .def_readwrite("settle_frames", &StreamEvaluationOptions::settle_frames)
      .def_readwrite("relocalize_within", &StreamEvaluationOptions::relocalize_within)
      .def_readwrite("max_recovery_frames", &StreamEvaluationOptions::max_recovery_frames)
      .def_readwrite("max_frames", &StreamEvaluationOptions::max_frames)
      .def_readwrite("seed", &StreamEvaluationOptions::seed)
      .def_readwrite("run_tasks", &StreamEvaluationOptions::run_tasks);

  m.def(
      "evaluate_stream",
      [](const ChangeDetector& d, const std::string& dataset, const std::string& tasks_file,
         const StreamEvaluationOptions& o, py::object progress) {
        const eval::TaskSet ts = eval::TaskSet::Read(tasks_file.empty() ? dataset + "/tasks.json" : tasks_file);
        const auto cb = python::progress_callback<const std::string&, std::size_t, std::size_t>(progress);
        StreamEvaluationReport rep;
        {
          py::gil_scoped_release release;
          rep = evaluate_stream(d, ts, dataset, o, cb);
        }
        const auto load = [](const Json& j) { return py::module_::import("json").attr("loads")(j.dump()); };
        py::dict out;
        out["localization"] = load(rep.localization.to_json());
        out["warmup_frames"] = rep.warmup_frames;
        if (rep.tasks_run) {
          out["single_frame"] = load(rep.single_frame.to_json());
          out["stream"] = load(rep.stream.to_json());
        }
        return out;
      },
      py::arg("detector"), py::arg("dataset"), py::arg("tasks") = "", py::arg("options") = StreamEvaluationOptions{},
      py::arg("progress") = py::none(),
      "`changedet evaluate --stream` as a dict: localization along the query traversal (stream and single "
      "frame, kidnaps), and the tasks with single-frame and with stream references.");
}
