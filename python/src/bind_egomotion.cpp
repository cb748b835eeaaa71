// Python bindings of the ego-motion component: KLT tracker, visual odometry, curvature,
// anomaly ego-motion filter, keyframes.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "changedet/core.hpp"
#include "changedet/egomotion.hpp"
#include "numpy_cv.hpp"
#include "progress.hpp"
#include "registry.hpp"

namespace py = pybind11;
using namespace changedet;

namespace {

std::vector<cv::Point2f> points_from_numpy(const py::array& a, const char* what) {
  const auto f = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(a);
  if (!f || f.ndim() != 2 || f.shape(1) != 2)
    throw py::value_error(std::string(what) + ": expected an array of shape (N, 2)");
  std::vector<cv::Point2f> out(static_cast<std::size_t>(f.shape(0)));
  auto r = f.unchecked<2>();
  for (py::ssize_t i = 0; i < f.shape(0); ++i) out[static_cast<std::size_t>(i)] = cv::Point2f(r(i, 0), r(i, 1));
  return out;
}

std::vector<Eigen::Vector3d> centers_from_numpy(const py::array& a) {
  const auto f = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(a);
  if (!f || f.ndim() != 2 || f.shape(1) != 3) throw py::value_error("curvature: expected centers of shape (N, 3)");
  std::vector<Eigen::Vector3d> out(static_cast<std::size_t>(f.shape(0)));
  auto r = f.unchecked<2>();
  for (py::ssize_t i = 0; i < f.shape(0); ++i) out[static_cast<std::size_t>(i)] = {r(i, 0), r(i, 1), r(i, 2)};
  return out;
}

}  // namespace

