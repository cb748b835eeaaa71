// changedet <subcommand> [options]: every subcommand lives in its own cmd_*.cpp file.
#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <unistd.h>

#include <opencv2/core/utils/logger.hpp>

#include "changedet/core.hpp"
#include "cli.hpp"

namespace changedet::cli {

namespace {
std::map<std::string, Command>& registry() {
  static std::map<std::string, Command> r;
  return r;
}
}  // namespace

Register::Register(Command c) { registry().emplace(c.name, std::move(c)); }
const std::map<std::string, Command>& commands() { return registry(); }

std::string Args::get(const std::string& name) const {
  const auto it = values_.find(name);
  if (it != values_.end()) return it->second;
  const auto d = defaults_.find(name);
  return d != defaults_.end() ? d->second : std::string();
}

std::optional<std::string> Args::maybe(const std::string& name) const {
  const auto it = values_.find(name);
  if (it == values_.end()) return std::nullopt;
  return it->second;
}

int Args::get_int(const std::string& name) const {
  const std::string v = get(name);
  char* end = nullptr;
  errno = 0;
  const long x = std::strtol(v.c_str(), &end, 10);
  if (v.empty() || *end != '\0' || errno == ERANGE || x < INT32_MIN || x > INT32_MAX)
    throw UsageError("--" + name + ": expected an integer, got '" + v + "'");
  return static_cast<int>(x);
}

double Args::get_double(const std::string& name) const {
  const std::string v = get(name);
  char* end = nullptr;
  const double x = std::strtod(v.c_str(), &end);
  if (v.empty() || *end != '\0' || !std::isfinite(x))
    throw UsageError("--" + name + ": expected a number, got '" + v + "'");
  return x;
}

Args parse(const Command& cmd, const std::vector<std::string>& argv) {
  Args a;
  for (const auto& o : cmd.options)
    if (!o.default_value.empty()) a.defaults_[o.name] = o.default_value;
  for (std::size_t i = 0; i < argv.size(); ++i) {
    const std::string& s = argv[i];
    if (s.size() > 2 && s.compare(0, 2, "--") == 0) {
      std::string name = s.substr(2), value;
      const auto eq = name.find('=');
      bool inline_value = false;
      if (eq != std::string::npos) {
        value = name.substr(eq + 1);
        name = name.substr(0, eq);
        inline_value = true;
      }
      const OptionSpec* spec = nullptr;
      for (const auto& o : cmd.options)
        if (o.name == name) spec = &o;
      if (!spec) throw UsageError("unknown option --" + name + " (see changedet " + cmd.name + " --help)");
      if (spec->value_name.empty()) {
        if (inline_value) throw UsageError("--" + name + " takes no value");
        a.values_[name] = "1";
      } else {
        if (!inline_value) {
          if (i + 1 >= argv.size()) throw UsageError("--" + name + " needs a value " + spec->value_name);
          value = argv[++i];
        }
        a.values_[name] = value;
      }
    } else {
      a.positional_.push_back(s);
    }
  }
  if (static_cast<int>(a.positional_.size()) != cmd.positional) {
    throw UsageError("changedet " + cmd.name + ": expected " + std::to_string(cmd.positional) +
                     " positional argument(s), got " + std::to_string(a.positional_.size()));
  }
  for (const auto& o : cmd.options)
    if (o.required && !a.has(o.name)) throw UsageError("changedet " + cmd.name + ": --" + o.name + " is required");
  return a;
}

std::string help_text(const Command& cmd) {
  std::string s = "usage: changedet " + cmd.name;
  for (const auto& p : cmd.positional_names) s += " " + p;
  s += " " + cmd.usage + "\n\n" + cmd.summary + "\n";
  if (!cmd.options.empty()) s += "\noptions:\n";
  for (const auto& o : cmd.options) {
    std::string left = "  --" + o.name + (o.value_name.empty() ? "" : " " + o.value_name);
    if (left.size() < 26) left.resize(26, ' ');
    s += left + " " + o.help;
    if (!o.default_value.empty()) s += " (default " + o.default_value + ")";
    if (o.required) s += " (required)";
    s += "\n";
  }
  s += "  --help                   this text\n";
  return s;
}

bool is_output_option(const OptionSpec& o) {
  return (o.name == "out" || o.name == "json" || o.name == "json-lines" || o.name == "overlay" || o.name == "save-map") &&
         o.value_name != "DIR";
}

void check_outputs(const Command& cmd, const Args& a) {
  for (const auto& o : cmd.options)
    if (is_output_option(o) && a.has(o.name) && a.get(o.name) != "-") check_writable(a.get(o.name));
}

std::string shared_data_dir() {
  if (const char* e = std::getenv("CHANGEDET_SHARED_DATA_DIR")) return e;
  std::error_code ec;
  const auto exe = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (!ec) return (exe.parent_path().parent_path() / ".." / "shared" / "data").lexically_normal().string();
  return "../shared/data";
}

Progress::Progress(std::string label, std::size_t total)
    : label_(std::move(label)), total_(total), tty_(::isatty(STDERR_FILENO) == 1) {}

Progress::~Progress() { finish(); }

void Progress::update(std::size_t done) {
  if (!tty_ || total_ == 0) return;
  const int pct = static_cast<int>(100.0 * std::min(done, total_) / total_);
  if (pct == last_percent_) return;
  last_percent_ = pct;
  const int width = 30, fill = pct * width / 100;
  std::fprintf(stderr, "\r%s [%s%s] %3d%% (%zu/%zu)", label_.c_str(), std::string(fill, '#').c_str(),
               std::string(width - fill, ' ').c_str(), pct, std::min(done, total_), total_);
  std::fflush(stderr);
}

void Progress::finish() {
  if (finished_) return;
  finished_ = true;
  if (tty_ && last_percent_ >= 0) std::fprintf(stderr, "\n");
}

}  // namespace changedet::cli

