#include <algorithm>
#include <string>
#include <tuple>
#include <vector>

#include "changedet/core.hpp"
#include "numpy_cv.hpp"
#include "registry.hpp"

namespace changedet::python {

namespace {
std::vector<std::tuple<int, std::string, BindFunction>>& registry() {
  static std::vector<std::tuple<int, std::string, BindFunction>> r;
  return r;
}
}  // namespace

RegisterBindings::RegisterBindings(int order, const char* name, BindFunction f) {
  registry().emplace_back(order, name, f);
}

cv::Mat image_from_numpy(const py::array& a, const char* what) {
  if (!a.dtype().is(py::dtype::of<std::uint8_t>()))
    throw py::value_error(std::string(what) + ": expected a uint8 array, got dtype " +
                          py::str(a.dtype()).cast<std::string>());
  if (a.ndim() != 2 && !(a.ndim() == 3 && (a.shape(2) == 1 || a.shape(2) == 3 || a.shape(2) == 4)))
    throw py::value_error(std::string(what) + ": expected shape (H, W) or (H, W, 1|3|4), got ndim " +
                          std::to_string(a.ndim()));
  if (a.shape(0) == 0 || a.shape(1) == 0) throw py::value_error(std::string(what) + ": empty image");
  // The size limit of every image entry point (changedet::check_image), checked before the
  // array is copied so that a huge frame is refused without touching its memory.
  if (a.shape(0) > kMaxImageSide || a.shape(1) > kMaxImageSide ||
      static_cast<long long>(a.shape(0)) * a.shape(1) > kMaxImagePixels)
    throw py::value_error(std::string(what) + ": image " + std::to_string(a.shape(1)) + "x" +
                          std::to_string(a.shape(0)) + " exceeds the limit of " + std::to_string(kMaxImageSide) +
                          " pixels per side and " + std::to_string(kMaxImagePixels) + " pixels in all");
  const auto c = py::array_t<std::uint8_t, py::array::c_style | py::array::forcecast>::ensure(a);
  const int ch = a.ndim() == 3 ? static_cast<int>(a.shape(2)) : 1;
  cv::Mat view(static_cast<int>(a.shape(0)), static_cast<int>(a.shape(1)), CV_8UC(ch),
               const_cast<std::uint8_t*>(c.data()));
  return view.clone();
}

cv::Mat matrix_from_numpy(const py::array& a, int depth, const char* what) {
  const bool ok = (depth == CV_32F && a.dtype().is(py::dtype::of<float>())) ||
                  (depth == CV_64F && a.dtype().is(py::dtype::of<double>())) ||
                  (depth == CV_8U && a.dtype().is(py::dtype::of<std::uint8_t>()));
  const char* want = depth == CV_32F ? "float32" : depth == CV_64F ? "float64" : "uint8";
  if (!ok)
    throw py::value_error(std::string(what) + ": expected a " + want + " array, got dtype " +
                          py::str(a.dtype()).cast<std::string>());
  if (a.ndim() != 2)
    throw py::value_error(std::string(what) + ": expected a 2-D array, got ndim " + std::to_string(a.ndim()));
  const int rows = static_cast<int>(a.shape(0)), cols = static_cast<int>(a.shape(1));
  cv::Mat out(rows, cols, depth);
  if (out.empty()) return out;
  // Copy through numpy so any strides are handled.
  py::array dst(a.dtype(), {a.shape(0), a.shape(1)}, {static_cast<py::ssize_t>(out.step[0]), static_cast<py::ssize_t>(out.elemSize())},
                out.data, py::none());
  py::module_::import("numpy").attr("copyto")(dst, a);
  return out;
}

py::array mat_to_numpy(const cv::Mat& m) {
  const cv::Mat c = m.isContinuous() ? m : m.clone();
  py::dtype dt;
  switch (c.depth()) {
    case CV_8U: dt = py::dtype::of<std::uint8_t>(); break;
    case CV_8S: dt = py::dtype::of<std::int8_t>(); break;
    case CV_16U: dt = py::dtype::of<std::uint16_t>(); break;
    case CV_16S: dt = py::dtype::of<std::int16_t>(); break;
    case CV_32S: dt = py::dtype::of<std::int32_t>(); break;
    case CV_32F: dt = py::dtype::of<float>(); break;
    case CV_64F: dt = py::dtype::of<double>(); break;
    default: throw py::value_error("unsupported matrix depth");
  }
  std::vector<py::ssize_t> shape{c.rows, c.cols};
  if (c.channels() > 1) shape.push_back(c.channels());
  py::array out(dt, shape);
  if (c.total() > 0) std::memcpy(out.mutable_data(), c.data, c.total() * c.elemSize());
  return out;
}

}  // namespace changedet::python

PYBIND11_MODULE(_changedet, m) {
  m.doc() = "changedet: change detection under global viewpoint uncertainty";
  m.attr("__version__") = changedet::version();
  auto& r = changedet::python::registry();
  std::stable_sort(r.begin(), r.end(), [](const auto& a, const auto& b) { return std::get<0>(a) < std::get<0>(b); });
  for (const auto& [order, name, f] : r) f(m);
}
