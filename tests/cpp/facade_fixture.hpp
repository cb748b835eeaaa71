// The small simulated loop and its map that the facade tests share (test_facade.cpp makes
// the same ones, with the same settings): rendered and built once under a file lock in
// <build>/test_tmp/facade_shared and reused by every test process. CHANGEDET_FACADE_SHARED_DIR
// points elsewhere (scripts/ci-tsan.sh passes the Release tree's cache to the TSan tree, whose
// instrumented build would take many minutes to make its own).
#pragma once

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

#include "changedet/changedet.hpp"
#include "changedet/sim.hpp"
#include "test_util.hpp"

namespace changedet::test {

class FileLock {
 public:
  explicit FileLock(const std::string& path) : fd_(::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644)) {
    if (fd_ >= 0) ::flock(fd_, LOCK_EX);
  }
  ~FileLock() {
    if (fd_ >= 0) ::close(fd_);
  }
  FileLock(const FileLock&) = delete;
  FileLock& operator=(const FileLock&) = delete;

 private:
  int fd_;
};

inline const std::string& facade_shared_root() {
  static const std::string root = [] {
    const char* env = std::getenv("CHANGEDET_FACADE_SHARED_DIR");
    const std::string r = env && *env ? std::string(env) : std::string(CHANGEDET_TEST_TMP_DIR) + "/facade_shared";
    std::filesystem::create_directories(r);
    return r;
  }();
  return root;
}

/// The loop dataset folder (320x240, ~1.6 laps, tasks with exclusion 60).
inline const std::string& facade_dataset() {
  static const std::string dir = [] {
    const std::string out = facade_shared_root() + "/loop";
    FileLock lock(facade_shared_root() + "/lock");
    if (!std::filesystem::exists(out + "/DONE")) {
      std::filesystem::remove_all(out);
      sim::Options o;
      o.width = 320;
      o.height = 240;
      o.fx = o.fy = 795.0 * 320 / 1024;
      o.fps = 5;
      o.exclusion = 60;
      o.task_step = 10;
      o.seed = 7;
      const sim::Simulator probe(o);
      o.frames = static_cast<int>(std::ceil(1.6 * probe.route_length() / (o.speed / o.fps)));
      sim::simulate(o, out);
      std::ofstream(out + "/DONE") << "ok\n";
    }
    return out;
  }();
  return dir;
}

inline ChangeDetectorOptions facade_small_options() {
  ChangeDetectorOptions o;
  o.motion_prior.database_size = 2000;
  o.motion_prior.rounds = 20;
  o.motion_prior.words = 300;
  o.bolcf.vocabulary.words = 4096;
  return o;
}

/// Path of the dataset's map file (built and saved on first use).
inline const std::string& facade_map_path() {
  static const std::string path = [] {
    const std::string& dir = facade_dataset();
    const std::string p = facade_shared_root() + "/loop.map";
    FileLock lock(facade_shared_root() + "/lock");
    if (std::filesystem::exists(p)) {
      try {
        // A map of an older build (unreadable, or calibrated by another scorer revision) is
        // built again.
        if (ChangeDetector::load(p).stale_calibration_revision() == 0) return p;
      } catch (const std::exception&) {
      }
    }
    ChangeDetector det(facade_small_options());
    det.build_map(*Sequence::Open(dir));
    det.save(p);
    return p;
  }();
  return path;
}

}  // namespace changedet::test
