# The Python package `changedet`: a pybind11 extension `_changedet` (one bind_*.cpp per
# component, registered at static-init time) plus the pure-Python files of changedet/.
find_package(pybind11 CONFIG REQUIRED)

file(GLOB bind_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
# NO_EXTRAS: no LTO (it doubles the link time on 2 cores for no measurable gain here).
pybind11_add_module(_changedet NO_EXTRAS ${bind_sources})
target_link_libraries(_changedet PRIVATE changedet)
target_include_directories(_changedet PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
set(pkg_dir ${PROJECT_BINARY_DIR}/python/changedet)
set_target_properties(_changedet PROPERTIES
  LIBRARY_OUTPUT_DIRECTORY ${pkg_dir}
  # ../../..: the lib/ of an install prefix; $ORIGIN: libchangedet beside it (pip install ., setup.py).
  INSTALL_RPATH "$ORIGIN/../../..;$ORIGIN")

# Pure-Python files are copied next to the extension at build time.
file(GLOB py_files CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/changedet/*.py ${CMAKE_CURRENT_SOURCE_DIR}/changedet/*.pyi
     ${CMAKE_CURRENT_SOURCE_DIR}/changedet/py.typed)
set(copied)
foreach(f ${py_files})
  get_filename_component(n ${f} NAME)
  add_custom_command(OUTPUT ${pkg_dir}/${n} COMMAND ${CMAKE_COMMAND} -E copy ${f} ${pkg_dir}/${n} DEPENDS ${f})
  list(APPEND copied ${pkg_dir}/${n})
endforeach()
add_custom_target(changedet_python_files ALL DEPENDS ${copied})
add_dependencies(_changedet changedet_python_files)

set(CHANGEDET_PYTHON_INSTALL_DIR lib/python3/dist-packages CACHE STRING "Where the Python package is installed, below the prefix")
install(TARGETS _changedet LIBRARY DESTINATION ${CHANGEDET_PYTHON_INSTALL_DIR}/changedet COMPONENT python)
install(FILES ${py_files} DESTINATION ${CHANGEDET_PYTHON_INSTALL_DIR}/changedet COMPONENT python)

# A .pyi stub for IDEs, generated from the compiled module's signatures.
add_custom_command(TARGET _changedet POST_BUILD
  COMMAND ${PYTHON_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/tools/gen_stubs.py ${PROJECT_BINARY_DIR}/python ${pkg_dir}/_changedet.pyi
  COMMENT "Generating the _changedet.pyi stub" VERBATIM)
install(FILES ${pkg_dir}/_changedet.pyi DESTINATION ${CHANGEDET_PYTHON_INSTALL_DIR}/changedet COMPONENT python)
