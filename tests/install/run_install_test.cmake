# Installs the build tree into a fresh prefix, builds a consumer project against it with
# find_package(changedet CONFIG), runs it, and runs the installed program and Python package.
file(REMOVE_RECURSE ${WORK_DIR})
set(prefix ${WORK_DIR}/prefix)
function(run)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "failed (${rc}): ${ARGN}\n${out}\n${err}")
  endif()
  set(last_out "${out}" PARENT_SCOPE)
endfunction()

run(${CMAKE_COMMAND} --install ${BUILD_DIR} --prefix ${prefix})
run(${CMAKE_COMMAND} -S ${SOURCE_DIR}/consumer -B ${WORK_DIR}/consumer-build
    -DCMAKE_PREFIX_PATH=${prefix} -DCMAKE_BUILD_TYPE=Release)
run(${CMAKE_COMMAND} --build ${WORK_DIR}/consumer-build -j2)
run(${WORK_DIR}/consumer-build/consumer ${WORK_DIR}/consumer.map)
message(STATUS "consumer: ${last_out}")
if(NOT last_out MATCHES "changedet [0-9]+\\.[0-9]+\\.[0-9]+ ok")
  message(FATAL_ERROR "unexpected consumer output: ${last_out}")
endif()
run(${prefix}/bin/changedet --version)
message(STATUS "installed program: ${last_out}")
if(CHECK_PYTHON)
  set(site ${prefix}/${PYTHON_INSTALL_DIR})
  run(${CMAKE_COMMAND} -E env PYTHONPATH=${site} ${PYTHON_EXECUTABLE} -c
      "import changedet\nprint(changedet.__version__)\nassert changedet.__file__.startswith('${prefix}')")
  message(STATUS "installed python package: ${last_out}")
endif()
