// Fuzz target: ROS 2 MCAP files (Ros2BagSequence through Sequence::Open, docs/bags.md): records,
// chunks (uncompressed, zstd, lz4), the summary and message indexes, the linear scan, CDR messages.
//
// Input: an options byte (fuzz_bag_checks.hpp: bit 0 asks for "/camera/image_raw", bit 1 for no
// poses), then the file. Seeds: tests/fuzz/corpus/mcap/ (tiny bags of tests/python/ros2_writer.py
// `seeds mcap`: with and without summary, uncompressed and lz4, raw and PNG images, and a zstd
// one cut from tests/fixtures/ros2). Invariants of an accepted bag: fuzz_bag_checks.hpp.
#include "fuzz_bag_checks.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  changedet::fuzz::clear_temp_dir();
  changedet::fuzz::check_bag(changedet::fuzz::write_temp_file("in.mcap", data + 1, size - 1), data[0], "ros2_bag");
  return 0;
}
