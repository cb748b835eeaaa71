changedet_add_module(evaluation SOURCES evaluation.cpp DEPENDS core)
changedet_add_test(evaluation SOURCES ${PROJECT_SOURCE_DIR}/tests/cpp/test_evaluation.cpp MODULES evaluation)
