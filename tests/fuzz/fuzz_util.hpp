// Helpers shared by the fuzz targets (tests/fuzz/fuzz_<target>.cpp).
//
// Every target defines LLVMFuzzerTestOneInput. Built with CHANGEDET_BUILD_FUZZERS (clang),
// it is a libFuzzer program; in an ordinary build the same source is linked with
// replay_main.cpp and replays the corpus and regression files as a ctest test.
//
// The contract a target checks: our readers reject bad input with std::invalid_argument,
// std::runtime_error or changedet::IoError (a std::runtime_error). Anything else -- a crash,
// an ASan/UBSan report, any other exception, a broken invariant (fuzz::expect), a timeout,
// unbounded memory -- is a finding.
#pragma once

#include <cstddef>
#include <cstdint>
#include <exception>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size);
extern "C" int LLVMFuzzerInitialize(int* argc, char*** argv);  // defined in fuzz_util.cpp

namespace changedet::fuzz {

/// One-time setup of every target: OpenCV single-threaded (deterministic runs) and silent.
void init();

/// This process's private temp folder (created on first use under $TMPDIR or /tmp,
/// removed at exit). Targets write their input files only here.
const std::string& temp_dir();
/// Removes everything inside temp_dir() (the folder itself stays).
void clear_temp_dir();
/// Writes bytes to temp_dir()/name (name must not contain '/'); returns the full path.
std::string write_temp_file(const std::string& name, const void* data, std::size_t size);
std::string write_temp_file(const std::string& name, const std::string& text);

/// A broken invariant: prints what and aborts (a finding).
[[noreturn]] void fail(const std::string& what);
inline void expect(bool ok, const char* what) {
  if (!ok) fail(what);
}

/// Runs fn; our documented rejections (std::invalid_argument, std::runtime_error and so
/// changedet::IoError) return false; any other exception is reported and aborts.
template <typename Fn>
bool accepts(Fn&& fn) {
  try {
    fn();
    return true;
  } catch (const std::invalid_argument&) {
    return false;
  } catch (const std::runtime_error&) {
    return false;
  } catch (const std::exception& e) {
    fail(std::string("undocumented exception: ") + e.what());
  } catch (...) {
    fail("undocumented exception of unknown type");
  }
}

/// Splits a text input into named parts: a line "@@ name" starts part `name`, which holds
/// every following line up to the next "@@ " line. Text before the first marker is the part
/// named "". Used to fit several files of a dataset into one input.
std::vector<std::pair<std::string, std::string>> split_parts(const std::string& text);
/// Joins parts into that format (for the corpus generator).
std::string join_parts(const std::vector<std::pair<std::string, std::string>>& parts);

/// Map sections as a fuzzer-friendly list: repeated { u8 name length, name, u32 LE size,
/// payload }. Parsing is lenient: sizes are clamped to the bytes left, empty names skipped.
std::vector<std::pair<std::string, std::vector<std::uint8_t>>> parse_section_list(const std::uint8_t* data,
                                                                                   std::size_t size);
std::vector<std::uint8_t> make_section_list(
    const std::vector<std::pair<std::string, std::vector<std::uint8_t>>>& sections);

/// Recomputes the CRCs of a map file in place (header, table, and every section whose
/// table entry lies inside the file), so that mutated fields reach the parsers behind the
/// CRC checks. Leaves inputs without the magic or with an out-of-range table alone.
void repair_map_crcs(std::vector<std::uint8_t>& file);

}  // namespace changedet::fuzz
