// changedet bench row `motion_clustering`: the motion prior's mutual-NN consistency
// clustering (100 rounds x 10,000 features, FLANN kd-tree) against exact brute-force 1-NN
// on the same features in the same run.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <random>
#include <sstream>

#include "changedet/motion_prior.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

// 10-frame motions of static points seen by a camera driving forward (1024x768, f = 700 px,
// 5 m of travel, depths 8..60 m) plus 10 % uniform outliers.
std::vector<MotionFeature> street_motions(std::size_t m, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> ux(0, 1024), uy(0, 768), uz(8, 60), u01(0, 1);
  std::vector<MotionFeature> out;
  out.reserve(m);
  while (out.size() < m) {
    const float x = ux(rng), y = uy(rng);
    if (u01(rng) < 0.1f) {
      out.emplace_back(x, y, ux(rng), uy(rng));
      continue;
    }
    const float z = uz(rng), z2 = z - 5.0f;
    const float x2 = 512 + (x - 512) * z / z2, y2 = 384 + (y - 384) * z / z2;
    if (x2 < 0 || x2 >= 1024 || y2 < 0 || y2 >= 768) continue;
    out.emplace_back(x, y, x2, y2);
  }
  return out;
}

BenchRow run(bool quick) {
  MotionPriorOptions o;  // N = 10,000, 100 rounds, 1,000 words
  if (quick) {
    o.database_size = 1000;
    o.rounds = 5;
    o.words = 100;
  }
  const auto features = street_motions(quick ? 3000 : 50000, 1);
  using Clock = std::chrono::steady_clock;
  const auto t0 = Clock::now();
  const auto words = cluster_motion_features(features, o);
  const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  // The exact baseline on the first `sub` rounds (the same seeded databases as the
  // kd-tree's first rounds), its time scaled to all rounds: every round costs the same,
  // and 100 brute-force rounds take minutes on this machine.
  MotionPriorOptions sub = o;
  sub.rounds = std::max(1, o.rounds / 10);
  std::vector<int> pk_sub, pb;
  const auto wk = cluster_motion_features(features, sub, nullptr, &pk_sub);
  sub.search = MotionSearch::kBruteForce;
  const auto t1 = Clock::now();
  const auto wb = cluster_motion_features(features, sub, nullptr, &pb);
  const double bms = std::chrono::duration<double, std::milli>(Clock::now() - t1).count() * o.rounds / sub.rounds;
  std::size_t same = 0;
  for (std::size_t i = 0; i < pk_sub.size(); ++i) same += pk_sub[i] == pb[i];
  std::size_t common = 0;
  std::vector<char> in(features.size(), 0);
  for (auto i : wb) in[i] = 1;
  for (auto i : wk) common += in[i];
  std::ostringstream note;
  note << o.rounds << " rounds x " << o.database_size << " of " << features.size() << " features, " << words.size()
       << " words; baseline timed on " << sub.rounds << " rounds x" << o.rounds / sub.rounds
       << "; on those rounds pass counts equal for " << 100.0 * same / pk_sub.size() << " %, words shared "
       << 100.0 * common / std::max<std::size_t>(1, wk.size()) << " %";
  return {"motion_clustering", ms, "brute-force 1-NN", bms, note.str()};
}

const RegisterBench reg("motion_clustering", run);

}  // namespace
}  // namespace changedet::cli
