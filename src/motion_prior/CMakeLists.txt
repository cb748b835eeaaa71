changedet_add_module(motion_prior SOURCES motion_prior.cpp DEPENDS core PRIVATE_LIBS flann::flann_cpp)
# The tests link the ego-motion component (real KLT tracks, anomaly flags) and the
# simulator and the SBoW features (ground-truthed query/reference matches); the library
# itself depends on core only.
changedet_add_test(motion_prior SOURCES
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_motion_prior.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_motion_prior_kitti.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_motion_prior_sim.cpp
  MODULES motion_prior egomotion sim sbow)
