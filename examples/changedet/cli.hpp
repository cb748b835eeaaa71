// The command-line front end: a registry of subcommands and a strict option parser.
// Exit codes (INTERFACES.md): 0 success, 2 bad usage, 1 runtime error (one line on stderr).
#pragma once

#include <functional>
#include <map>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace changedet::cli {

/// Bad command-line usage: exit code 2.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct OptionSpec {
  std::string name;         ///< without the leading "--"
  std::string value_name;   ///< empty for a flag
  std::string help;
  std::string default_value;
  bool required = false;
};

/// Parsed arguments of one subcommand.
class Args {
 public:
  bool has(const std::string& name) const { return values_.count(name) > 0; }
  bool flag(const std::string& name) const { return has(name); }
  std::string get(const std::string& name) const;  ///< value, else default; "" when neither
  std::optional<std::string> maybe(const std::string& name) const;
  int get_int(const std::string& name) const;
  double get_double(const std::string& name) const;
  const std::vector<std::string>& positional() const { return positional_; }

  std::map<std::string, std::string> values_;
  std::map<std::string, std::string> defaults_;
  std::vector<std::string> positional_;
};

struct Command {
  std::string name;     ///< "simulate" or two words, "map build"
  std::string summary;  ///< one line for the overview
  std::string usage;    ///< e.g. "--out DIR [--frames N]"
  std::vector<OptionSpec> options;
  int positional = 0;   ///< number of required positional arguments
  std::vector<std::string> positional_names;
  std::function<int(const Args&)> run;
};

/// Registers a command at static-initialisation time.
struct Register {
  explicit Register(Command c);
};

const std::map<std::string, Command>& commands();

/// Parses argv for a command; throws UsageError on unknown options or missing values.
Args parse(const Command& cmd, const std::vector<std::string>& argv);
std::string help_text(const Command& cmd);

/// Output files (options out, json, overlay, save-map whose value is not a DIR; "-" is
/// stdout): main() checks that each can be written before the command runs, so a long
/// computation does not end in "cannot write" (exit 1, one line naming the path).
bool is_output_option(const OptionSpec& o);
void check_outputs(const Command& cmd, const Args& a);

/// `evaluate` and `map build` with --scheduler ADDRESS: the work goes to a Dask scheduler through
/// `python3 -m changedet.distributed` (docs/scale.md); hand_to_scheduler returns only on failure.
bool hands_to_scheduler(const std::string& command, const std::vector<std::string>& args);
int hand_to_scheduler(const std::string& command, const std::vector<std::string>& args);

/// Where the real test data lives for the benchmarks: $CHANGEDET_SHARED_DATA_DIR, else
/// <tree>/../shared/data seen from the program (<tree>/build*/changedet).
std::string shared_data_dir();

/// Progress bar on stderr; silent when stderr is not a terminal.
class Progress {
 public:
  Progress(std::string label, std::size_t total);
  ~Progress();
  void update(std::size_t done);
  void finish();

 private:
  std::string label_;
  std::size_t total_;
  bool tty_;
  int last_percent_ = -1;
  bool finished_ = false;
};

}  // namespace changedet::cli

namespace changedet::cli {

/// One row of `changedet bench`: the component's time and an in-run baseline's time on
/// the same data (ratio = baseline_ms / ms).
struct BenchRow {
  std::string name;
  double ms = 0;
  std::string baseline;
  double baseline_ms = 0;
  std::string note;  ///< what was measured (sizes, agreement with the baseline)
};

/// Registers a benchmark at static-initialisation time; `quick` asks for a small problem
/// (used by the test suite to check that every benchmark runs).
struct RegisterBench {
  RegisterBench(std::string name, std::function<BenchRow(bool quick)> run);
};
const std::vector<std::pair<std::string, std::function<BenchRow(bool)>>>& benches();

}  // namespace changedet::cli
