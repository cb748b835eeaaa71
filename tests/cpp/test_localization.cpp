// The map-position filter on a synthetic 1-D corridor with known answers.
#include <catch2/catch.hpp>

#include <cmath>
#include <random>

#include "changedet/localization.hpp"

using namespace changedet;

namespace {

constexpr int kFrames = 500;  // 1 m apart

std::vector<double> corridor() {
  std::vector<double> s(kFrames);
  for (int i = 0; i < kFrames; ++i) s[i] = i;
  return s;
}

// NBNN-like distances of the 30 nearest frames to a query at `truth`: smallest near the
// truth, noisy; with probability `alias` the best-scoring frame is a random wrong one.
std::vector<std::pair<int, double>> observe(int truth, std::mt19937& rng, double alias = 0.2) {
  std::normal_distribution<double> noise(0.0, 0.004);
  std::uniform_int_distribution<int> any(0, kFrames - 1);
  std::vector<std::pair<int, double>> all;
  for (int j = 0; j < kFrames; ++j) all.push_back({j, 1.0 + 0.006 * std::min(std::abs(j - truth), 40) + noise(rng)});
  if (std::uniform_real_distribution<double>(0, 1)(rng) < alias) all[any(rng)].second = 0.98;
  std::sort(all.begin(), all.end(), [](const auto& a, const auto& b) { return a.second < b.second; });
  all.resize(30);
  return all;
}

}  // namespace

TEST_CASE("map position filter: converges, follows, recovers from a kidnap", "[localization]") {
  std::mt19937 rng(7);
  MapPositionFilter f(corridor());
  int truth = 20, correct = 0, steps = 0, converged_at = -1;
  for (int t = 0; t < 150; ++t) {
    if (t > 0) {
      truth += 1;
      f.predict(1.0);
    }
    f.update(observe(truth, rng));
    const MapPositionEstimate e = f.estimate();
    if (converged_at < 0 && std::abs(e.best_frame - truth) <= 1) converged_at = t;
    if (t >= 5) {
      ++steps;
      correct += std::abs(e.best_frame - truth) <= 1;
    }
  }
  INFO("converged at step " << converged_at << ", right " << correct << " of " << steps);
  REQUIRE(converged_at >= 0);
  REQUIRE(converged_at <= 4);
  REQUIRE(correct >= steps - 1);  // single-frame would be right ~80 % (20 % aliases)
  REQUIRE(!f.estimate().lost);
  REQUIRE(f.estimate().confidence > 0.5);

  // Kidnap: the robot is carried 250 frames on; the filter is not told.
  int worst = 0;
  for (int trial = 0; trial < 20; ++trial) {
    truth = (truth + 250) % (kFrames - 60);
    int frames_to_recover = -1;
    for (int t = 0; t < 30; ++t) {
      if (t > 0) truth += 1;
      f.predict(1.0);
      f.update(observe(truth, rng));
      if (std::abs(f.estimate().best_frame - truth) <= 1) {
        frames_to_recover = t + 1;
        break;
      }
    }
    INFO("trial " << trial);
    REQUIRE(frames_to_recover > 0);
    worst = std::max(worst, frames_to_recover);
    for (int t = 0; t < 10; ++t) {  // settle before the next kidnap
      truth += 1;
      f.predict(1.0);
      f.update(observe(truth, rng));
    }
  }
  INFO("worst relocalization: " << worst << " frames");
  REQUIRE(worst <= 5);
}

TEST_CASE("map position filter: flat observations leave it lost, a reset forgets", "[localization]") {
  MapPositionFilter f(corridor());
  REQUIRE(f.estimate().lost);
  REQUIRE(f.estimate().entropy == Approx(1.0));
  std::vector<std::pair<int, double>> flat;
  for (int j = 0; j < 30; ++j) flat.push_back({j * 16, 1.0});
  for (int t = 0; t < 10; ++t) {
    f.predict(1.0);
    f.update(flat);
  }
  REQUIRE(f.estimate().lost);
  REQUIRE(f.estimate().confidence < 0.2);
  std::mt19937 rng(3);
  for (int t = 0; t < 5; ++t) {
    f.predict(1.0);
    f.update(observe(300 + t, rng, 0.0));
  }
  REQUIRE(!f.estimate().lost);
  REQUIRE(std::abs(f.estimate().best_frame - 304) <= 1);
  REQUIRE(f.steps() == 15);
  f.reset();
  REQUIRE(f.steps() == 0);
  REQUIRE(f.estimate().lost);
  for (double b : f.posterior()) REQUIRE(b == Approx(1.0 / kFrames));
  // An empty observation changes nothing.
  const std::vector<double> before = f.posterior();
  f.update({});
  REQUIRE(f.posterior() == before);
}

