# C++ unit tests are declared by each component's CMakeLists (changedet_add_test); the
# facade (header-only) is tested here, on a small simulated loop.
changedet_add_test(facade SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/cpp/test_facade.cpp
                   MODULES core egomotion motion_prior bolcf sbow evaluation sim image_difference localization)

# Vocabulary files as their own artefact (#16): encodings, sharing, maps referencing them.
changedet_add_test(vocabulary_file SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/cpp/test_vocabulary_file.cpp
                   MODULES core egomotion motion_prior bolcf sbow evaluation sim image_difference)

# The default scorer's quality on a small simulated pair (issue #14), and detect's regions
# and other-size queries on the same map.
changedet_add_test(quality SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/cpp/test_quality.cpp
                   MODULES core egomotion motion_prior bolcf sbow evaluation sim image_difference localization)

# Bad input at every entry point, and concurrent queries on one loaded map (issue #9,
# docs/reliability.md); the concurrency test is what scripts/ci-tsan.sh runs under TSan.
changedet_add_test(bad_input SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/cpp/test_bad_input.cpp
                   MODULES core egomotion motion_prior bolcf sbow evaluation sim image_difference localization)
changedet_add_test(crash_safe_save SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/cpp/test_crash_safe_save.cpp MODULES core)
changedet_add_test(concurrency SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/cpp/test_concurrency.cpp
                   MODULES core egomotion motion_prior bolcf sbow evaluation sim image_difference localization)

# Python tests through ctest with the same interpreter the module was built for.
if(CHANGEDET_BUILD_PYTHON)
  file(GLOB py_tests ${CMAKE_CURRENT_SOURCE_DIR}/python/test_*.py)
  foreach(t ${py_tests})
    get_filename_component(name ${t} NAME_WE)
    add_test(NAME "python: ${name}"
             COMMAND ${PYTHON_EXECUTABLE} -m pytest -q -p no:cacheprovider ${t})
    set_tests_properties("python: ${name}" PROPERTIES LABELS python
      ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;CHANGEDET_BIN=$<TARGET_FILE:changedet_cli>;CHANGEDET_SHARED_DATA_DIR=${CHANGEDET_SHARED_DATA_DIR};CHANGEDET_TEST_TMP_DIR=${PROJECT_BINARY_DIR}/test_tmp;CHANGEDET_BUILD_DIR=${PROJECT_BINARY_DIR}")
  endforeach()
endif()

# The notebook-style Python example runs in CI (no windows).
if(CHANGEDET_BUILD_PYTHON)
  add_test(NAME "python: notebook example"
           COMMAND ${PYTHON_EXECUTABLE} ${PROJECT_SOURCE_DIR}/examples/python/notebook_demo.py
                   --out ${PROJECT_BINARY_DIR}/test_tmp/notebook_demo --laps 1.2)
  set_tests_properties("python: notebook example" PROPERTIES LABELS python
    ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;MPLBACKEND=Agg")
endif()

# Install the tree into a prefix, then build and run a tiny consumer project against it.
add_test(NAME "install: consumer project"
         COMMAND ${CMAKE_COMMAND}
           -DBUILD_DIR=${PROJECT_BINARY_DIR}
           -DSOURCE_DIR=${CMAKE_CURRENT_SOURCE_DIR}/install
           -DWORK_DIR=${PROJECT_BINARY_DIR}/test_tmp/install
           -DPYTHON_EXECUTABLE=${PYTHON_EXECUTABLE}
           -DCHECK_PYTHON=${CHANGEDET_BUILD_PYTHON}
           -DPYTHON_INSTALL_DIR=${CHANGEDET_PYTHON_INSTALL_DIR}
           -P ${CMAKE_CURRENT_SOURCE_DIR}/install/run_install_test.cmake)
set_tests_properties("install: consumer project" PROPERTIES LABELS install RUN_SERIAL TRUE)
