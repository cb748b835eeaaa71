#include <filesystem>
#include <fstream>
#include <random>

#include "changedet/core.hpp"
#include "test_util.hpp"

using namespace changedet;
namespace fs = std::filesystem;

namespace {

std::vector<std::uint8_t> slurp(const std::string& p) {
  std::ifstream in(p, std::ios::binary);
  return std::vector<std::uint8_t>(std::istreambuf_iterator<char>(in), {});
}
void spit(const std::string& p, const std::vector<std::uint8_t>& b) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

MapFileWriter sample_writer() {
  MapFileWriter w;
  std::mt19937 rng(1);
  for (int s = 0; s < 4; ++s) {
    std::vector<std::uint8_t> b(100 + 37 * s);
    for (auto& x : b) x = static_cast<std::uint8_t>(rng());
    w.add_section("component" + std::to_string(s) + ".data", b);
  }
  w.add_section("empty", {});
  return w;
}

}  // namespace

TEST_CASE("crc32 matches the standard check value", "[core][map]") {
  const char* s = "123456789";
  REQUIRE(crc32(s, 9) == 0xCBF43926u);
  REQUIRE(crc32(s + 4, 5, crc32(s, 4)) == 0xCBF43926u);
}

TEST_CASE("crc32 equals the bitwise definition at every length, alignment and split", "[core][map]") {
  // The definition, one bit at a time (reflected IEEE 802.3 polynomial), against the
  // eight-bytes-a-step implementation.
  const auto bitwise = [](const std::uint8_t* p, std::size_t n, std::uint32_t crc) {
    crc = ~crc;
    for (std::size_t i = 0; i < n; ++i) {
      crc ^= p[i];
      for (int k = 0; k < 8; ++k) crc = (crc & 1) ? 0xEDB88320u ^ (crc >> 1) : crc >> 1;
    }
    return ~crc;
  };
  std::vector<std::uint8_t> buf(300);
  std::uint32_t x = 12345;
  for (auto& b : buf) b = static_cast<std::uint8_t>((x = x * 1103515245u + 12345u) >> 24);
  for (std::size_t start = 0; start < 9; ++start)
    for (std::size_t n = 0; start + n <= buf.size(); n += (n < 40 ? 1 : 37)) {
      INFO("start " << start << ", length " << n);
      const std::uint32_t want = bitwise(buf.data() + start, n, 0);
      REQUIRE(crc32(buf.data() + start, n) == want);
      const std::size_t half = n / 3;  // continuing a previous value
      REQUIRE(crc32(buf.data() + start + half, n - half, crc32(buf.data() + start, half)) == want);
    }
}

TEST_CASE("map file round-trips sections", "[core][map]") {
  const std::string dir = test::temp_dir("map_roundtrip");
  const std::string path = dir + "/a.map";
  const MapFileWriter w = sample_writer();
  w.write(path);
  MapFileReader r(path);
  REQUIRE(r.format_version() == MapFileWriter::kFormatVersion);
  REQUIRE(r.sections().size() == 5);
  REQUIRE(r.has_section("component2.data"));
  REQUIRE(r.read("component2.data").size() == 174);
  REQUIRE(r.read("empty").empty());
  REQUIRE(r.view("component0.data").size == 100);
  REQUIRE_NOTHROW(r.verify_all());
  REQUIRE_THROWS_WITH(r.read("nope"), Catch::Contains("a.map") && Catch::Contains("nope"));
  // No temp files left behind.
  int files = 0;
  for (const auto& e : fs::directory_iterator(dir)) {
    (void)e;
    ++files;
  }
  REQUIRE(files == 1);
}

