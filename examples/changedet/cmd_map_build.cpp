// changedet map build --sequence DIR --out MAP [--vocabulary FILE] [--config YAML]
// For now the localization part (BoLCF); the other components' sections join through
// the facade later.
#include <iostream>

#include "changedet/bolcf.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

int run(const Args& a) {
  const BolcfOptions o = a.has("config") ? BolcfOptions::from_config_file(a.get("config")) : BolcfOptions{};
  const auto seq = Sequence::Open(a.get("sequence"));
  MapFileWriter map;
  const BolcfBuildStats st = build_bolcf_map(*seq, o, a.get("vocabulary"), map);
  if (!st.note.empty()) std::cerr << "map build: " << st.note << "\n";
  Json meta = Json::object();
  meta["frames"] = static_cast<unsigned long long>(st.frames);
  meta["vocabulary_words"] = st.words;
  Json params = Json::object();
  params["bolcf"] = o.to_json();
  if (!a.get("vocabulary").empty()) params["bolcf"]["vocabulary_file"] = a.get("vocabulary");
  meta["parameters"] = params;
  const std::string text = meta.dump();
  map.add_section("meta", std::vector<std::uint8_t>(text.begin(), text.end()));
  map.write(a.get("out"));
  std::cout << a.get("out") << ": " << st.frames << " frames, " << st.words << " words, " << st.bytes_per_image
            << " bytes of codes per image, extraction " << st.extract_ms / std::max<std::size_t>(1, st.frames)
            << " ms per frame\n";
  return 0;
}

const Register reg({"map build",
                    "builds a view-sequence map file from a sequence folder",
                    "--sequence DIR --out MAP [--vocabulary FILE] [--config YAML]",
                    {{"sequence", "DIR", "the map's images (sequence folder, KITTI, Malaga or video)", "", true},
                     {"out", "MAP", "map file to write", "", true},
                     {"vocabulary", "FILE", "BoLCF vocabulary from `changedet vocab train` (else trained on the map)", "", false},
                     {"config", "YAML", "options (a 'bolcf' mapping; see docs/bolcf.md)", "", false}},
                    0,
                    {},
                    run});

}  // namespace
}  // namespace changedet::cli
