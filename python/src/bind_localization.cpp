// Python bindings of the localization component: MapPositionFilter over a map's frames.
#include <pybind11/functional.h>
#include <pybind11/stl.h>

#include "changedet/localization.hpp"
#include "registry.hpp"

namespace py = pybind11;
using namespace changedet;

CHANGEDET_PYTHON_BINDINGS(10, localization) {
  py::class_<MapPositionFilterOptions>(m, "MapPositionFilterOptions",
                                       "The filter over the map position: observation, motion, kidnap, lost.")
      .def(py::init<>())
      .def_readwrite("observation_temperature", &MapPositionFilterOptions::observation_temperature,
                     "log-likelihood -(d - d_best) / (temperature * (median d - d_best)) per observed frame")
      .def_readwrite("motion_noise", &MapPositionFilterOptions::motion_noise, "sigma = motion_noise * |advance| + floor")
      .def_readwrite("motion_noise_floor", &MapPositionFilterOptions::motion_noise_floor, "map units")
      .def_readwrite("kidnap_probability", &MapPositionFilterOptions::kidnap_probability,
                     "share of the mass spread uniformly at every step")
      .def_readwrite("confidence_radius", &MapPositionFilterOptions::confidence_radius,
                     "confidence = posterior mass within this many map units of the best frame")
      .def_readwrite("lost_confidence", &MapPositionFilterOptions::lost_confidence, "lost below this confidence")
      .def_readwrite("output_top", &MapPositionFilterOptions::output_top, "frames listed per estimate")
      .def("check", &MapPositionFilterOptions::check);

  py::class_<FrameWeight>(m, "FrameWeight", "A map frame and its posterior weight.")
      .def_readonly("frame", &FrameWeight::frame)
      .def_readonly("weight", &FrameWeight::weight)
      .def("__repr__", [](const FrameWeight& w) {
        return "FrameWeight(frame=" + std::to_string(w.frame) + ", weight=" + py::repr(py::float_(w.weight)).cast<std::string>() + ")";
      });

  py::class_<MapPositionEstimate>(m, "MapPositionEstimate")
      .def_readonly("top", &MapPositionEstimate::top, "highest posterior first")
      .def_readonly("best_frame", &MapPositionEstimate::best_frame)
      .def_readonly("position", &MapPositionEstimate::position, "arc length near the best frame")
      .def_readonly("confidence", &MapPositionEstimate::confidence)
      .def_readonly("lost", &MapPositionEstimate::lost)
      .def_readonly("entropy", &MapPositionEstimate::entropy, "normalised to [0, 1]");

  py::class_<MapPositionFilter>(m, "MapPositionFilter",
                                "A discrete Bayes filter over the frames of a map, positioned by arc length.")
      .def(py::init<std::vector<double>, MapPositionFilterOptions>(), py::arg("positions"),
           py::arg("options") = MapPositionFilterOptions{})
      .def("reset", &MapPositionFilter::reset, "back to uniform")
      .def("predict", &MapPositionFilter::predict, py::arg("advance"), py::arg("sigma") = py::none(),
           "motion update by `advance` map units")
      .def("update", &MapPositionFilter::update, py::arg("distances"), py::arg("allowed") = nullptr,
           "observation update from [(frame, NBNN distance), ...]")
      .def("estimate", &MapPositionFilter::estimate)
      .def_property_readonly("posterior", &MapPositionFilter::posterior)
      .def_property_readonly("positions", &MapPositionFilter::positions)
      .def_property_readonly("steps", &MapPositionFilter::steps)
      .def("__len__", &MapPositionFilter::size)
      .def_static("arc_length", &MapPositionFilter::arc_length, py::arg("camera_to_world"),
                  "cumulative distance of a path's camera centres (0 first)");
}
