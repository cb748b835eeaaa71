changedet_add_module(core SOURCES types.cpp serialize.cpp map_file.cpp sequence.cpp bag_common.cpp bag_sequence.cpp
                     ros2_bag_sequence.cpp mcap_storage.cpp db3_storage.cpp json.cpp file_storage.cpp
                     PRIVATE_LIBS RosbagStorage::RosbagStorage PkgConfig::ZSTD PkgConfig::LZ4 SQLite::SQLite3)
changedet_add_test(core SOURCES
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_core_types.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_core_map_file.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_core_sequence.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_core_json.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_core_bag.cpp
  ${PROJECT_SOURCE_DIR}/tests/cpp/test_core_ros2_bag.cpp
  MODULES core)
