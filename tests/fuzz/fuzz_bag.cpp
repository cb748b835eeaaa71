// Fuzz target: ROS 1 bags (BagSequence through Sequence::Open, docs/bags.md).
//
// Input: the bytes of a bag file. The first byte picks the topic choice (bit 0: ask for
// "/camera/image_raw" instead of the bag's only image topic; bit 1: no poses), the rest is the
// file. Seeds: tests/fuzz/corpus/bag/ (tiny bags of every message kind and chunk compression,
// written by tests/python/bag_writer.py). Invariants of an accepted bag: frames 0..n-1 in
// non-decreasing finite time, finite poses, valid intrinsics; every image either loads as an
// 8-bit image of 1 or 3 channels (grey and colour) within check_image's limits, or is refused
// with an IoError.
#include <cmath>

#include <opencv2/imgcodecs.hpp>

#include "changedet/core.hpp"
#include "fuzz_util.hpp"

using namespace changedet;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  fuzz::clear_temp_dir();
  const std::string file = fuzz::write_temp_file("in.bag", data + 1, size - 1);
  SequenceOptions o;
  if (data[0] & 1) o.topic = "/camera/image_raw";
  if (data[0] & 2) o.pose_topic = "none";
  std::unique_ptr<Sequence> seq;
  if (!fuzz::accepts([&] { seq = Sequence::Open(file, o); })) return 0;
  fuzz::expect(seq->kind() == "bag", "a .bag file opened as another kind");
  double last = -INFINITY;
  for (std::size_t i = 0; i < seq->size(); ++i) {
    const Frame& f = seq->frame(i);
    fuzz::expect(f.index == static_cast<int>(i), "frame index differs from its position");
    fuzz::expect(std::isfinite(f.timestamp) && f.timestamp >= last, "bag frames not in finite time order");
    last = f.timestamp;
    if (f.pose) fuzz::expect(f.pose->finite(), "non-finite pose accepted");
  }
  if (const auto k = seq->intrinsics())
    fuzz::expect(k->valid() && std::isfinite(k->fx) && std::isfinite(k->cx), "invalid intrinsics accepted");
  for (std::size_t i = 0; i < seq->size() && i < 4; ++i) {
    for (const int flags : {cv::IMREAD_GRAYSCALE, cv::IMREAD_COLOR}) {
      cv::Mat img;
      if (!fuzz::accepts([&] { img = seq->load_image(i, flags); })) continue;
      fuzz::expect(!img.empty() && img.depth() == CV_8U && img.channels() == (flags == cv::IMREAD_COLOR ? 3 : 1),
                   "a loaded bag image is not 8-bit grey / BGR as asked");
      fuzz::expect(img.cols <= kMaxImageSide && img.rows <= kMaxImageSide, "a loaded bag image beyond the size limit");
    }
  }
  return 0;
}
