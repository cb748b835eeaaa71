# changedet_add_module(NAME SOURCES ... [DEPENDS mod ...] [PRIVATE_LIBS ...])
#   One component = one OBJECT library `changedet_<NAME>`; all of them together form the
#   shared library `changedet`. Tests link a module's objects (and the modules it DEPENDS
#   on) directly, so a component is built and tested without the others.
function(changedet_add_module NAME)
  cmake_parse_arguments(M "" "" "SOURCES;DEPENDS;PRIVATE_LIBS" ${ARGN})
  set(target changedet_${NAME})
  add_library(${target} OBJECT ${M_SOURCES})
  target_include_directories(${target} PUBLIC
    $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
    $<BUILD_INTERFACE:${PROJECT_BINARY_DIR}/include>
    $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
  target_link_libraries(${target} PUBLIC ${OpenCV_LIBS} Eigen3::Eigen Threads::Threads PRIVATE ${M_PRIVATE_LIBS})
  set_property(GLOBAL APPEND PROPERTY CHANGEDET_MODULES ${NAME})
  set_property(GLOBAL PROPERTY CHANGEDET_MODULE_${NAME}_DEPENDS ${M_DEPENDS})
  set_property(GLOBAL PROPERTY CHANGEDET_MODULE_${NAME}_LIBS ${M_PRIVATE_LIBS})
endfunction()

# Objects and private libraries of a module and, recursively, the modules it depends on.
function(changedet_module_closure OUT_OBJS OUT_LIBS)
  set(objs)
  set(libs)
  set(todo ${ARGN})
  set(seen)
  while(todo)
    list(POP_FRONT todo m)
    if(m IN_LIST seen)
      continue()
    endif()
    list(APPEND seen ${m})
    list(APPEND objs changedet_${m})
    get_property(d GLOBAL PROPERTY CHANGEDET_MODULE_${m}_DEPENDS)
    get_property(l GLOBAL PROPERTY CHANGEDET_MODULE_${m}_LIBS)
    list(APPEND todo ${d})
    list(APPEND libs ${l})
  endwhile()
  set(${OUT_OBJS} ${objs} PARENT_SCOPE)
  set(${OUT_LIBS} ${libs} PARENT_SCOPE)
endfunction()

# changedet_add_test(NAME SOURCES ... MODULES mod ...)
#   A Catch2 executable `test_<NAME>` registered into ctest test by test.
function(changedet_add_test NAME)
  cmake_parse_arguments(T "" "" "SOURCES;MODULES;LIBS" ${ARGN})
  if(NOT CHANGEDET_BUILD_TESTS)
    return()
  endif()
  changedet_module_closure(objs libs ${T_MODULES})
  set(target test_${NAME})
  add_executable(${target} ${T_SOURCES})
  # Linking an OBJECT library directly links its object files (CMake >= 3.12).
  target_link_libraries(${target} PRIVATE ${objs} changedet_catch_main ${libs} ${T_LIBS})
  target_compile_definitions(${target} PRIVATE
    CHANGEDET_SHARED_DATA_DIR="${CHANGEDET_SHARED_DATA_DIR}"
    CHANGEDET_OPENCV_DATA_DIR="${CHANGEDET_OPENCV_DATA_DIR}"
    CHANGEDET_ONNX_DATA_DIR="${CHANGEDET_ONNX_DATA_DIR}"
    CHANGEDET_TEST_TMP_DIR="${PROJECT_BINARY_DIR}/test_tmp"
    CHANGEDET_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    CHANGEDET_PYTHON="${PYTHON_EXECUTABLE}")
  target_include_directories(${target} PRIVATE ${PROJECT_SOURCE_DIR}/tests/cpp)
  catch_discover_tests(${target} TEST_PREFIX "${NAME}: " PROPERTIES LABELS cpp)
endfunction()
