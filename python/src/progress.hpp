// Progress callbacks handed to long C++ calls: they call the user's Python callable (if any)
// under the GIL and turn a pending Ctrl-C (SIGINT, or _thread.interrupt_main()) into an
// exception, so the C++ work stops at its next progress report.
#pragma once

#include <functional>
#include <memory>
#include <string>

#include <pybind11/pybind11.h>

namespace changedet::python {

namespace py = pybind11;

/// A std::function<void(Args...)> that calls `progress` (None: nothing) and then checks for
/// signals. Python raises KeyboardInterrupt (or whatever the callable or a signal handler
/// raised) as py::error_already_set; the C++ loops stop at the first exception and rethrow
/// it from the calling thread. Signals are only seen by reports made on the main thread
/// (Python handles signals there only); the C++ loops report after every frame or task, and
/// the calling thread takes part in their parallel loops.
///
/// The callable is held through a shared_ptr so that copies of the std::function made
/// without the GIL never touch a Python reference count; create and destroy the returned
/// function with the GIL held.
template <class... Args>
std::function<void(Args...)> progress_callback(const py::object& progress) {
  auto callable = std::make_shared<py::object>(progress);
  return [callable](Args... args) {
    py::gil_scoped_acquire gil;
    if (!callable->is_none()) (*callable)(args...);
    if (PyErr_CheckSignals() != 0) throw py::error_already_set();
  };
}

}  // namespace changedet::python
