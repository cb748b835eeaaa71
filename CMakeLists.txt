cmake_minimum_required(VERSION 3.22)
project(changedet VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
# -O2 for releases (CMake's default is -O3).
set(CMAKE_CXX_FLAGS_RELEASE "-O2 -DNDEBUG")
set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O2 -g -DNDEBUG")

option(CHANGEDET_BUILD_PYTHON "Build the pybind11 module" ON)
option(CHANGEDET_BUILD_TESTS "Build the tests" ON)
option(CHANGEDET_NATIVE "Tune for this machine (-march=native)" OFF)
set(CHANGEDET_SANITIZE "" CACHE STRING "Sanitizers, e.g. address,undefined or thread")
# libFuzzer targets of tests/fuzz (docs/reliability_fuzzing.md): needs clang; every target of
# the tree is then built with coverage instrumentation, ASan and UBSan.
option(CHANGEDET_BUILD_FUZZERS "Build the libFuzzer targets (clang)" OFF)

# Debian's interpreter (the one with numpy, rosbag, sqlite3): the Python package, and the C++
# tests that write fixtures with tests/python/*_writer.py in every tree (also without Python).
if(NOT PYTHON_EXECUTABLE AND EXISTS /usr/bin/python3)
  set(PYTHON_EXECUTABLE /usr/bin/python3 CACHE FILEPATH "Python interpreter")
endif()

list(APPEND CMAKE_MODULE_PATH ${PROJECT_SOURCE_DIR}/cmake)
include(GNUInstallDirs)
include(ChangedetHelpers)

find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs videoio features2d calib3d video flann dnn)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(flann CONFIG REQUIRED)
find_package(Threads REQUIRED)
# ROS 1 bags as a Sequence kind (docs/bags.md): Debian's librosbag-storage-dev.
find_package(RosbagStorage REQUIRED)
# ROS 2 bags (docs/bags.md): MCAP chunks through Debian's libzstd-dev and liblz4-dev, rosbag2's
# .db3 files through libsqlite3-dev.
find_package(PkgConfig REQUIRED)
pkg_check_modules(ZSTD REQUIRED IMPORTED_TARGET libzstd)
pkg_check_modules(LZ4 REQUIRED IMPORTED_TARGET liblz4)
find_package(SQLite3 REQUIRED)

add_compile_options(-Wall -Wextra)
if(CHANGEDET_NATIVE)
  add_compile_options(-march=native)
else()
  # popcnt is in every x86-64 CPU of the last 15 years; the Hamming search relies on it.
  if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
    add_compile_options(-mpopcnt)
  endif()
endif()
if(CHANGEDET_SANITIZE)
  add_compile_options(-fsanitize=${CHANGEDET_SANITIZE} -fno-omit-frame-pointer -fno-sanitize-recover=all)
  # GCC 12's instrumented code makes -Wmaybe-uninitialized fire inside libstdc++'s <regex>
  # (Catch2's main, the sequence readers): false positives about code that is not ours, 14-28
  # lines per CI run. The Release build keeps the warning.
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    add_compile_options(-Wno-maybe-uninitialized)
  endif()
  add_link_options(-fsanitize=${CHANGEDET_SANITIZE})
endif()
if(CHANGEDET_BUILD_FUZZERS)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "CHANGEDET_BUILD_FUZZERS needs clang (-DCMAKE_CXX_COMPILER=clang++), "
                        "this tree uses ${CMAKE_CXX_COMPILER_ID}")
  endif()
  if(CHANGEDET_SANITIZE)
    message(FATAL_ERROR "CHANGEDET_BUILD_FUZZERS sets its own sanitizers; leave CHANGEDET_SANITIZE empty")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=address,undefined)
endif()

set(CHANGEDET_SHARED_DATA_DIR "${PROJECT_SOURCE_DIR}/../shared/data" CACHE PATH "Real test data (skipped when absent)")
set(CHANGEDET_OPENCV_DATA_DIR "/usr/share/doc/opencv-doc/examples/data" CACHE PATH "opencv-doc test images")
set(CHANGEDET_ONNX_DATA_DIR "/usr/share/libonnx-testdata/data" CACHE PATH "libonnx-testdata models")

configure_file(cmake/version.hpp.in ${PROJECT_BINARY_DIR}/include/changedet/version.hpp @ONLY)

if(CHANGEDET_BUILD_TESTS)
  enable_testing()
  find_package(Catch2 REQUIRED)
  include(Catch)
  add_library(changedet_catch_main OBJECT tests/cpp/catch_main.cpp)
  target_link_libraries(changedet_catch_main PUBLIC Catch2::Catch2)
endif()

# Components: every folder of src/ with a CMakeLists.txt is one (see cmake/ChangedetHelpers.cmake).
add_subdirectory(src)
add_subdirectory(examples)
if(CHANGEDET_BUILD_PYTHON)
  add_subdirectory(python)
endif()
if(CHANGEDET_BUILD_TESTS)
  add_subdirectory(tests)
endif()
# Fuzz targets: libFuzzer programs (CHANGEDET_BUILD_FUZZERS) or, in an ordinary test build,
# the same targets replaying their corpus and regression files as ctest tests.
if(CHANGEDET_BUILD_FUZZERS OR CHANGEDET_BUILD_TESTS)
  add_subdirectory(tests/fuzz)
endif()

# ---- install + exported package -------------------------------------------------------
install(DIRECTORY include/changedet DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(FILES ${PROJECT_BINARY_DIR}/include/changedet/version.hpp DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/changedet)
install(TARGETS changedet EXPORT changedetTargets
        LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
        RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR}
        INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(EXPORT changedetTargets NAMESPACE changedet:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/changedet)
include(CMakePackageConfigHelpers)
configure_package_config_file(cmake/changedetConfig.cmake.in ${PROJECT_BINARY_DIR}/changedetConfig.cmake
                              INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/changedet)
write_basic_package_version_file(${PROJECT_BINARY_DIR}/changedetConfigVersion.cmake COMPATIBILITY SameMinorVersion)
install(FILES ${PROJECT_BINARY_DIR}/changedetConfig.cmake ${PROJECT_BINARY_DIR}/changedetConfigVersion.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/changedet)
