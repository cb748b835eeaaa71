// Unit tests for what the fuzz targets of tests/fuzz found (docs/reliability_fuzzing.md).
// Each finding's input is also kept under tests/fuzz/regressions/<target>/ and replayed by
// the "fuzz-replay: <target>" tests.
#include <fstream>

#include "changedet/changedet.hpp"
#include "test_util.hpp"

using namespace changedet;

TEST_CASE("options files whose top level is not a mapping are an IoError, not an OpenCV assertion", "[fuzz]") {
  const std::string dir = test::temp_dir("fuzz_findings_options");
  std::ofstream(dir + "/scalar.yaml") << "%YAML:1.0\n---\njust a value\n";
  std::ofstream(dir + "/list.yaml") << "%YAML:1.0\n---\n- R\n- 5\n";
  std::ofstream(dir + "/list.json") << "[1, 2]\n";
  for (const char* f : {"/scalar.yaml", "/list.yaml", "/list.json"}) {
    INFO(f);
    REQUIRE_THROWS_AS(read_options_file(dir + f), IoError);
    REQUIRE_THROWS_AS(BolcfOptions::from_config_file(dir + f), IoError);
  }
  REQUIRE_THROWS_WITH(read_options_file(dir + "/list.yaml"), Catch::Contains("list.yaml") && Catch::Contains("mapping"));
  // An empty document sets nothing.
  std::ofstream(dir + "/empty.yaml") << "%YAML:1.0\n---\n";
  REQUIRE(read_options_file(dir + "/empty.yaml").localization.top_r == ChangeDetectorOptions().localization.top_r);
}

TEST_CASE("YAML files with a second document are refused before OpenCV's parser loops on them", "[fuzz]") {
  // Found by fuzz_options: OpenCV 4.6's YAML parser never returns on these 22 bytes.
  const std::string dir = test::temp_dir("fuzz_findings_yaml");
  std::ofstream(dir + "/hang1.yaml") << "%YAML:1.0\n -R\n---\n- 5\n";
  std::ofstream(dir + "/hang2.yaml") << "%YAML:1.0\nR: 5\n...\n- 5\n";
  std::ofstream(dir + "/two_docs.yaml") << "%YAML:1.0\n---\nR: 5\n---\nK: 4\n";
  for (const char* f : {"/hang1.yaml", "/hang2.yaml", "/two_docs.yaml"}) {
    INFO(f);
    REQUIRE_THROWS_WITH(read_options_file(dir + f), Catch::Contains(f + 1) && Catch::Contains("one YAML document"));
    REQUIRE_THROWS_AS(BolcfOptions::from_config_file(dir + f), IoError);
  }
  // One document, with its start and end markers and comments, reads as before.
  std::ofstream(dir + "/ok.yaml") << "%YAML:1.0\n---\n# comment\nR: 4\nbolcf:\n   grid_cols: 5\n...\n\n# end\n";
  REQUIRE(read_options_file(dir + "/ok.yaml").localization.top_r == 4);
  REQUIRE(read_options_file(dir + "/ok.yaml").bolcf.features.grid_cols == 5);
  // Not text, or too large, is refused with the file's name.
  std::ofstream(dir + "/nul.yaml") << std::string("%YAML:1.0\nR: 4\n\0", 16);
  REQUIRE_THROWS_WITH(open_file_storage(dir + "/nul.yaml", "options file"), Catch::Contains("NUL"));
  REQUIRE_THROWS_WITH(open_file_storage(dir + "/ok.yaml", "options file", 10), Catch::Contains("larger than 10"));
  REQUIRE_THROWS_AS(open_file_storage(dir + "/absent.yaml", "options file"), IoError);
}
