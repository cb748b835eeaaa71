// Crash-safe saves (issue #9): a child process saving a big map over an existing one is
// SIGKILLed in the middle of the write, at several offsets; the old map must stay intact
// (the same bytes, loadable), and the next save must leave no temp file behind.
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <random>
#include <thread>

#include "changedet/core.hpp"
#include "reliability.hpp"
#include "test_util.hpp"

using namespace changedet;
namespace fs = std::filesystem;

namespace {

std::vector<std::uint8_t> file_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<std::uint8_t>((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

// Temp files of `path` in its folder: <name>.tmp.*
std::vector<std::string> temps_of(const std::string& path) {
  std::vector<std::string> out;
  const fs::path p(path);
  const std::string prefix = p.filename().string() + ".tmp.";
  for (const auto& e : fs::directory_iterator(p.parent_path()))
    if (e.path().filename().string().rfind(prefix, 0) == 0) out.push_back(e.path().string());
  return out;
}

MapFileWriter map_with(std::size_t bytes, std::uint8_t seed) {
  MapFileWriter w;
  std::mt19937 rng(seed);
  const std::size_t parts = 4;
  for (std::size_t k = 0; k < parts; ++k) {
    std::vector<std::uint8_t> b(bytes / parts);
    for (auto& x : b) x = static_cast<std::uint8_t>(rng());
    w.add_section("part." + std::to_string(k), std::move(b));
  }
  return w;
}

bool pid_alive(pid_t pid) { return ::kill(pid, 0) == 0; }

}  // namespace

TEST_CASE("crash-safe save: SIGKILL in the middle of writing a map leaves the old one intact", "[core][crash]") {
  const std::string dir = test::temp_dir("crash_safe_save");
  const std::string path = dir + "/route.map";
  // The old map, and a new one large enough that its write takes a while.
  map_with(1 << 20, 1).write(path);
  const std::vector<std::uint8_t> old_bytes = file_bytes(path);
  const std::size_t new_size = 32u << 20;
  const MapFileWriter big = map_with(new_size, 2);

  std::mt19937 rng(9);
  int mid_write = 0, after_write = 0, completed = 0;
  const int kills = 10;
  for (int k = 0; k < kills; ++k) {
    // Kill once the temp file has grown past a random share of the new map's size.
    const double share = std::uniform_real_distribution<double>(0.02, 0.98)(rng);
    const std::uint64_t target = static_cast<std::uint64_t>(share * new_size);
    const pid_t child = ::fork();
    REQUIRE(child >= 0);
    if (child == 0) {
      try {
        big.write(path);
      } catch (...) {
        ::_exit(3);
      }
      ::_exit(0);
    }
    std::string temp;
    std::uint64_t seen = 0;
    bool exited = false;
    int status = 0;
    const auto t0 = std::chrono::steady_clock::now();
    while (true) {
      if (::waitpid(child, &status, WNOHANG) == child) {
        exited = true;
        break;
      }
      if (temp.empty()) {
        for (const auto& t : temps_of(path))
          if (t.find(".tmp." + std::to_string(child) + ".") != std::string::npos) temp = t;
      }
      struct stat st {};
      if (!temp.empty() && ::stat(temp.c_str(), &st) == 0) seen = static_cast<std::uint64_t>(st.st_size);
      if (seen >= target) break;
      if (std::chrono::steady_clock::now() - t0 > std::chrono::seconds(120)) FAIL("the writer made no progress in 120 s");
      std::this_thread::sleep_for(std::chrono::microseconds(200));
    }
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    if (!exited) {
      ::kill(child, SIGKILL);
      REQUIRE(::waitpid(child, &status, 0) == child);
    }
    const bool killed = WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL;
    const bool replaced = file_bytes(path) != old_bytes;
    INFO("kill " << k << ": target " << target << " bytes, temp had " << seen << ", killed " << killed);
    if (killed && !replaced) {
      // The old map: the same bytes, and every section's CRC checks.
      const MapFileReader r(path);
      r.verify_all();
      REQUIRE(r.sections().size() == 4);
      if (seen < new_size) ++mid_write;
      else ++after_write;  // temp complete (fsync or rename pending)
      // The killed writer's temp is the only one: the writer removed its predecessors'.
      const auto left = temps_of(path);
      REQUIRE(left.size() == 1);
      REQUIRE(left[0] == temp);
    } else {
      // The kill came after the rename (or never): the new map is whole.
      const MapFileReader r(path);
      r.verify_all();
      REQUIRE(r.info("part.0").size == new_size / 4);
      ++completed;
      map_with(1 << 20, 1).write(path);  // put the old map back for the next round
      REQUIRE(file_bytes(path) == old_bytes);
    }
    REQUIRE_FALSE(pid_alive(child));
    std::cout << "crash-safe save: kill " << k << " after " << ms << " ms with the temp file at " << seen << " of "
              << new_size << " bytes: " << (killed && !replaced ? "old map intact" : "new map complete") << std::endl;
  }
  std::cout << "crash-safe save: " << kills << " kills of a " << (new_size >> 20) << " MiB map write: " << mid_write
            << " mid-write, " << after_write << " with the temp complete, " << completed << " after the rename"
            << std::endl;
  // Most kills must land in the write itself, or the test did not test anything.
  REQUIRE(mid_write + after_write >= kills / 2);
  // One line for the table (the byte counts at each kill vary from run to run; they are above).
  test::tried("MapFileWriter::write",
              std::to_string(kills) + " SIGKILLs of a child saving a 32 MiB map over a 1 MiB one, at random points",
              "after every kill before the rename: the old map's bytes unchanged, every CRC checks, the killed "
              "writer's temp the only one left");
  // The last dead writer's temp is still there; the next save removes it and leaves none.
  REQUIRE_FALSE(temps_of(path).empty());
  const std::size_t stale = temps_of(path).size();
  map_with(1 << 16, 3).write(path);
  REQUIRE(temps_of(path).empty());
  MapFileReader(path).verify_all();
  test::tried("MapFileWriter::write", "the next save after " + std::to_string(stale) + " killed writers",
              "their temps removed, none left, the new map loads");
  test::fixed("A writer killed mid-save left its temp file (up to the map's size) behind for good: now the next "
              "write of that path removes the temps of writers whose pid is no running process");
}

TEST_CASE("crash-safe save: temps of running writers are kept", "[core][crash]") {
  const std::string dir = test::temp_dir("crash_safe_live");
  const std::string path = dir + "/m.map";
  // This process and its parent (ctest or the shell) are running; a child that has exited
  // (reaped) is not.
  const std::string mine = path + ".tmp." + std::to_string(::getpid()) + ".7.1";
  const std::string parent = path + ".tmp." + std::to_string(::getppid()) + ".0.0";
  const pid_t child = ::fork();
  REQUIRE(child >= 0);
  if (child == 0) ::_exit(0);
  REQUIRE(::waitpid(child, nullptr, 0) == child);
  const std::string dead = path + ".tmp." + std::to_string(child) + ".0.0";
  const std::string other = dir + "/other.map.tmp." + std::to_string(child) + ".0.0";
  const std::string not_a_pid = path + ".tmp.abc.0";
  for (const auto& f : {mine, parent, dead, other, not_a_pid}) std::ofstream(f) << "partial";
  REQUIRE(remove_stale_temp_files(path) == 1);
  REQUIRE(fs::exists(mine));
  REQUIRE(fs::exists(parent));
  REQUIRE_FALSE(fs::exists(dead));
  REQUIRE(fs::exists(other));      // another file's temp
  REQUIRE(fs::exists(not_a_pid));  // not a name the writer makes
  test::tried("remove_stale_temp_files", "temps of this process, its parent, a dead child, another file",
              "only the dead child's temp of this file removed");
}

TEST_CASE("check_writable refuses unwritable outputs and leaves nothing behind", "[core][crash]") {
  const std::string dir = test::temp_dir("check_writable");
  check_writable(dir + "/out.map");
  REQUIRE(fs::is_empty(dir));
  std::ofstream(dir + "/existing.json") << "keep";
  check_writable(dir + "/existing.json");
  REQUIRE(file_bytes(dir + "/existing.json").size() == 4);
  CHANGEDET_REJECTS_IO("check_writable", "path in a missing folder", check_writable(dir + "/no/such/out.map"), "no/such");
  CHANGEDET_REJECTS_IO("check_writable", "a folder", check_writable(dir), "folder");
  CHANGEDET_REJECTS_IO("check_writable", "empty path", check_writable(""), "empty");
  if (::geteuid() != 0) {
    fs::create_directories(dir + "/ro");
    fs::permissions(dir + "/ro", fs::perms::owner_read | fs::perms::owner_exec);
    CHANGEDET_REJECTS_IO("check_writable", "a read-only folder", check_writable(dir + "/ro/out.map"), "ro/out.map");
    fs::permissions(dir + "/ro", fs::perms::owner_all);
  }
  CHANGEDET_REJECTS_IO("check_writable", "a path under /proc", check_writable("/proc/changedet/out.map"), "/proc");
}