CHANGEDET_PYTHON_BINDINGS(10, egomotion) {
  py::enum_<KeyframeMode>(m, "KeyframeMode", "How keyframes are chosen.")
      .value("EVERY_N", KeyframeMode::EveryN)
      .value("TRACK_SURVIVAL", KeyframeMode::TrackSurvival);

  auto opts = py::class_<EgoMotionOptions>(m, "EgoMotionOptions",
                                           "Every parameter of the ego-motion component (SPEC.md defaults). "
                                           "Keyword arguments set fields: EgoMotionOptions(curvature_window=10).");
  opts.def(py::init([](const py::kwargs& kw) {
             EgoMotionOptions o;
             py::object self = py::cast(o);
             for (const auto& item : kw) {
               const std::string k = py::str(item.first);
               if (!py::hasattr(self, k.c_str())) throw py::value_error("EgoMotionOptions: unknown field '" + k + "'");
               self.attr(k.c_str()) = item.second;
             }
             o = self.cast<EgoMotionOptions>();
             o.check();
             return o;
           }))
      .def("check", &EgoMotionOptions::check, "Raises ValueError naming the first bad field.");
#define CD_FIELD(name) opts.def_readwrite(#name, &EgoMotionOptions::name)
  CD_FIELD(max_corners);
  CD_FIELD(grid_cols);
  CD_FIELD(grid_rows);
  CD_FIELD(quality_level);
  CD_FIELD(min_distance);
  CD_FIELD(block_size);
  CD_FIELD(redetect_fraction);
  CD_FIELD(lk_window);
  CD_FIELD(lk_levels);
  CD_FIELD(lk_iterations);
  CD_FIELD(lk_epsilon);
  CD_FIELD(fb_max_error);
  CD_FIELD(border);
  CD_FIELD(keep_finished_tracks);
  CD_FIELD(min_tracks);
  CD_FIELD(min_inliers);
  CD_FIELD(ransac_threshold);
  CD_FIELD(ransac_confidence);
  CD_FIELD(ransac_method);
  CD_FIELD(min_parallax);
  CD_FIELD(min_rotation_deg);
  CD_FIELD(blank_stddev);
  CD_FIELD(metric_from_poses);
  CD_FIELD(speed);
  CD_FIELD(curvature_window);
  CD_FIELD(curvature_threshold_deg);
  CD_FIELD(keyframe_mode);
  CD_FIELD(keyframe_step);
  CD_FIELD(keyframe_min_survival);
  CD_FIELD(keyframe_min_gap);
  CD_FIELD(keyframe_max_gap);
  CD_FIELD(keyframe_max_rotation_deg);
  CD_FIELD(keyframe_min_track_age);
#undef CD_FIELD
  opts.def("__repr__", [](const EgoMotionOptions& o) {
    return "EgoMotionOptions(max_corners=" + std::to_string(o.max_corners) +
           ", curvature_window=" + std::to_string(o.curvature_window) +
           ", curvature_threshold_deg=" + std::to_string(o.curvature_threshold_deg) +
           ", keyframe_step=" + std::to_string(o.keyframe_step) + ", ...)";
  });

  py::class_<TrackerFrameStats>(m, "TrackerFrameStats", "What the KLT tracker did on one frame.")
      .def_readonly("frame", &TrackerFrameStats::frame)
      .def_readonly("tracked", &TrackerFrameStats::tracked)
      .def_readonly("lost", &TrackerFrameStats::lost)
      .def_readonly("detected", &TrackerFrameStats::detected)
      .def_readonly("active", &TrackerFrameStats::active)
      .def_readonly("blank", &TrackerFrameStats::blank)
      .def_readonly("ms", &TrackerFrameStats::ms);

  py::class_<KltTracker>(m, "KltTracker",
                         "KLT tracker (goodFeaturesToTrack + pyramidal Lucas-Kanade, forward-backward check, "
                         "per-cell re-detection). Tracks keep their whole history.")
      .def(py::init<const EgoMotionOptions&>(), py::arg("options") = EgoMotionOptions())
      .def(
          "process",
          [](KltTracker& t, const py::array& image) {
            const cv::Mat img = python::image_from_numpy(image);
            py::gil_scoped_release release;
            return t.process(img);
          },
          py::arg("image"), "Tracks into the next frame (uint8 gray or BGR).")
      .def("end_all_tracks", &KltTracker::end_all_tracks)
      .def("reset", &KltTracker::reset)
      .def_property_readonly("frames", &KltTracker::frames)
      .def_property_readonly("tracks", &KltTracker::tracks, "All tracks so far (copies).")
      .def_property_readonly("active", &KltTracker::active, "Indices into tracks of the tracks in the last frame.")
      .def("active_ids", &KltTracker::active_ids)
      .def("take_finished_tracks", &KltTracker::take_finished_tracks)
      .def_property_readonly("stats", &KltTracker::stats)
      .def_property_readonly("options", &KltTracker::options);

  py::enum_<OdometryStatus>(m, "OdometryStatus", "Per-frame outcome of the visual odometry.")
      .value("OK", OdometryStatus::Ok)
      .value("FIRST_FRAME", OdometryStatus::FirstFrame)
      .value("TOO_FEW_TRACKS", OdometryStatus::TooFewTracks)
      .value("STANDSTILL", OdometryStatus::Standstill)
      .value("PURE_ROTATION", OdometryStatus::PureRotation)
      .value("BLANK", OdometryStatus::Blank)
      .value("ESTIMATION_FAILED", OdometryStatus::EstimationFailed)
      .def_property_readonly("label", [](OdometryStatus s) { return to_string(s); });
  m.def("odometry_status_from_string", &odometry_status_from_string, py::arg("name"));

  py::class_<OdometryFrame>(m, "OdometryFrame",
                            "One frame of visual odometry: R, t relative to the previous frame "
                            "(pose_i = pose_{i-1} * [R|t], KITTI convention).")
      .def(py::init<>())
      .def_readwrite("index", &OdometryFrame::index)
      .def_readwrite("R", &OdometryFrame::R)
      .def_readwrite("t", &OdometryFrame::t)
      .def_readwrite("inliers", &OdometryFrame::inliers)
      .def_readwrite("tracks", &OdometryFrame::tracks)
      .def_readwrite("parallax", &OdometryFrame::parallax)
      .def_readwrite("status", &OdometryFrame::status)
      .def_readwrite("curvature_deg", &OdometryFrame::curvature_deg)
      .def_readwrite("anomaly", &OdometryFrame::anomaly)
      .def_readwrite("keyframe", &OdometryFrame::keyframe)
      .def_readwrite("ms", &OdometryFrame::ms)
      .def("valid", &OdometryFrame::valid)
      .def("relative", &OdometryFrame::relative)
      .def("__repr__", [](const OdometryFrame& f) {
        return "OdometryFrame(index=" + std::to_string(f.index) + ", status=" + to_string(f.status) +
               ", inliers=" + std::to_string(f.inliers) + ", curvature_deg=" + std::to_string(f.curvature_deg) +
               ", anomaly=" + (f.anomaly ? "True" : "False") + ", keyframe=" + (f.keyframe ? "True" : "False") + ")";
      });

  m.def(
      "estimate_relative_motion",
      [](const py::array& prev, const py::array& cur, const CameraIntrinsics& camera, const EgoMotionOptions& opt) {
        const auto a = points_from_numpy(prev, "prev"), b = points_from_numpy(cur, "cur");
        py::gil_scoped_release release;
        return estimate_relative_motion(a, b, camera, opt);
      },
      py::arg("prev"), py::arg("cur"), py::arg("camera"), py::arg("options") = EgoMotionOptions(),
      "Robust relative pose (five-point + degeneracy tests) from (N, 2) pixel correspondences.");

  py::class_<VisualOdometry>(m, "VisualOdometry", "Monocular visual odometry: KLT tracks + five-point pose.")
      .def(py::init<const CameraIntrinsics&, const EgoMotionOptions&>(), py::arg("camera"),
           py::arg("options") = EgoMotionOptions())
      .def(
          "process",
          [](VisualOdometry& vo, const py::array& image) {
            const cv::Mat img = python::image_from_numpy(image);
            py::gil_scoped_release release;
            return vo.process(img);
          },
          py::arg("image"), "Next frame; bad frames are reported by status.")
      .def(
          "run",
          [](VisualOdometry& vo, const Sequence& seq, std::size_t first, std::size_t count, py::object progress) {
            const auto cb = python::progress_callback<std::size_t, std::size_t>(progress);
            py::gil_scoped_release release;
            return vo.run(seq, first, count, cb);
          },
          py::arg("sequence"), py::arg("first") = 0, py::arg("count") = 0, py::arg("progress") = py::none(),
          "Whole sequence: odometry, metric scale (poses/speed), curvature, anomaly flags, keyframes. "
          "progress(done, total) after every frame; Ctrl-C stops it there (KeyboardInterrupt).")
      .def_property_readonly("frames", &VisualOdometry::frames)
      .def_property_readonly("tracker", py::overload_cast<>(&VisualOdometry::tracker, py::const_),
                             py::return_value_policy::reference_internal)
      .def_property_readonly("camera", &VisualOdometry::camera)
      .def_property_readonly("options", &VisualOdometry::options)
      .def("reset", &VisualOdometry::reset);

  m.def("chain_poses", &chain_poses, py::arg("frames"), py::arg("origin") = Pose(),
        "Camera-to-world poses from chained relative motions.");
  m.def("relative_motions", &relative_motions, py::arg("poses"),
        "Relative motions of consecutive poses (the GT counterpart of OdometryFrame.R, t).");
  m.def("step_lengths", &step_lengths, py::arg("poses"));
  m.def(
      "apply_scale",
      [](std::vector<OdometryFrame> frames, const std::vector<double>& steps) {
        apply_scale(frames, steps);
        return frames;
      },
      py::arg("frames"), py::arg("step_lengths"), "Returns the frames with translations rescaled to the steps.");
  m.def(
      "curvature",
      [](const py::object& path, int window) {
        if (py::isinstance<py::array>(path)) return curvature(centers_from_numpy(path), window);
        return curvature(path.cast<std::vector<Pose>>(), window);
      },
      py::arg("path"), py::arg("window") = 10,
      "Curvature (degrees) per viewpoint of a list of Poses or an (N, 3) array of camera centres.");

  py::class_<AnomalyEgoMotionResult>(m, "AnomalyEgoMotionResult")
      .def_readonly("curvature_deg", &AnomalyEgoMotionResult::curvature_deg)
      .def_readonly("anomaly", &AnomalyEgoMotionResult::anomaly)
      .def("flagged", &AnomalyEgoMotionResult::flagged)
      .def("flagged_share", &AnomalyEgoMotionResult::flagged_share);

  py::class_<AnomalyEgoMotionFilter>(m, "AnomalyEgoMotionFilter", "Anomaly ego-motion flags: curvature > Tc.")
      .def(py::init<const EgoMotionOptions&>(), py::arg("options") = EgoMotionOptions())
      .def("evaluate", &AnomalyEgoMotionFilter::evaluate, py::arg("poses"))
      .def(
          "apply",
          [](const AnomalyEgoMotionFilter& f, std::vector<OdometryFrame> frames) {
            const auto r = f.apply(frames);
            return py::make_tuple(frames, r);
          },
          py::arg("frames"), "Returns (frames with curvature_deg/anomaly filled, result).")
      .def_property_readonly("window", &AnomalyEgoMotionFilter::window)
      .def_property_readonly("threshold_deg", &AnomalyEgoMotionFilter::threshold_deg);

  py::class_<KeyframeSelector>(m, "KeyframeSelector", "Every-N or track-survival keyframes, online.")
      .def(py::init<const EgoMotionOptions&>(), py::arg("options") = EgoMotionOptions())
      .def("add_frame", &KeyframeSelector::add_frame, py::arg("frame"), py::arg("visible_track_ids"),
           py::arg("relative_rotation") = Eigen::Matrix3d::Identity())
      .def("select", &KeyframeSelector::select, py::arg("tracks"), py::arg("n_frames"),
           py::arg("frames") = std::vector<OdometryFrame>())
      .def_property_readonly("keyframes", &KeyframeSelector::keyframes)
      .def("reset", &KeyframeSelector::reset);

  m.def("save_odometry", &save_odometry, py::arg("writer"), py::arg("frames"),
        "Adds the section 'egomotion.odometry' to a MapFileWriter.");
  m.def("load_odometry", &load_odometry, py::arg("reader"));
}
