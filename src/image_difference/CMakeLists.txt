changedet_add_module(image_difference SOURCES image_difference.cpp DEPENDS core)
changedet_add_test(image_difference SOURCES ${PROJECT_SOURCE_DIR}/tests/cpp/test_image_difference.cpp
                   MODULES image_difference)
