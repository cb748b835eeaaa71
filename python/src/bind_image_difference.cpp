// Python bindings of the image_difference component: a static camera's background model
// (kept in maps of one static viewpoint) and its change blobs.
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "changedet/image_difference.hpp"
#include "numpy_cv.hpp"
#include "registry.hpp"

namespace py = pybind11;
using namespace changedet;
using namespace changedet::python;

CHANGEDET_PYTHON_BINDINGS(10, image_difference) {
  using imgdiff::BackgroundModel;
  using imgdiff::BackgroundModelOptions;
  py::class_<BackgroundModelOptions>(m, "BackgroundModelOptions",
                                     "A static camera's background model: when it is made, how it scores.")
      .def(py::init<>())
      .def_readwrite("enabled", &BackgroundModelOptions::enabled, "build_map makes one for a static viewpoint; detect uses it")
      .def_readwrite("frames", &BackgroundModelOptions::frames, "map frames it is made from, evenly spaced")
      .def_readwrite("max_typical_difference", &BackgroundModelOptions::max_typical_difference,
                     "one static viewpoint: typical |frame - median| at most this, grey levels")
      .def_readwrite("max_side", &BackgroundModelOptions::max_side, "stored at most this many pixels on its longer side")
      .def_readwrite("noise_floor", &BackgroundModelOptions::noise_floor, "grey levels added to each pixel's spread")
      .def_readwrite("sigma", &BackgroundModelOptions::sigma, "smoothing of the evidence, map pixels")
      .def_readwrite("blob_threshold", &BackgroundModelOptions::blob_threshold, "regions: evidence at least this")
      .def_readwrite("blob_min_area", &BackgroundModelOptions::blob_min_area, "regions: at least this many pixels")
      .def_readwrite("weight", &BackgroundModelOptions::weight, "bits of score per unit of evidence")
      .def_readwrite("shadow_min_ratio", &BackgroundModelOptions::shadow_min_ratio)
      .def_readwrite("shadow_max_ratio", &BackgroundModelOptions::shadow_max_ratio)
      .def_readwrite("shadow_correlation", &BackgroundModelOptions::shadow_correlation)
      .def_readwrite("shadow_weight", &BackgroundModelOptions::shadow_weight,
                     "share of the evidence a cast shadow keeps (1 = no shadow rule)")
      .def("check", &BackgroundModelOptions::check);

  using imgdiff::RegisteredEvidenceOptions;
  py::class_<RegisteredEvidenceOptions>(m, "RegisteredEvidenceOptions",
                                        "A moving camera's image evidence: reference images registered onto the query.")
      .def(py::init<>())
      .def_readwrite("enabled", &RegisteredEvidenceOptions::enabled, "detect uses it when the reference images can be read")
      .def_readwrite("references", &RegisteredEvidenceOptions::references, "at most this many references, best first")
      .def_readwrite("working_width", &RegisteredEvidenceOptions::working_width,
                     "flow and differences at this width, pixels (the query's own when narrower)")
      .def_readwrite("flow", &RegisteredEvidenceOptions::flow,
                     "DIS optical flow preset registering each reference: 'ultrafast', 'fast' or 'medium'")
      .def_readwrite("normalise_sigma", &RegisteredEvidenceOptions::normalise_sigma, "local normalisation window, working pixels")
      .def_readwrite("contrast_floor", &RegisteredEvidenceOptions::contrast_floor, "grey levels added to the local contrast")
      .def_readwrite("sigma", &RegisteredEvidenceOptions::sigma, "smoothing of the difference, working pixels")
      .def_readwrite("blob_threshold", &RegisteredEvidenceOptions::blob_threshold, "regions: evidence at least this")
      .def_readwrite("blob_min_area", &RegisteredEvidenceOptions::blob_min_area, "regions: at least this many pixels")
      .def_readwrite("peak_extent_threshold", &RegisteredEvidenceOptions::peak_extent_threshold,
                     "detect's point at each blob's peak: its scale from the area of evidence >= this around the blob")
      .def_readwrite("weight", &RegisteredEvidenceOptions::weight, "bits of score per unit of evidence")
      .def_readwrite("max_evidence", &RegisteredEvidenceOptions::max_evidence, "evidence clipped to [0, this] in a score")
      .def_readwrite("max_residual", &RegisteredEvidenceOptions::max_residual,
                     "detect uses the evidence only when the registration residual is at most this")
      .def("check", &RegisteredEvidenceOptions::check);
  m.def(
      "registered_evidence",
      [](const py::array& query, const std::vector<py::array>& references, const RegisteredEvidenceOptions& options) {
        const cv::Mat q = image_from_numpy(query, "registered_evidence: query");
        std::vector<cv::Mat> refs;
        for (const auto& r : references) refs.push_back(image_from_numpy(r, "registered_evidence: reference"));
        cv::Mat z;
        double residual = 0;
        {
          py::gil_scoped_release release;
          z = imgdiff::registered_evidence(q, refs, options, &residual);
        }
        return py::make_tuple(mat_to_numpy(z), residual);
      },
      py::arg("query"), py::arg("references"), py::arg("options") = RegisteredEvidenceOptions{},
      "(evidence, residual): float32 (H, W) change evidence of a query against reference images of its place "
      "(robust z; moving camera) and the registration residual (median normalised difference)");

  py::class_<BackgroundModel, std::shared_ptr<BackgroundModel>>(
      m, "BackgroundModel", "Per-pixel median and spread of a static camera's map frames.")
      .def_static(
          "create",
          [](const std::vector<py::array>& frames, const BackgroundModelOptions& options) -> py::object {
            std::vector<cv::Mat> mats;
            for (const auto& f : frames) mats.push_back(image_from_numpy(f, "BackgroundModel.create: frame"));
            auto model = BackgroundModel::Create(mats, options);
            if (!model) return py::none();
            return py::cast(std::make_shared<BackgroundModel>(std::move(*model)));
          },
          py::arg("frames"), py::arg("options") = BackgroundModelOptions{},
          "A model from uint8 frames of one size, or None when they are not one static viewpoint.")
      .def_property_readonly("image_size",
                             [](const BackgroundModel& b) { return py::make_tuple(b.image_size().width, b.image_size().height); },
                             "(width, height) of the frames it was made from")
      .def_property_readonly("frames", &BackgroundModel::frames)
      .def_property_readonly("median", [](const BackgroundModel& b) { return mat_to_numpy(b.median()); },
                             "uint8 (H, W), at most max_side on its longer side")
      .def_property_readonly("spread", [](const BackgroundModel& b) { return mat_to_numpy(b.spread()); },
                             "float32 (H, W): 1.4826 x the per-pixel median absolute deviation, grey levels")
      .def(
          "evidence",
          [](const BackgroundModel& b, const py::array& image, const BackgroundModelOptions& options) {
            return mat_to_numpy(b.evidence(image_from_numpy(image, "BackgroundModel.evidence: image"), options));
          },
          py::arg("image"), py::arg("options") = BackgroundModelOptions{},
          "float32 (H, W) change evidence of an image (its own size): |q - median - offset| / (spread + floor)")
      .def("__repr__", [](const BackgroundModel& b) {
        return "<BackgroundModel " + std::to_string(b.image_size().width) + "x" + std::to_string(b.image_size().height) +
               " from " + std::to_string(b.frames()) + " frames, stored " + std::to_string(b.median().cols) + "x" +
               std::to_string(b.median().rows) + ">";
      });
}
