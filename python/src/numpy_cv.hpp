// numpy <-> cv::Mat conversions with strict checks: wrong dtypes and shapes raise
// ValueError; non-contiguous arrays are copied (documented behaviour), never misread.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <opencv2/core.hpp>
#include <string>

namespace changedet::python {

namespace py = pybind11;

/// uint8 image, H x W (gray) or H x W x 3 (BGR) or H x W x 4; a copy.
cv::Mat image_from_numpy(const py::array& a, const char* what = "image");
/// 2-D array of the given cv depth (CV_32F, CV_8U, CV_64F); a copy.
cv::Mat matrix_from_numpy(const py::array& a, int cv_depth, const char* what);
/// Any 2-D (1-channel) or 3-D (multi-channel) cv::Mat to a numpy array (copy).
py::array mat_to_numpy(const cv::Mat& m);

}  // namespace changedet::python
