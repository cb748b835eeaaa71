changedet_add_module(egomotion SOURCES tracker.cpp odometry.cpp path.cpp DEPENDS core)
# The simulator test links the sim module too (tests may; the component itself depends on core only).
changedet_add_test(egomotion SOURCES
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_egomotion.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_egomotion_kitti.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_egomotion_sim.cpp
  MODULES egomotion sim)
