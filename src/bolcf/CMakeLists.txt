changedet_add_module(bolcf SOURCES features.cpp vocabulary.cpp pq.cpp index.cpp localizer.cpp
                     DEPENDS core PRIVATE_LIBS flann::flann_cpp)
changedet_add_test(bolcf SOURCES
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_bolcf_features.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_bolcf_index.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_bolcf_localizer.cpp
  MODULES bolcf)