namespace {

void overview() {
  std::cout << "changedet " << changedet::version()
            << ": change detection under global viewpoint uncertainty\n\n"
               "usage: changedet <subcommand> [options]    (changedet <subcommand> --help)\n\n"
               "subcommands:\n";
  for (const auto& [name, c] : changedet::cli::commands()) {
    std::string left = "  " + name;
    if (left.size() < 16) left.resize(16, ' ');
    std::cout << left << " " << c.summary << "\n";
  }
}

}  // namespace

int main(int argc, char** argv) {
  using namespace changedet::cli;
  // OpenCV's own warnings would add lines to the one-line error of INTERFACES.md; its errors
  // reach us as exceptions.
  cv::utils::logging::setLogLevel(cv::utils::logging::LOG_LEVEL_ERROR);
  std::vector<std::string> args(argv + 1, argv + argc);
  if (args.empty() || args[0] == "--help" || args[0] == "-h" || args[0] == "help") {
    overview();
    return args.empty() ? 2 : 0;
  }
  if (args[0] == "--version") {
    std::cout << "changedet " << changedet::version() << "\n";
    return 0;
  }
  const auto& cmds = commands();
  const Command* cmd = nullptr;
  std::size_t used = 1;
  if (args.size() >= 2 && cmds.count(args[0] + " " + args[1])) {
    cmd = &cmds.at(args[0] + " " + args[1]);
    used = 2;
  } else if (cmds.count(args[0])) {
    cmd = &cmds.at(args[0]);
  }
  if (!cmd) {
    std::cerr << "changedet: unknown subcommand '" << args[0] << "' (see changedet --help)\n";
    return 2;
  }
  std::vector<std::string> rest(args.begin() + static_cast<long>(used), args.end());
  if (hands_to_scheduler(cmd->name, rest)) return hand_to_scheduler(cmd->name, rest);
  for (const auto& a : rest) {
    if (a == "--help" || a == "-h") {
      std::cout << help_text(*cmd);
      if (cmd->name == "evaluate" || cmd->name == "map build")
        std::cout << "  --scheduler ADDRESS      run on a Dask scheduler (python3 -m changedet.distributed; docs/scale.md)\n";
      return 0;
    }
  }
  try {
    const Args parsed = parse(*cmd, rest);
    check_outputs(*cmd, parsed);
    return cmd->run(parsed);
  } catch (const UsageError& e) {
    std::cerr << "changedet " << cmd->name << ": " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::string msg = e.what();
    for (auto& ch : msg)
      if (ch == '\n') ch = ' ';
    std::cerr << "changedet " << cmd->name << ": error: " << msg << "\n";
    return 1;
  }
}
