// What the bad-input tests try, printed one line per input so that the reliability table of
// docs/reliability.md is made from CI's own output (scripts/reliability_table.py reads the
// ctest logs):
//   [tried] <entry point> | <input> | <outcome>
//   [fixed] <finding>            (after the checks of a fixed finding's regression test)
#pragma once

#include <catch2/catch.hpp>

#include <iostream>
#include <string>

namespace changedet::test {

// Long enough for any message; scripts/reliability_table.py shortens outcomes after writing
// run-specific paths the same way (so the rows of different trees compare equal).
inline std::string one_line(std::string s, std::size_t max = 600) {
  for (auto& c : s)
    if (c == '\n' || c == '|') c = ' ';
  if (s.size() > max) s = s.substr(0, max - 3) + "...";
  return s;
}

/// Records an input and what it gave (a documented behaviour, after the test checked it).
inline void tried(const std::string& entry, const std::string& input, const std::string& outcome) {
  std::cout << "[tried] " << entry << " | " << input << " | " << one_line(outcome) << std::endl;
}

/// Records that the test just checked the fix of a finding (listed in docs/reliability.md).
inline void fixed(const std::string& finding) { std::cout << "[fixed] " << one_line(finding, 600) << std::endl; }

/// Requires `f` to throw E (exactly this type or a subclass) with a message containing
/// `needle`, and records it. Any other exception (a cv::Exception leaking out, say) fails.
template <typename E, typename F>
void rejects(const char* error_name, const std::string& entry, const std::string& input, F&& f,
             const std::string& needle) {
  INFO(entry << " <- " << input);
  bool thrown = false;
  std::string msg;
  try {
    f();
  } catch (const E& e) {
    thrown = true;
    msg = e.what();
  }
  REQUIRE(thrown);
  INFO("message: " << msg);
  REQUIRE_THAT(msg, Catch::Contains(needle, Catch::CaseSensitive::No));
  tried(entry, input, std::string(error_name) + ": " + msg);
}

}  // namespace changedet::test

#define CHANGEDET_REJECTS_ARG(entry, input, expr, needle) \
  ::changedet::test::rejects<std::invalid_argument>("invalid_argument", entry, input, [&] { (void)(expr); }, needle)
#define CHANGEDET_REJECTS_IO(entry, input, expr, needle) \
  ::changedet::test::rejects<::changedet::IoError>("IoError", entry, input, [&] { (void)(expr); }, needle)
#define CHANGEDET_REJECTS_RUNTIME(entry, input, expr, needle) \
  ::changedet::test::rejects<std::runtime_error>("runtime_error", entry, input, [&] { (void)(expr); }, needle)
