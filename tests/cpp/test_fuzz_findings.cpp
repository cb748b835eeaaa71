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
