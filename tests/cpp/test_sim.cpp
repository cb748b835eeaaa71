#include "test_util.hpp"

#include "changedet/sim.hpp"

using namespace changedet;

TEST_CASE("sim renders a small frame", "[sim]") {
  sim::Options o;
  o.width = 320;
  o.height = 240;
  o.fx = o.fy = 795.0 * 320 / 1024;
  o.frames = 5;
  sim::Simulator s(o);
  const auto f = s.render(0, 0);
  REQUIRE(f.image.rows == 240);
}