TEST_CASE("map position filter: motion update", "[localization]") {
  MapPositionFilterOptions o;
  o.kidnap_probability = 0;
  o.observation_temperature = 0.01;  // a decisive observation
  MapPositionFilter f(corridor(), o);
  f.update({{100, 0.0}, {0, 10.0}, {499, 10.0}});  // unlisted frames get the worst distance
  REQUIRE(f.estimate().best_frame == 100);
  REQUIRE(f.posterior()[100] > 0.999);
  f.predict(7.0, 0.0);  // an exact move
  REQUIRE(f.estimate().best_frame == 107);
  REQUIRE(f.posterior()[107] > 0.999);
  f.predict(-3.0, 1.0);  // backwards, spread with sigma 1: symmetric around 104
  REQUIRE(f.estimate().best_frame == 104);
  REQUIRE(f.posterior()[103] == Approx(f.posterior()[105]).epsilon(1e-9));
  REQUIRE(f.posterior()[103] < f.posterior()[104]);
  double sum = 0;
  for (double b : f.posterior()) sum += b;
  REQUIRE(sum == Approx(1.0));
  f.predict(1000.0, 0.5);  // off the end of the map: the last frame keeps the mass
  REQUIRE(f.estimate().best_frame == kFrames - 1);
  // Disallowed frames get no weight.
  f.update({{200, 0.0}, {210, 0.5}}, [](int frame) { return frame < 205 || frame > 215; });
  for (int j = 205; j <= 215; ++j) REQUIRE(f.posterior()[j] == 0.0);
  // Positions between frames (a map that stood still: equal positions share the mass).
  MapPositionFilter g({0, 1, 1, 1, 2, 3}, o);
  g.update({{0, 0.0}, {5, 5.0}});
  g.predict(1.0, 0.0);
  REQUIRE(g.posterior()[1] + g.posterior()[2] + g.posterior()[3] > 0.99);
}

TEST_CASE("map position filter: estimate fields", "[localization]") {
  MapPositionFilterOptions o;
  o.output_top = 3;
  o.confidence_radius = 1.0;
  MapPositionFilter f(corridor(), o);
  f.update({{50, 0.0}, {51, 0.01}, {49, 0.01}, {300, 1.0}});
  const MapPositionEstimate e = f.estimate();
  REQUIRE(e.top.size() == 3);
  REQUIRE(e.top[0].frame == 50);
  REQUIRE(e.top[0].weight >= e.top[1].weight);
  REQUIRE(e.top[1].weight >= e.top[2].weight);
  REQUIRE(e.position == Approx(50.0).margin(1e-6));
  REQUIRE(e.confidence == Approx(e.top[0].weight + e.top[1].weight + e.top[2].weight));
  REQUIRE(e.entropy > 0);
  REQUIRE(e.entropy < 1);
  REQUIRE(MapPositionFilter({5.0}).estimate().entropy == 0);
}

TEST_CASE("map position filter: bad input is refused and leaves the belief unchanged", "[localization]") {
  REQUIRE_THROWS_WITH(MapPositionFilter({}), Catch::Contains("no frames"));
  REQUIRE_THROWS_WITH(MapPositionFilter({0, 2, 1}), Catch::Contains("must not decrease"));
  REQUIRE_THROWS_WITH(MapPositionFilter({0, NAN}), Catch::Contains("not finite"));
  MapPositionFilterOptions bad;
  bad.kidnap_probability = 1;
  REQUIRE_THROWS_WITH(MapPositionFilter(corridor(), bad), Catch::Contains("kidnap_probability"));
  bad = {};
  bad.observation_temperature = 0;
  REQUIRE_THROWS_WITH(bad.check(), Catch::Contains("observation_temperature"));
  bad = {};
  bad.output_top = 0;
  REQUIRE_THROWS_AS(bad.check(), std::invalid_argument);

  MapPositionFilter f(corridor());
  f.update({{10, 0.0}, {20, 1.0}});
  const std::vector<double> before = f.posterior();
  const std::size_t steps = f.steps();
  REQUIRE_THROWS_WITH(f.update({{10, 0.0}, {kFrames, 1.0}}), Catch::Contains("not in the map"));
  REQUIRE_THROWS_WITH(f.update({{10, 0.0}, {-1, 1.0}}), Catch::Contains("not in the map"));
  REQUIRE_THROWS_WITH(f.update({{10, NAN}}), Catch::Contains("not finite"));
  REQUIRE_THROWS_WITH(f.predict(INFINITY), Catch::Contains("advance"));
  REQUIRE_THROWS_WITH(f.predict(1.0, -1.0), Catch::Contains("sigma"));
  REQUIRE(f.posterior() == before);
  REQUIRE(f.steps() == steps);
}

TEST_CASE("map position filter: arc length of a path", "[localization]") {
  std::vector<Pose> path(4);
  path[1].t = Eigen::Vector3d(3, 0, 4);
  path[2].t = Eigen::Vector3d(3, 0, 4);
  path[3].t = Eigen::Vector3d(3, 1, 4);
  const std::vector<double> s = MapPositionFilter::arc_length(path);
  REQUIRE(s == std::vector<double>{0, 5, 5, 6});
  REQUIRE(MapPositionFilter::arc_length({}).empty());
}
