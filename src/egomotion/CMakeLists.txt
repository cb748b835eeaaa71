changedet_add_module(egomotion SOURCES tracker.cpp odometry.cpp path.cpp DEPENDS core)
changedet_add_test(egomotion SOURCES
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_egomotion.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_egomotion_kitti.cpp
  MODULES egomotion)
