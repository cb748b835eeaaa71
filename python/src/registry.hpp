// Each bind_*.cpp registers one component's bindings; module.cpp calls them in order
// (core types first, the facade last) inside PYBIND11_MODULE.
#pragma once

#include <pybind11/pybind11.h>

namespace changedet::python {

namespace py = pybind11;
using BindFunction = void (*)(py::module_&);

struct RegisterBindings {
  /// order: 0 core, 10 components, 20 evaluation, 30 facade.
  RegisterBindings(int order, const char* name, BindFunction f);
};

}  // namespace changedet::python

#define CHANGEDET_PYTHON_BINDINGS(order, name)                                           \
  static void changedet_bind_##name(::changedet::python::py::module_& m);                \
  static const ::changedet::python::RegisterBindings changedet_register_##name(order, #name, \
                                                                               &changedet_bind_##name); \
  static void changedet_bind_##name(::changedet::python::py::module_& m)
