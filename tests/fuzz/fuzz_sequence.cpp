// Fuzz target: the sequence readers (INTERFACES.md sequence folder, KITTI odometry layout,
// Malaga Urban extract) through Sequence::Open.
//
// Input: text split into files by "@@ <part>" lines (fuzz::split_parts):
//   @@ layout     first line: folder | kitti | kitti_l | malaga | malaga_sub
//   @@ images     image file names, one a line (sanitised; each file is a tiny valid PNG,
//                 image decoding itself is OpenCV's and not fuzzed here)
//   @@ poses.txt  @@ calib.txt  @@ times.txt  @@ gps   the text files of the layout
// The target builds the folder in its temp dir and opens it. Invariants of an accepted
// sequence: frames are numbered 0..n-1 with finite time stamps (increasing for Malaga),
// poses are finite, intrinsics valid, the path length is a non-negative number.
#include <cmath>
#include <filesystem>

#include <opencv2/imgcodecs.hpp>

#include "changedet/core.hpp"
#include "fuzz_util.hpp"

namespace {

using namespace changedet;
namespace fs = std::filesystem;

std::string first_line(const std::string& s) {
  std::string l = s.substr(0, s.find('\n'));
  while (!l.empty() && (l.back() == '\r' || l.back() == ' ')) l.pop_back();
  return l;
}

// File names from the "images" part: [A-Za-z0-9._-] only, at most 200 bytes, 64 files.
std::vector<std::string> image_names(const std::string& text) {
  std::vector<std::string> out;
  std::size_t pos = 0;
  while (pos < text.size() && out.size() < 64) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    std::string n;
    for (std::size_t i = pos; i < end && n.size() < 200; ++i) {
      const char c = text[i];
      if ((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' || c == '_' || c == '-')
        n += c;
    }
    if (!n.empty() && n != "." && n != "..") out.push_back(n);
    pos = end + 1;
  }
  return out;
}

const std::vector<std::uint8_t>& tiny_png() {
  static const std::vector<std::uint8_t> png = [] {
    std::vector<std::uint8_t> b;
    cv::imencode(".png", cv::Mat(6, 8, CV_8U, cv::Scalar(90)), b);
    return b;
  }();
  return png;
}

void write(const fs::path& p, const std::string& text) {
  const fs::path rel = fs::relative(p, fuzz::temp_dir());
  fs::create_directories(p.parent_path());
  std::FILE* f = std::fopen(p.c_str(), "wb");
  if (!f) fuzz::fail("cannot write " + rel.string());
  std::fwrite(text.data(), 1, text.size(), f);
  std::fclose(f);
}

void check(const Sequence& s) {
  double last_time = -INFINITY;
  for (std::size_t i = 0; i < s.size(); ++i) {
    const Frame& f = s.frame(i);
    fuzz::expect(f.index == static_cast<int>(i), "frame index differs from its position");
    fuzz::expect(std::isfinite(f.timestamp), "non-finite time stamp");
    if (s.kind() == "malaga") fuzz::expect(f.timestamp >= last_time, "Malaga frames not in time order");
    last_time = f.timestamp;
    if (f.pose) fuzz::expect(f.pose->finite(), "non-finite pose accepted");
  }
  if (const auto k = s.intrinsics()) {
    fuzz::expect(k->valid() && std::isfinite(k->fx) && std::isfinite(k->fy) && std::isfinite(k->cx) &&
                     std::isfinite(k->cy) && k->width >= 0 && k->height >= 0,
                 "invalid intrinsics accepted");
  }
  const double len = s.path_length();
  fuzz::expect(!std::isnan(len) && len >= 0, "path length is NaN or negative");
  s.has_poses();
  if (!s.empty()) fuzz::accepts([&] { s.load_image(0, 0); });
  bool threw = false;
  try {
    s.frame(s.size());
  } catch (const std::invalid_argument&) {
    threw = true;
  }
  fuzz::expect(threw, "frame(size()) did not throw");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  fuzz::clear_temp_dir();
  const fs::path root = fs::path(fuzz::temp_dir()) / "seq";
  fs::create_directories(root);
  std::string layout = "folder", images;
  std::vector<std::pair<std::string, std::string>> files;  // (name in the layout, text)
  for (const auto& [name, body] : fuzz::split_parts(std::string(reinterpret_cast<const char*>(data), size))) {
    if (name == "layout") layout = first_line(body);
    else if (name == "images") images += body;
    else if (name == "poses.txt" || name == "calib.txt" || name == "times.txt" || name == "gps") files.emplace_back(name, body);
  }
  fs::path image_dir;
  if (layout == "folder") image_dir = root / "images";
  else if (layout == "kitti") image_dir = root / "image_0";
  else if (layout == "kitti_l") image_dir = root / "image_l";
  else if (layout == "malaga") image_dir = root;
  else if (layout == "malaga_sub") image_dir = root / "extract_Images";
  else return 0;
  fs::create_directories(image_dir);
  const auto& png = tiny_png();
  for (const std::string& n : image_names(images)) write(image_dir / n, std::string(png.begin(), png.end()));
  for (const auto& [name, body] : files) write(root / (name == "gps" ? "extract_GPS.txt" : name), body);

  std::unique_ptr<Sequence> seq;
  if (!fuzz::accepts([&] { seq = Sequence::Open(root.string()); })) return 0;
  check(*seq);
  return 0;
}
