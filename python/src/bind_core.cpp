// Python bindings of the core types, sequence readers and the map container.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "changedet/core.hpp"
#include "numpy_cv.hpp"
#include "registry.hpp"

namespace py = pybind11;
using namespace changedet;

namespace {
// Lets Python classes implement the motion prior interface the scorer asks of.
class PyMotionAnomalyTest : public MotionAnomalyTest {
 public:
  bool is_anomalous(float xq, float yq, float xr, float yr, int image_width) const override {
    PYBIND11_OVERRIDE_PURE(bool, MotionAnomalyTest, is_anomalous, xq, yq, xr, yr, image_width);
  }
};
}  // namespace

CHANGEDET_PYTHON_BINDINGS(0, core) {
  py::register_exception<IoError>(m, "IoError", PyExc_RuntimeError);
  m.def("version", &version, "The library version string (same as __version__).");

  py::class_<CameraIntrinsics>(m, "CameraIntrinsics", "Pinhole intrinsics in pixels.")
      .def(py::init<>())
      .def(py::init<double, double, double, double, int, int>(), py::arg("fx"), py::arg("fy"), py::arg("cx"),
           py::arg("cy"), py::arg("width") = 0, py::arg("height") = 0)
      .def_readwrite("fx", &CameraIntrinsics::fx)
      .def_readwrite("fy", &CameraIntrinsics::fy)
      .def_readwrite("cx", &CameraIntrinsics::cx)
      .def_readwrite("cy", &CameraIntrinsics::cy)
      .def_readwrite("width", &CameraIntrinsics::width)
      .def_readwrite("height", &CameraIntrinsics::height)
      .def("K", &CameraIntrinsics::K, "3x3 calibration matrix.")
      .def("scaled", &CameraIntrinsics::scaled, py::arg("sx"), py::arg("sy"))
      .def("project", &CameraIntrinsics::project, py::arg("p_cam"))
      .def("check", &CameraIntrinsics::check)
      .def("__repr__", [](const CameraIntrinsics& k) {
        return "CameraIntrinsics(fx=" + std::to_string(k.fx) + ", fy=" + std::to_string(k.fy) +
               ", cx=" + std::to_string(k.cx) + ", cy=" + std::to_string(k.cy) + ")";
      });

  py::class_<Pose>(m, "Pose", "Rigid transform [R|t]; camera poses map camera to world (KITTI convention).")
      .def(py::init<>())
      .def(py::init<const Eigen::Matrix3d&, const Eigen::Vector3d&>(), py::arg("R"), py::arg("t"))
      .def_readwrite("R", &Pose::R)
      .def_readwrite("t", &Pose::t)
      .def_static("from_row_major", &Pose::from_row_major, py::arg("values"))
      .def("to_row_major", &Pose::to_row_major)
      .def("matrix3x4", &Pose::matrix3x4)
      .def("inverse", &Pose::inverse)
      .def("center", &Pose::center)
      .def("rotation_deg", &Pose::rotation_deg)
      .def("__mul__", [](const Pose& a, const Pose& b) { return a * b; })
      .def("transform", [](const Pose& a, const Eigen::Vector3d& p) { return Eigen::Vector3d(a * p); });

  py::class_<Frame>(m, "Frame")
      .def(py::init<>())
      .def_readwrite("index", &Frame::index)
      .def_readwrite("timestamp", &Frame::timestamp)
      .def_readwrite("image_path", &Frame::image_path)
      .def_readwrite("pose", &Frame::pose);

  py::class_<Keypoint>(m, "Keypoint")
      .def(py::init<>())
      .def_readwrite("x", &Keypoint::x)
      .def_readwrite("y", &Keypoint::y)
      .def_readwrite("scale", &Keypoint::scale)
      .def_readwrite("angle", &Keypoint::angle)
      .def_readwrite("response", &Keypoint::response);

  py::class_<Box>(m, "Box", "Axis-aligned box [x0, x1) x [y0, y1) in pixels.")
      .def(py::init<>())
      .def(py::init<double, double, double, double>(), py::arg("x0"), py::arg("y0"), py::arg("x1"), py::arg("y1"))
      .def_readwrite("x0", &Box::x0)
      .def_readwrite("y0", &Box::y0)
      .def_readwrite("x1", &Box::x1)
      .def_readwrite("y1", &Box::y1)
      .def("area", &Box::area)
      .def("contains", &Box::contains, py::arg("x"), py::arg("y"))
      .def("iou", &Box::iou, py::arg("other"))
      .def("__repr__", [](const Box& b) {
        return "Box(" + std::to_string(b.x0) + ", " + std::to_string(b.y0) + ", " + std::to_string(b.x1) + ", " +
               std::to_string(b.y1) + ")";
      });

  py::class_<Track>(m, "Track", "A feature track; points[k] is its position in frame start_frame + k.")
      .def(py::init<>())
      .def_readwrite("id", &Track::id)
      .def_readwrite("start_frame", &Track::start_frame)
      .def_property(
          "points",
          [](const Track& t) {
            py::array_t<float> a({static_cast<py::ssize_t>(t.points.size()), py::ssize_t(2)});
            auto r = a.mutable_unchecked<2>();
            for (std::size_t i = 0; i < t.points.size(); ++i) {
              r(i, 0) = t.points[i].x;
              r(i, 1) = t.points[i].y;
            }
            return a;
          },
          [](Track& t, const py::array& a) {
            const cv::Mat m = python::matrix_from_numpy(a, CV_32F, "Track.points");
            if (!m.empty() && m.cols != 2) throw py::value_error("Track.points: expected shape (N, 2)");
            t.points.clear();
            for (int i = 0; i < m.rows; ++i) t.points.emplace_back(m.at<float>(i, 0), m.at<float>(i, 1));
          })
      .def("length", &Track::length)
      .def("end_frame", &Track::end_frame);

  py::class_<Sequence, std::shared_ptr<Sequence>>(m, "Sequence",
                                                  "An image sequence (folder, KITTI, Malaga, ROS bag or video); images load lazily.")
      .def_static(
          "open",
          [](const std::string& p, const std::string& topic, const std::string& pose_topic,
             const std::string& camera_info_topic) {
            SequenceOptions o;
            o.topic = topic;
            o.pose_topic = pose_topic;
            o.camera_info_topic = camera_info_topic;
            py::gil_scoped_release release;  // a bag is indexed on open
            return std::shared_ptr<Sequence>(Sequence::Open(p, o));
          },
          py::arg("path"), py::kw_only(), py::arg("topic") = "", py::arg("pose_topic") = "",
          py::arg("camera_info_topic") = "",
          "Opens a sequence folder, KITTI or Malaga folder, video, or ROS 1 bag. For a bag: `topic` is the image "
          "topic (default: its only one), `pose_topic` the nav_msgs/Odometry or geometry_msgs/PoseStamped topic "
          "(default: its only one; 'none': no poses), `camera_info_topic` the CameraInfo topic (default: "
          "<camera namespace>/camera_info). Topics for a source that is not a bag: ValueError.")
      .def_property_readonly("kind", &Sequence::kind)
      .def_property_readonly("path", &Sequence::path)
      .def("__len__", &Sequence::size)
      .def("frame", &Sequence::frame, py::arg("i"), py::return_value_policy::copy)
      .def("intrinsics", &Sequence::intrinsics)
      .def("has_poses", &Sequence::has_poses)
      .def("path_length", &Sequence::path_length)
      .def(
          "load_image",
          [](const Sequence& s, std::size_t i, bool gray) {
            cv::Mat img;
            {
              py::gil_scoped_release release;
              img = s.load_image(i, gray ? 0 : 1);
            }
            return python::mat_to_numpy(img);
          },
          py::arg("i"), py::arg("gray") = false, "Frame i's image as a uint8 numpy array (BGR or gray).");

  py::enum_<UnreadableFrames>(m, "UnreadableFrames",
                              "What a map build does with a frame whose image cannot be read.")
      .value("FAIL", UnreadableFrames::Fail, "stop with an IoError naming the file (default)")
      .value("SKIP", UnreadableFrames::Skip, "leave it out; MapBuildStats.skipped_frames lists it");

  py::class_<SkippedFrame>(m, "SkippedFrame", "A frame left out of a map build (unreadable image).")
      .def_readonly("index", &SkippedFrame::index, "index in the sequence")
      .def_readonly("path", &SkippedFrame::path)
      .def_readonly("error", &SkippedFrame::error)
      .def("__repr__", [](const SkippedFrame& f) {
        return "SkippedFrame(index=" + std::to_string(f.index) + ", path='" + f.path + "')";
      });

  py::class_<MapFileWriter>(m, "MapFileWriter", "Collects named sections and writes them atomically as one map file.")
      .def(py::init<>())
      .def("add_section",
           [](MapFileWriter& w, const std::string& name, const py::bytes& b) {
             const std::string s = b;
             w.add_section(name, std::vector<std::uint8_t>(s.begin(), s.end()));
           })
      .def("section_names", &MapFileWriter::section_names)
      .def("write", &MapFileWriter::write, py::arg("path"), py::call_guard<py::gil_scoped_release>());

  py::class_<MapFileReader>(m, "MapFileReader", "Reads a map file; checks each section's CRC on first access.")
      .def(py::init<const std::string&>(), py::arg("path"))
      .def_property_readonly("path", &MapFileReader::path)
      .def_property_readonly("format_version", &MapFileReader::format_version)
      .def("sections",
           [](const MapFileReader& r) {
             py::list out;
             for (const auto& s : r.sections()) out.append(py::make_tuple(s.name, s.size));
             return out;
           })
      .def("has_section", &MapFileReader::has_section)
      .def("read",
           [](const MapFileReader& r, const std::string& name) {
             const auto v = r.view(name);
             return py::bytes(reinterpret_cast<const char*>(v.data), v.size);
           })
      .def("verify_all", &MapFileReader::verify_all);

  py::class_<MotionAnomalyTest, PyMotionAnomalyTest, std::shared_ptr<MotionAnomalyTest>>(
      m, "MotionAnomalyTest",
      "Interface of a motion prior: subclass it in Python and implement "
      "is_anomalous(xq, yq, xr, yr, image_width) -> bool.")
      .def(py::init<>())
      .def("is_anomalous", &MotionAnomalyTest::is_anomalous, py::arg("xq"), py::arg("yq"), py::arg("xr"), py::arg("yr"),
           py::arg("image_width"));

  m.def("read_poses_file", &read_poses_file, py::arg("path"));
  m.def("write_poses_file", &write_poses_file, py::arg("path"), py::arg("poses"));
}
