# The `changedet` program: one file per subcommand, registered at static-init time.
file(GLOB cli_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/changedet/*.cpp)
add_executable(changedet_cli ${cli_sources})
target_link_libraries(changedet_cli PRIVATE changedet)
target_include_directories(changedet_cli PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/changedet)
# The interpreter `--scheduler` hands the work to (scheduler.cpp; CHANGEDET_PYTHON overrides it).
if(PYTHON_EXECUTABLE)
  target_compile_definitions(changedet_cli PRIVATE CHANGEDET_PYTHON_EXECUTABLE="${PYTHON_EXECUTABLE}")
endif()
set_target_properties(changedet_cli PROPERTIES
  OUTPUT_NAME changedet
  RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}
  INSTALL_RPATH "$ORIGIN/../${CMAKE_INSTALL_LIBDIR}")
install(TARGETS changedet_cli RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

# Further example programs: examples/<name>.cpp -> build/examples/<name>.
file(GLOB example_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
foreach(src ${example_sources})
  get_filename_component(name ${src} NAME_WE)
  add_executable(example_${name} ${src})
  target_link_libraries(example_${name} PRIVATE changedet)
  set_target_properties(example_${name} PROPERTIES OUTPUT_NAME ${name}
                        RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/examples)
endforeach()
