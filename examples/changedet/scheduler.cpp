// `changedet evaluate --scheduler ADDRESS ...` and `changedet map build --scheduler ADDRESS ...`:
// the work goes to a running Dask scheduler through the Python package changedet.distributed
// (docs/scale.md). The program replaces itself with `python3 -c <launcher> <command> <args>`, so
// the exit code and the one-line errors are the Python side's.
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <unistd.h>

#include "cli.hpp"

#ifndef CHANGEDET_PYTHON_EXECUTABLE
#define CHANGEDET_PYTHON_EXECUTABLE "/usr/bin/python3"
#endif

namespace changedet::cli {

bool hands_to_scheduler(const std::string& command, const std::vector<std::string>& args) {
  if (command != "evaluate" && command != "map build") return false;
  for (const auto& a : args)
    if (a == "--scheduler" || a.rfind("--scheduler=", 0) == 0) return true;
  return false;
}

namespace {

// The folder holding the changedet package that belongs to this program: build/python in a
// build tree, <prefix>/lib/python3/dist-packages when installed; "" when neither has it.
std::string python_package_dir() {
  std::error_code ec;
  const auto exe = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (ec) return {};
  for (const auto& dir : {exe.parent_path() / "python", exe.parent_path() / ".." / "lib" / "python3" / "dist-packages"})
    if (std::filesystem::exists(dir / "changedet" / "distributed.py", ec)) return dir.lexically_normal().string();
  return {};
}

const char* kLauncher =
    "import sys\n"
    "name = 'changedet ' + ' '.join(sys.argv[1:3] if sys.argv[1] == 'map' else sys.argv[1:2])\n"
    "try:\n"
    "    import changedet.distributed as d\n"
    "except ImportError as e:\n"
    "    sys.exit(f'{name}: --scheduler needs the Python package changedet.distributed ({e}); see docs/scale.md')\n"
    "sys.exit(d.main(sys.argv[1:]))\n";

}  // namespace

int hand_to_scheduler(const std::string& command, const std::vector<std::string>& args) {
  const char* env = std::getenv("CHANGEDET_PYTHON");
  const std::string python = env && *env ? env : CHANGEDET_PYTHON_EXECUTABLE;
  const std::string package = python_package_dir();
  if (!package.empty()) {
    const char* old = std::getenv("PYTHONPATH");
    const std::string path = old && *old ? package + ":" + old : package;
    ::setenv("PYTHONPATH", path.c_str(), 1);
  }
  std::vector<std::string> words{python, "-c", kLauncher};
  for (std::size_t start = 0, space; start <= command.size(); start = space + 1) {  // "map build" -> map, build
    space = command.find(' ', start);
    if (space == std::string::npos) space = command.size();
    words.push_back(command.substr(start, space - start));
  }
  words.insert(words.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& w : words) argv.push_back(w.data());
  argv.push_back(nullptr);
  ::execv(python.c_str(), argv.data());
  std::cerr << "changedet " << command << ": --scheduler needs Python (" << python << "): " << std::strerror(errno)
            << " (set CHANGEDET_PYTHON)\n";
  return 1;
}

}  // namespace changedet::cli
