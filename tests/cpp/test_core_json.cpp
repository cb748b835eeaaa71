#include <cmath>

#include "changedet/core.hpp"
#include "reliability.hpp"
#include "test_util.hpp"

using namespace changedet;

TEST_CASE("Json parses and dumps a tasks.json-like document", "[core][json]") {
  const std::string text = R"({"exclusion": 400, "tasks": [
      {"query": "query/000123.png", "query_frame": 1234, "changes": [[1.5, 2, 30, 40e0]]},
      {"query": "a\"b\u00e9", "query_frame": -1, "changes": [], "ok": true, "x": null}]})";
  const Json j = Json::parse(text, "tasks.json");
  REQUIRE(j.at("exclusion").as_int() == 400);
  const Json& t = j.at("tasks").at(0);
  REQUIRE(t.at("query").as_string() == "query/000123.png");
  REQUIRE(t.at("changes").at(0).at(3).as_number() == 40);
  REQUIRE(j.at("tasks").at(1).at("query").as_string() == "a\"b\xc3\xa9");
  REQUIRE(j.at("tasks").at(1).at("x").is_null());
  const Json back = Json::parse(j.dump(2));
  REQUIRE(back.dump() == j.dump());
  REQUIRE_THROWS_WITH(t.at("nope"), Catch::Contains("nope"));
  REQUIRE_THROWS_AS(t.at("query").as_number(), std::invalid_argument);
  REQUIRE_THROWS_AS(Json(1.5).as_int(), std::invalid_argument);
}

TEST_CASE("Json rejects malformed input with the source and offset", "[core][json]") {
  for (const char* bad : {"", "{", "[1,]", "{\"a\" 1}", "01", "1e", "\"abc", "[1] x", "nul", "\"\\ud800\"",
                          "{\"a\":1,}", "-", "[\"\x01\"]"}) {
    INFO(bad);
    REQUIRE_THROWS_AS(Json::parse(bad, "in.json"), IoError);
    REQUIRE_THROWS_WITH(Json::parse(bad, "in.json"), Catch::Contains("in.json"));
  }
  std::string deep(1000, '[');
  REQUIRE_THROWS_WITH(Json::parse(deep), Catch::Contains("deeper"));
}

TEST_CASE("Json writes non-finite numbers as null and builds objects in order", "[core][json]") {
  Json o = Json::object();
  o["b"] = 1;
  o["a"] = std::vector<double>{1, NAN};
  o["s"] = "x\ny";
  REQUIRE(o.dump() == R"({"b":1,"a":[1,null],"s":"x\ny"})");
  const std::string dir = test::temp_dir("json");
  o.write_file(dir + "/o.json");
  REQUIRE(Json::parse_file(dir + "/o.json").at("s").as_string() == "x\ny");
  REQUIRE_THROWS_AS(Json::parse_file(dir + "/none.json"), IoError);
}

TEST_CASE("Json dump writes numbers that parse back exactly (fuzz finding)", "[core][json]") {
  // Found by fuzz_json / fuzz_tasks: 9 significant digits lost 0.002171896879445522.
  for (double v : {0.002171896879445522, 1.0 / 3.0, 0.1, -2.5e15 - 0.5, 1e-300, 5e-324, 1.7976931348623157e308,
                   123456789.123456789, 4503599627370497.0}) {
    const std::string text = Json(v).dump();
    REQUIRE(Json::parse(text).as_number() == v);
  }
  // Numbers that 15 digits hold exactly stay short.
  REQUIRE(Json(0.1).dump() == "0.1");
  REQUIRE(Json(-12.75).dump() == "-12.75");
  REQUIRE(Json(std::vector<double>{0.25, 3}).dump() == "[0.25,3]");
  test::fixed("fuzz_json: Json::dump wrote 9 significant digits, so a dumped number could read back different; "
              "now the shortest of 15-17 digits that reads back exactly");
}
