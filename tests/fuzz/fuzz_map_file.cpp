// Fuzz target: the map container (MapFileReader: header, section table, CRCs, views).
//
// Input: a map file's bytes. Each input is opened twice: as it is (random bytes mostly die
// at the magic or a CRC), and with every CRC recomputed (fuzz::repair_map_crcs), so that
// mutated header fields and table entries reach the bounds checks behind the CRCs.
// Invariants of an accepted file: every section lies inside the file, view() and read()
// agree with the table, names are unique, and an absent name is an IoError.
#include <cstring>
#include <set>

#include "changedet/core.hpp"
#include "fuzz_util.hpp"

namespace {

using namespace changedet;

void check_open(const std::string& path, std::size_t file_size) {
  MapFileReader r(path);
  fuzz::expect(r.file_size() == file_size, "file_size() differs from the file's size");
  fuzz::expect(r.format_version() >= 1 && r.format_version() <= MapFileWriter::kFormatVersion,
               "accepted an unsupported format version");
  std::set<std::string> names;
  for (const MapSectionInfo& s : r.sections()) {
    fuzz::expect(names.insert(s.name).second, "duplicate section name accepted");
    fuzz::expect(s.offset <= file_size && s.size <= file_size - s.offset, "section outside the file accepted");
    fuzz::expect(r.has_section(s.name), "has_section() false for a listed section");
    fuzz::expect(&r.info(s.name) == &s || r.info(s.name).offset == s.offset, "info() disagrees with sections()");
    // A section with a bad CRC is rejected (IoError); a good one gives its exact bytes.
    if (fuzz::accepts([&] {
          const MapFileReader::View v = r.view(s.name);
          fuzz::expect(v.size == s.size, "view size differs from the table");
          const std::vector<std::uint8_t> copy = r.read(s.name);
          fuzz::expect(copy.size() == v.size && (v.size == 0 || std::memcmp(copy.data(), v.data, v.size) == 0),
                       "read() differs from view()");
          fuzz::expect(crc32(v.data, v.size) == s.crc, "view() returned bytes whose CRC does not match");
        })) {
      // A second view is served from the verified cache: same bytes.
      const MapFileReader::View v2 = r.view(s.name);
      fuzz::expect(v2.size == s.size, "second view differs");
    }
  }
  // A name the file does not have: libFuzzer reads this string's comparisons and writes it
  // into inputs (CI run of 0afef69 found a map with a section of exactly this name).
  std::string absent("\x01no such section", 16);
  while (names.count(absent)) absent += '~';
  bool threw = false;
  try {
    r.view(absent);
  } catch (const IoError&) {
    threw = true;
  }
  fuzz::expect(threw, "view() of an absent section did not throw IoError");
  fuzz::accepts([&] { r.verify_all(); });
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  fuzz::clear_temp_dir();
  const std::string raw = fuzz::write_temp_file("raw.map", data, size);
  fuzz::accepts([&] { check_open(raw, size); });

  std::vector<std::uint8_t> fixed(data, data + size);
  fuzz::repair_map_crcs(fixed);
  const std::string repaired = fuzz::write_temp_file("repaired.map", fixed.data(), fixed.size());
  fuzz::accepts([&] { check_open(repaired, fixed.size()); });
  return 0;
}
