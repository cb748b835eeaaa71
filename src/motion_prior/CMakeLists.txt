changedet_add_module(motion_prior SOURCES motion_prior.cpp DEPENDS core PRIVATE_LIBS flann::flann_cpp)
changedet_add_test(motion_prior SOURCES
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_motion_prior.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_motion_prior_kitti.cpp
  MODULES motion_prior egomotion)
