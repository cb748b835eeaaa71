// The invariants of an opened ROS bag, ROS 1 (fuzz_bag) or ROS 2 (fuzz_mcap, fuzz_db3): frames
// 0..n-1 in non-decreasing finite time, finite poses, valid intrinsics; every image (of the first
// four) either loads as an 8-bit grey or BGR image within check_image's limits, as asked, or is
// refused with an IoError.
#pragma once

#include <cmath>
#include <string>

#include <opencv2/imgcodecs.hpp>

#include "changedet/core.hpp"
#include "fuzz_util.hpp"

namespace changedet::fuzz {

/// Opens `file` with the fuzz input's option byte (bit 0: ask for "/camera/image_raw" instead of
/// the bag's only image topic; bit 1: no poses) and checks the invariants when it opens.
inline void check_bag(const std::string& file, std::uint8_t options, const char* kind) {
  SequenceOptions o;
  if (options & 1) o.topic = "/camera/image_raw";
  if (options & 2) o.pose_topic = "none";
  std::unique_ptr<Sequence> seq;
  if (!accepts([&] { seq = Sequence::Open(file, o); })) return;
  expect(seq->kind() == kind, "a bag opened as another kind");
  double last = -INFINITY;
  for (std::size_t i = 0; i < seq->size(); ++i) {
    const Frame& f = seq->frame(i);
    expect(f.index == static_cast<int>(i), "frame index differs from its position");
    expect(std::isfinite(f.timestamp) && f.timestamp >= last, "bag frames not in finite time order");
    last = f.timestamp;
    if (f.pose) expect(f.pose->finite(), "non-finite pose accepted");
  }
  if (const auto k = seq->intrinsics())
    expect(k->valid() && std::isfinite(k->fx) && std::isfinite(k->cx), "invalid intrinsics accepted");
  for (std::size_t i = 0; i < seq->size() && i < 4; ++i) {
    for (const int flags : {cv::IMREAD_GRAYSCALE, cv::IMREAD_COLOR}) {
      cv::Mat img;
      if (!accepts([&] { img = seq->load_image(i, flags); })) continue;
      expect(!img.empty() && img.depth() == CV_8U && img.channels() == (flags == cv::IMREAD_COLOR ? 3 : 1),
             "a loaded bag image is not 8-bit grey / BGR as asked");
      expect(img.cols <= kMaxImageSide && img.rows <= kMaxImageSide, "a loaded bag image beyond the size limit");
    }
  }
}

}  // namespace changedet::fuzz
