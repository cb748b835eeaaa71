// Fuzz target: ROS 1 bags (BagSequence through Sequence::Open, docs/bags.md).
//
// Input: the bytes of a bag file. The first byte picks the topic choice (bit 0: ask for
// "/camera/image_raw" instead of the bag's only image topic; bit 1: no poses), the rest is the
// file. Seeds: tests/fuzz/corpus/bag/ (tiny bags of every message kind and chunk compression,
// written by tests/python/bag_writer.py). Invariants of an accepted bag: fuzz_bag_checks.hpp.
#include "fuzz_bag_checks.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  changedet::fuzz::clear_temp_dir();
  changedet::fuzz::check_bag(changedet::fuzz::write_temp_file("in.bag", data + 1, size - 1), data[0], "bag");
  return 0;
}
