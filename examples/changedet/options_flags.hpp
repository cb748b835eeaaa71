// `--config YAML` and `--set KEY=VALUE[,KEY=VALUE...]` for the commands that build or query
// a map: SPEC.md's parameter names, flags applied after the file.
#pragma once

#include <exception>
#include <iostream>
#include <sstream>
#include <string>
#include <utility>

#include "changedet/changedet.hpp"
#include "cli.hpp"

namespace changedet::cli {

inline const OptionSpec kConfigOption{"config", "YAML", "parameters with SPEC.md names (R, K, B, Tm, Tc, L, N, ...)", "", false};
inline const OptionSpec kSetOption{"set", "KEY=VALUE,...", "parameters on the command line, applied after --config (e.g. R=5,B=64)", "", false};

/// One line on stderr, when the command ends without an error, if the map's calibration was
/// made by another revision of the default scorer and so is not used (no false-alarm rates;
/// rebuilding the map calibrates it again). A failing command keeps its single error line.
class StaleCalibrationNote {
 public:
  StaleCalibrationNote(const ChangeDetector& det, std::string map_path, const char* command)
      : revision_(det.stale_calibration_revision()), map_path_(std::move(map_path)), command_(command),
        exceptions_(std::uncaught_exceptions()) {}
  StaleCalibrationNote(const StaleCalibrationNote&) = delete;
  StaleCalibrationNote& operator=(const StaleCalibrationNote&) = delete;
  ~StaleCalibrationNote() {
    if (revision_ == 0 || std::uncaught_exceptions() > exceptions_) return;
    std::cerr << "changedet " << command_ << ": warning: " << map_path_ << " was calibrated by scorer revision "
              << revision_ << ", this build's is " << ChangeDetector::kVerifiedScorerRevision
              << ": no false-alarm rates (rebuild the map to calibrate it again)\n";
  }

 private:
  int revision_;
  std::string map_path_;
  const char* command_;
  int exceptions_;
};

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