TEST_CASE("map file: truncation at every section boundary is an error naming the file", "[core][map]") {
  const std::string dir = test::temp_dir("map_truncate");
  const std::string good = dir + "/good.map";
  sample_writer().write(good);
  const auto bytes = slurp(good);
  std::vector<std::uint64_t> cuts = {0, 7, 47, 48};
  {
    MapFileReader r(good);
    for (const auto& s : r.sections()) {
      cuts.push_back(s.offset);
      cuts.push_back(s.offset + s.size / 2);
      cuts.push_back(s.offset + s.size);
    }
  }
  cuts.push_back(bytes.size() - 1);
  for (std::uint64_t cut : cuts) {
    if (cut >= bytes.size()) continue;
    const std::string p = dir + "/cut.map";
    spit(p, std::vector<std::uint8_t>(bytes.begin(), bytes.begin() + static_cast<long>(cut)));
    INFO("truncated at " << cut);
    REQUIRE_THROWS_AS(MapFileReader(p), IoError);
    REQUIRE_THROWS_WITH(MapFileReader(p), Catch::Contains("cut.map"));
  }
}

TEST_CASE("map file: a flipped byte in any section is found and the section named", "[core][map]") {
  const std::string dir = test::temp_dir("map_flip");
  const std::string good = dir + "/good.map";
  sample_writer().write(good);
  const auto bytes = slurp(good);
  std::vector<MapSectionInfo> sections;
  {
    MapFileReader r(good);
    sections = r.sections();
  }
  for (const auto& s : sections) {
    if (s.size == 0) continue;
    for (std::uint64_t off : {s.offset, s.offset + s.size / 2, s.offset + s.size - 1}) {
      auto b = bytes;
      b[off] ^= 0x10;
      const std::string p = dir + "/flip.map";
      spit(p, b);
      MapFileReader r(p);  // the table is intact: opening works
      INFO("section " << s.name << " byte " << off);
      REQUIRE_THROWS_WITH(r.view(s.name), Catch::Contains("flip.map") && Catch::Contains(s.name));
      REQUIRE_THROWS_AS(r.verify_all(), IoError);
    }
  }
  // Header and table bytes.
  for (std::uint64_t off : {std::uint64_t(9), std::uint64_t(20), std::uint64_t(bytes.size() - 3)}) {
    auto b = bytes;
    b[off] ^= 0x01;
    spit(dir + "/flip.map", b);
    INFO("byte " << off);
    REQUIRE_THROWS_AS(MapFileReader(dir + "/flip.map"), IoError);
  }
}

TEST_CASE("map file: wrong magic, future version and non-files are refused", "[core][map]") {
  const std::string dir = test::temp_dir("map_bad");
  const std::string good = dir + "/good.map";
  sample_writer().write(good);
  auto b = slurp(good);
  auto m = b;
  m[0] = 'X';
  spit(dir + "/magic.map", m);
  REQUIRE_THROWS_WITH(MapFileReader(dir + "/magic.map"), Catch::Contains("magic"));
  // Future version with a consistent header CRC: a clear "not supported" error.
  auto v = b;
  v[8] = 99;
  const std::uint32_t c = crc32(v.data(), 40);
  for (int i = 0; i < 4; ++i) v[40 + i] = static_cast<std::uint8_t>(c >> (8 * i));
  spit(dir + "/future.map", v);
  REQUIRE_THROWS_WITH(MapFileReader(dir + "/future.map"), Catch::Contains("version 99"));
  REQUIRE_THROWS_WITH(MapFileReader(dir + "/missing.map"), Catch::Contains("missing.map"));
  REQUIRE_THROWS_AS(MapFileReader(dir), IoError);
}

TEST_CASE("map file: a failed save leaves the old file intact", "[core][map]") {
  const std::string dir = test::temp_dir("map_atomic");
  const std::string path = dir + "/m.map";
  sample_writer().write(path);
  const auto before = slurp(path);
  // Saving into a folder that does not exist fails cleanly.
  REQUIRE_THROWS_AS(sample_writer().write(dir + "/no/such/dir/m.map"), IoError);
  // Replacing with new content is all-or-nothing.
  MapFileWriter w2;
  w2.add_section("x", {1, 2, 3});
  w2.write(path);
  MapFileReader r(path);
  REQUIRE(r.sections().size() == 1);
  REQUIRE(slurp(path) != before);
  REQUIRE_THROWS_AS(MapFileWriter().add_section("", {}), std::invalid_argument);
}
