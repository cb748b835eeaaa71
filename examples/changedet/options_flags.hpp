// `--config YAML` and `--set KEY=VALUE[,KEY=VALUE...]` for the commands that build or query
// a map: SPEC.md's parameter names, flags applied after the file.
#pragma once

#include <sstream>
#include <string>

#include "changedet/changedet.hpp"
#include "cli.hpp"

namespace changedet::cli {

inline const OptionSpec kConfigOption{"config", "YAML", "parameters with SPEC.md names (R, K, B, Tm, Tc, L, N, ...)", "", false};
inline const OptionSpec kSetOption{"set", "KEY=VALUE,...", "parameters on the command line, applied after --config (e.g. R=5,B=64)", "", false};

inline ChangeDetectorOptions options_from_args(const Args& a) {
  ChangeDetectorOptions o;
  if (a.has("config")) o = read_options_file(a.get("config"));
  if (a.has("set")) {
    std::stringstream ss(a.get("set"));
    std::string item;
    while (std::getline(ss, item, ',')) {
      const auto eq = item.find('=');
      if (eq == std::string::npos || eq == 0) throw UsageError("--set: expected KEY=VALUE, got '" + item + "'");
      try {
        set_option(o, item.substr(0, eq), item.substr(eq + 1));
      } catch (const std::invalid_argument& e) {
        throw UsageError(std::string("--set: ") + e.what());
      }
    }
    try {
      o.check();
    } catch (const std::invalid_argument& e) {
      throw UsageError(std::string("--set: ") + e.what());
    }
  }
  return o;
}

}  // namespace changedet::cli
