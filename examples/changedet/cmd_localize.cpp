// changedet localize --map MAP --image IMG [--top R] [--json FILE] [--exact]
//                    [--exclude-frame N --exclusion E]
#include <iomanip>
#include <iostream>

#include <opencv2/imgcodecs.hpp>

#include "changedet/bolcf.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

int run(const Args& a) {
  QueryOptions q;
  q.top_r = a.get_int("top");
  q.exact = a.flag("exact");
  if (a.has("exclude-frame")) {
    q.exclude_frame = a.get_int("exclude-frame");
    q.exclusion = a.get_int("exclusion");
  }
  try {
    q.check();
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  MapFileReader map(a.get("map"));
  const BolcfLocalizer loc = BolcfLocalizer::load(map, a.has("vocabulary") ? a.get("vocabulary") : std::string());
  const std::string path = a.get("image");
  const cv::Mat img = read_image_file(path, cv::IMREAD_COLOR);
  QueryStats st;
  const auto res = loc.localize(img, q, &st);
  Json out = Json::object();
  Json arr = Json::array();
  for (const auto& r : res) {
    Json j = Json::object();
    j["frame"] = r.frame;
    j["distance"] = r.distance;
    arr.push_back(j);
  }
  out["results"] = arr;
  out["exact"] = st.exact;
  out["searched"] = static_cast<unsigned long long>(st.searched);
  out["reranked"] = static_cast<unsigned long long>(st.reranked);
  out["ms"] = st.ms;
  if (a.has("json")) {
    out.write_file(a.get("json"));
    if (a.get("json") == "-") return 0;
  }
  std::cout << path << " against " << a.get("map") << " (" << st.searched << " frames, "
            << (st.exact ? "exact" : "fast") << " NBNN, " << std::fixed << std::setprecision(1) << st.ms << " ms):\n";
  for (std::size_t i = 0; i < res.size(); ++i)
    std::cout << "  " << std::setw(3) << i + 1 << "  frame " << std::setw(7) << res[i].frame << "  distance "
              << std::setprecision(3) << res[i].distance << "\n";
  return 0;
}

const Register reg({"localize",
                    "ranked reference frames with NBNN distances",
                    "--map MAP [--vocabulary FILE] --image IMG [--top R] [--json FILE] [--exact] [--exclude-frame N --exclusion E]",
                    {{"map", "MAP", "map file from `changedet map build`", "", true},
                     {"vocabulary", "FILE", "the vocabulary file the map references (default: its file name beside the map)", "", false},
                     {"image", "IMG", "query image", "", true},
                     {"top", "R", "number of reference frames (SPEC R)", "10", false},
                     {"json", "FILE", "write {\"results\": [{\"frame\", \"distance\"}]} ('-' = stdout)", "", false},
                     {"exact", "", "brute-force NBNN instead of the fast search", "", false},
                     {"exclude-frame", "N", "leave out map frames within --exclusion of frame N", "", false},
                     {"exclusion", "E", "exclusion radius in frames (SPEC 400)", "400", false}},
                    0,
                    {},
                    run});

}  // namespace
}  // namespace changedet::cli
