changedet_add_module(sbow SOURCES harris_laplace.cpp repeatability.cpp codes.cpp store.cpp scorer.cpp verified.cpp calibration.cpp DEPENDS core)
changedet_add_test(sbow SOURCES
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_sbow_detector.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_sbow_codes.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_sbow_scorer.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_sbow_store.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_sbow_verified.cpp
  MODULES sbow)
