# core first: every other component depends on it. Then every folder with a CMakeLists.txt.
add_subdirectory(core)
file(GLOB children RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/*)
list(SORT children)
foreach(child ${children})
  if(NOT child STREQUAL "core" AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${child}/CMakeLists.txt)
    add_subdirectory(${child})
  endif()
endforeach()

# The one library users link: all component objects together.
get_property(modules GLOBAL PROPERTY CHANGEDET_MODULES)
changedet_module_closure(objs libs ${modules})
add_library(changedet SHARED)
add_library(changedet::changedet ALIAS changedet)
foreach(o ${objs})
  target_sources(changedet PRIVATE $<TARGET_OBJECTS:${o}>)
endforeach()
target_include_directories(changedet PUBLIC
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<BUILD_INTERFACE:${PROJECT_BINARY_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(changedet PUBLIC ${OpenCV_LIBS} Eigen3::Eigen PRIVATE Threads::Threads ${libs})
target_compile_features(changedet PUBLIC cxx_std_17)
set_target_properties(changedet PROPERTIES
  VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR}.${PROJECT_VERSION_MINOR}
  LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
