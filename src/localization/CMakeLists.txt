changedet_add_module(localization SOURCES map_position_filter.cpp DEPENDS core)
changedet_add_test(localization SOURCES ${PROJECT_SOURCE_DIR}/tests/cpp/test_localization.cpp
                   MODULES localization)
