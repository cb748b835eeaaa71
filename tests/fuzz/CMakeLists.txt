# Fuzz targets (docs/reliability_fuzzing.md). Each fuzz_<target>.cpp defines
# LLVMFuzzerTestOneInput.
#   CHANGEDET_BUILD_FUZZERS=ON (clang): libFuzzer programs fuzz_<target>, run by
#     scripts/ci-fuzz.sh, plus fuzz_make_corpus (the seed corpus generator).
#   otherwise (the ordinary build, also the ASan tree): fuzz_replay_<target> runs every file
#     of the generated seed corpus, of corpus/<target>/ and of regressions/<target>/ through
#     the target, as the ctest test "fuzz-replay: <target>" (label cpp).
set(fuzz_dir ${CMAKE_CURRENT_SOURCE_DIR})
set(CHANGEDET_FUZZ_SEEDS_DIR ${PROJECT_BINARY_DIR}/fuzz_seeds CACHE INTERNAL "generated seed corpus")

# The seed corpus generator (simulates a small dataset and builds a map from it).
changedet_module_closure(gen_objs gen_libs core egomotion motion_prior bolcf sbow evaluation sim image_difference)
add_executable(fuzz_make_corpus ${fuzz_dir}/make_corpus.cpp ${fuzz_dir}/fuzz_util.cpp)
target_link_libraries(fuzz_make_corpus PRIVATE ${gen_objs} ${gen_libs})
set(fuzz_all_targets fuzz_make_corpus)

# changedet_add_fuzz_target(NAME MODULES mod ...)
function(changedet_add_fuzz_target NAME)
  cmake_parse_arguments(F "" "" "MODULES" ${ARGN})
  changedet_module_closure(objs libs ${F_MODULES})
  if(CHANGEDET_BUILD_FUZZERS)
    set(target fuzz_${NAME})
    add_executable(${target} ${fuzz_dir}/fuzz_${NAME}.cpp ${fuzz_dir}/fuzz_util.cpp)
    target_link_options(${target} PRIVATE -fsanitize=fuzzer)
  else()
    set(target fuzz_replay_${NAME})
    add_executable(${target} ${fuzz_dir}/fuzz_${NAME}.cpp ${fuzz_dir}/fuzz_util.cpp ${fuzz_dir}/replay_main.cpp)
    add_test(NAME "fuzz-replay: ${NAME}"
             COMMAND ${target} ${CHANGEDET_FUZZ_SEEDS_DIR}/${NAME} ${fuzz_dir}/corpus/${NAME} ${fuzz_dir}/regressions/${NAME})
    set_tests_properties("fuzz-replay: ${NAME}" PROPERTIES LABELS cpp FIXTURES_REQUIRED fuzz_seeds)
  endif()
  target_link_libraries(${target} PRIVATE ${objs} ${libs})
  target_include_directories(${target} PRIVATE ${fuzz_dir})
  set(fuzz_all_targets ${fuzz_all_targets} ${target} PARENT_SCOPE)
endfunction()

changedet_add_fuzz_target(map_file MODULES core)
changedet_add_fuzz_target(map_sections MODULES core egomotion motion_prior bolcf sbow image_difference)
changedet_add_fuzz_target(map_load MODULES core egomotion motion_prior bolcf sbow evaluation image_difference)
changedet_add_fuzz_target(json MODULES core)
changedet_add_fuzz_target(tasks MODULES core evaluation)
changedet_add_fuzz_target(sequence MODULES core)
changedet_add_fuzz_target(bag MODULES core)
changedet_add_fuzz_target(mcap MODULES core)
changedet_add_fuzz_target(db3 MODULES core)
changedet_add_fuzz_target(vocabulary_file MODULES core bolcf)
changedet_add_fuzz_target(options MODULES core egomotion motion_prior bolcf sbow evaluation image_difference)

# Every fuzz program (or replay program) at once.
add_custom_target(changedet_fuzzers DEPENDS ${fuzz_all_targets})

if(NOT CHANGEDET_BUILD_FUZZERS)
  add_test(NAME "fuzz-replay: make seed corpus" COMMAND fuzz_make_corpus ${CHANGEDET_FUZZ_SEEDS_DIR})
  set_tests_properties("fuzz-replay: make seed corpus" PROPERTIES LABELS cpp FIXTURES_SETUP fuzz_seeds)
endif()

# Unit tests of the fixes for what the fuzzers found (each input is also in regressions/).
if(CHANGEDET_BUILD_TESTS)
  changedet_add_test(fuzz_findings SOURCES ${PROJECT_SOURCE_DIR}/tests/cpp/test_fuzz_findings.cpp
                     MODULES core egomotion motion_prior bolcf sbow evaluation image_difference)
endif()
