// Fuzz target: rosbag2 SQLite files (.db3; Ros2BagSequence through Sequence::Open, docs/bags.md):
// the topics and messages tables as SQLite reads them, then the CDR messages.
//
// Input: an options byte (fuzz_bag_checks.hpp), then the file. Seeds: tests/fuzz/corpus/db3/
// (tests/python/ros2_writer.py `seeds db3`). Invariants of an accepted bag: fuzz_bag_checks.hpp.
#include "fuzz_bag_checks.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  changedet::fuzz::clear_temp_dir();
  changedet::fuzz::check_bag(changedet::fuzz::write_temp_file("in.db3", data + 1, size - 1), data[0], "ros2_bag");
  return 0;
}
