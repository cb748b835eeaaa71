changedet_add_module(sim SOURCES textures.cpp world.cpp render.cpp shadows.cpp simulate.cpp DEPENDS core)
changedet_add_test(sim SOURCES ${PROJECT_SOURCE_DIR}/tests/cpp/test_sim.cpp MODULES sim)
