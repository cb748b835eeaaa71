// changedet bench row `json_parse`: Json::parse of a large evaluate-like document (2,000
// per-task entries of 100 detected features each, ~30 MB indented) against Json::dump of
// the same document in the same run (docs/developing.md#json-and-boost).
#include <algorithm>
#include <chrono>
#include <random>
#include <sstream>

#include "changedet/core.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

Json evaluate_like(int tasks, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  std::uniform_int_distribution<int> frame(0, 1399);
  Json per_task = Json::array();
  for (int t = 0; t < tasks; ++t) {
    Json features = Json::array();
    for (int k = 0; k < 100; ++k) {
      Json f = Json::object();
      f["x"] = 640 * u(rng);
      f["y"] = 480 * u(rng);
      f["scale"] = 1 + 11 * u(rng);
      f["likelihood"] = u(rng);
      f["reference_frame"] = frame(rng);
      features.push_back(std::move(f));
    }
    Json task = Json::object();
    task["task"] = t;
    task["query"] = "query/" + std::to_string(1000000 + t).substr(1) + ".png";
    task["query_frame"] = frame(rng);
    task["boxes"] = Json(Json::Array{std::vector<int>{frame(rng) % 600, frame(rng) % 400, 640, 480}});
    task["iair"] = 20 * u(rng);
    task["localized"] = u(rng) < 0.9;
    task["features"] = std::move(features);
    per_task.push_back(std::move(task));
  }
  Json doc = Json::object();
  doc["tasks"] = tasks;
  doc["iair"] = 12.3;
  doc["per_task"] = std::move(per_task);
  return doc;
}

BenchRow bench(bool quick) {
  const Json doc = evaluate_like(quick ? 20 : 2000, 1);
  using Clock = std::chrono::steady_clock;
  const auto ms_since = [](Clock::time_point t0) {
    return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  };
  double parse_ms = 1e30, dump_ms = 1e30;
  std::string text;
  std::size_t parsed_tasks = 0;
  for (int round = 0; round < 3; ++round) {  // best of three
    auto t0 = Clock::now();
    text = doc.dump(2);
    dump_ms = std::min(dump_ms, ms_since(t0));
    t0 = Clock::now();
    const Json back = Json::parse(text, "bench");
    parse_ms = std::min(parse_ms, ms_since(t0));
    parsed_tasks = back.at("per_task").size();
  }
  std::ostringstream note;
  note.precision(3);
  note << text.size() / 1e6 << " MB, " << parsed_tasks << " tasks x 100 features; parse "
       << text.size() / 1e3 / parse_ms << " MB/s";
  return {"json_parse", parse_ms, "Json::dump (same doc)", dump_ms, note.str()};
}

const RegisterBench reg("json_parse", bench);

}  // namespace
}  // namespace changedet::cli
