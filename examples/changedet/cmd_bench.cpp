// changedet bench [--json FILE] [--only NAME] [--quick]
#include <iomanip>
#include <iostream>

#include "changedet/core.hpp"
#include "cli.hpp"

namespace changedet::cli {

namespace {
std::vector<std::pair<std::string, std::function<BenchRow(bool)>>>& bench_registry() {
  static std::vector<std::pair<std::string, std::function<BenchRow(bool)>>> r;
  return r;
}
}  // namespace

RegisterBench::RegisterBench(std::string name, std::function<BenchRow(bool)> run) {
  bench_registry().emplace_back(std::move(name), std::move(run));
}
const std::vector<std::pair<std::string, std::function<BenchRow(bool)>>>& benches() { return bench_registry(); }

namespace {

int run(const Args& a) {
  const std::string only = a.get("only");
  const bool quick = a.flag("quick");
  Json rows = Json::array();
  bool any = false;
  for (const auto& [name, fn] : benches()) {
    if (!only.empty() && name != only) continue;
    any = true;
    const BenchRow r = fn(quick);
    Json j = Json::object();
    j["name"] = r.name;
    j["ms"] = r.ms;
    j["baseline"] = r.baseline;
    j["baseline_ms"] = r.baseline_ms;
    j["ratio"] = r.ms > 0 ? r.baseline_ms / r.ms : 0.0;
    j["note"] = r.note;
    rows.push_back(j);
    if (a.get("json") != "-") {
      std::cout << std::left << std::setw(20) << r.name << std::right << std::setw(10) << std::fixed
                << std::setprecision(2) << r.ms << " ms   " << std::left << std::setw(24) << r.baseline
                << std::right << std::setw(10) << r.baseline_ms << " ms   x" << std::setprecision(2)
                << (r.ms > 0 ? r.baseline_ms / r.ms : 0.0) << "   " << r.note << std::endl;
    }
  }
  if (!any) throw UsageError("no benchmark named '" + only + "'");
  Json out = Json::object();
  out["rows"] = rows;
  if (a.has("json")) out.write_file(a.get("json"));
  return 0;
}

const Register reg({"bench",
                    "component speed table against in-run baselines",
                    "[--json FILE] [--only NAME] [--quick]",
                    {{"json", "FILE", "write the rows as JSON ('-' = stdout)", "", false},
                     {"only", "NAME", "run one benchmark", "", false},
                     {"quick", "", "small problem sizes (a smoke test, not a measurement)", "", false}},
                    0,
                    {},
                    run});

}  // namespace
}  // namespace changedet::cli
