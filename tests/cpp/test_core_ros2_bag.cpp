// ROS 2 bags as a Sequence (Ros2BagSequence): the MCAP fixtures of tests/fixtures/ros2/, written
// once by @mcap/core under Node (scripts/fixtures/make_mcap.mjs, a writer independent of the
// reader), give the images, stamps, intrinsics and poses the script put in them, for every chunk
// compression and without a summary; .db3 bags written at test time by Python's sqlite3
// (tests/python/ros2_writer.py) give their folder's frames; damaged and ambiguous bags are refused.
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/core.hpp"
#include "reliability.hpp"
#include "test_util.hpp"

using namespace changedet;
namespace fs = std::filesystem;

namespace {

std::string fixture(const std::string& name) { return std::string(CHANGEDET_SOURCE_DIR) + "/tests/fixtures/ros2/" + name; }

// The pixels make_mcap.mjs wrote into frame i.
cv::Mat expected_mono(int i) {
  cv::Mat m(48, 64, CV_8UC1);
  for (int y = 0; y < 48; ++y)
    for (int x = 0; x < 64; ++x) m.at<std::uint8_t>(y, x) = static_cast<std::uint8_t>((x * 4 + y * 2 + i * 16) & 255);
  return m;
}
cv::Mat expected_bgr(int i) {
  cv::Mat m(48, 64, CV_8UC3);
  for (int y = 0; y < 48; ++y)
    for (int x = 0; x < 64; ++x) {
      const int v = (x * 4 + y * 2 + i * 16) & 255;
      m.at<cv::Vec3b>(y, x) = cv::Vec3b(static_cast<std::uint8_t>(v), static_cast<std::uint8_t>(255 - v),
                                        static_cast<std::uint8_t>((x * y + i) & 255));
    }
  return m;
}

bool same(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() && cv::norm(a, b, cv::NORM_INF) == 0;
}

// Frame i at 100.5 + i s between the poses at 100 + k: position (k, 2k, 0.5), rotation about z by
// 0.1 k, so interpolated (i + 0.5, 2i + 1, 0.5) and 0.1 i + 0.05.
void require_fixture_frames(const Sequence& seq, bool with_poses) {
  REQUIRE(seq.size() == 8);
  for (std::size_t i = 0; i < seq.size(); ++i) {
    const Frame& f = seq.frame(i);
    REQUIRE(f.index == static_cast<int>(i));
    REQUIRE(f.timestamp == Approx(100.5 + i).margin(1e-9));
    REQUIRE(bool(f.pose) == with_poses);
    if (!with_poses) continue;
    const Eigen::Vector3d c(i + 0.5, 2.0 * i + 1, 0.5);
    REQUIRE((f.pose->t - c).norm() < 1e-9);
    const Eigen::Matrix3d R = Eigen::AngleAxisd(0.1 * i + 0.05, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    REQUIRE((f.pose->R - R).norm() < 1e-9);
  }
}

void require_fixture_intrinsics(const Sequence& seq) {
  const auto k = seq.intrinsics();
  REQUIRE(k);
  REQUIRE((k->fx == 50 && k->fy == 51 && k->cx == 32 && k->cy == 24 && k->width == 64 && k->height == 48));
}

std::string copy_of(const std::string& name, const std::string& to) {
  const std::string dir = test::temp_dir("ros2_bag_bad");
  const std::string out = dir + "/" + to;
  fs::copy_file(fixture(name), out, fs::copy_options::overwrite_existing);
  return out;
}

std::vector<char> bytes_of(const std::string& file) {
  std::ifstream in(file, std::ios::binary);
  return std::vector<char>(std::istreambuf_iterator<char>(in), {});
}
void write_bytes(const std::string& file, const std::vector<char>& b) {
  std::ofstream(file, std::ios::binary).write(b.data(), static_cast<std::streamsize>(b.size()));
}

// Runs tests/python/ros2_writer.py write ARGS.
int write_bag(const std::string& args) {
  const std::string cmd = std::string(CHANGEDET_PYTHON) + " " + CHANGEDET_SOURCE_DIR +
                          "/tests/python/ros2_writer.py write " + args + " > /dev/null";
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

}  // namespace

TEST_CASE("Ros2BagSequence reads @mcap/core's uncompressed chunks through the summary", "[core][ros2_bag]") {
  const auto seq = Sequence::Open(fixture("plain.mcap"));
  REQUIRE(seq->kind() == "ros2_bag");
  const auto& bag = dynamic_cast<const Ros2BagSequence&>(*seq);
  REQUIRE(bag.storage() == "mcap");
  REQUIRE(bag.files() == std::vector<std::string>{fixture("plain.mcap")});
  REQUIRE(bag.topic() == "/camera/image_raw");
  REQUIRE(bag.message_type() == "sensor_msgs/msg/Image");
  REQUIRE(bag.pose_topic() == "/odom");
  REQUIRE(seq->path() == fixture("plain.mcap"));
  require_fixture_frames(*seq, true);
  require_fixture_intrinsics(*seq);
  for (int i = 0; i < 8; ++i) {
    REQUIRE(same(seq->load_image(i, cv::IMREAD_GRAYSCALE), expected_mono(i)));
    cv::Mat color;
    cv::cvtColor(expected_mono(i), color, cv::COLOR_GRAY2BGR);
    REQUIRE(same(seq->load_image(i), color));
  }
  REQUIRE(seq->has_poses());
  REQUIRE_THROWS_AS(seq->frame(8), std::invalid_argument);
  REQUIRE_THROWS_AS(seq->load_image(8), std::invalid_argument);
}

TEST_CASE("Ros2BagSequence reads zstd chunks, bgr8 and PoseStamped", "[core][ros2_bag]") {
  Ros2BagSequence seq(fixture("zstd.mcap"));
  REQUIRE(seq.pose_topic() == "/pose");
  require_fixture_frames(seq, true);
  require_fixture_intrinsics(seq);
  // Backwards too: each load decompresses the frame's chunk again.
  for (int i = 7; i >= 0; --i) REQUIRE(same(seq.load_image(i), expected_bgr(i)));
  cv::Mat grey;
  cv::cvtColor(expected_bgr(3), grey, cv::COLOR_BGR2GRAY);
  REQUIRE(same(seq.load_image(3, cv::IMREAD_GRAYSCALE), grey));
}

TEST_CASE("Ros2BagSequence reads lz4 chunks, CompressedImage and picks among image topics", "[core][ros2_bag]") {
  CHANGEDET_REJECTS_IO("Ros2BagSequence", "two image topics, no topic", Ros2BagSequence(fixture("lz4.mcap")),
                       "2 image topics, pick one with --topic");
  CHANGEDET_REJECTS_IO("Ros2BagSequence", "an unknown topic",
                       Ros2BagSequence(fixture("lz4.mcap"), SequenceOptions{"/nope", "", ""}),
                       "/nope is not a topic of the bag; image topics: /camera/image_raw (sensor_msgs/msg/Image, 8 "
                       "messages), /camera/image_raw/compressed (sensor_msgs/msg/CompressedImage, 8 messages)");
  CHANGEDET_REJECTS_IO("Ros2BagSequence", "a pose topic as the image topic",
                       Ros2BagSequence(fixture("lz4.mcap"), SequenceOptions{"/odom", "", ""}), "is not an image topic");
  SequenceOptions o;
  o.topic = "/camera/image_raw/compressed";
  Ros2BagSequence png(fixture("lz4.mcap"), o);
  REQUIRE(png.message_type() == "sensor_msgs/msg/CompressedImage");
  require_fixture_frames(png, true);
  require_fixture_intrinsics(png);  // /camera/camera_info: the namespace without /compressed
  for (int i = 0; i < 8; ++i) REQUIRE(same(png.load_image(i, cv::IMREAD_GRAYSCALE), expected_mono(i)));
  o.topic = "/camera/image_raw";
  o.pose_topic = "none";
  Ros2BagSequence raw(fixture("lz4.mcap"), o);
  require_fixture_frames(raw, false);
  REQUIRE(same(raw.load_image(5, cv::IMREAD_GRAYSCALE), expected_mono(5)));
  o.pose_topic = "/camera/camera_info";
  CHANGEDET_REJECTS_IO("Ros2BagSequence", "CameraInfo as the pose topic", Ros2BagSequence(fixture("lz4.mcap"), o),
                       "pose topics: /odom (nav_msgs/msg/Odometry, 10 messages)");
  o.pose_topic = "";
  o.camera_info_topic = "/left/camera_info";
  CHANGEDET_REJECTS_IO("Ros2BagSequence", "a missing CameraInfo topic", Ros2BagSequence(fixture("lz4.mcap"), o),
                       "/left/camera_info is not a sensor_msgs/CameraInfo topic");
}

TEST_CASE("Ros2BagSequence scans an MCAP without chunks or summary, and opens a rosbag2 folder", "[core][ros2_bag]") {
  const auto linear = Sequence::Open(fixture("linear.mcap"));
  require_fixture_frames(*linear, true);
  REQUIRE(!linear->intrinsics());
  REQUIRE(same(linear->load_image(6, cv::IMREAD_GRAYSCALE), expected_mono(6)));

  REQUIRE(Ros2BagSequence::Detect(fixture("folder")));
  REQUIRE(Ros2BagSequence::Detect(fixture("plain.mcap")));
  REQUIRE(!Ros2BagSequence::Detect(fixture("folder/metadata.yaml")));
  REQUIRE(!Ros2BagSequence::Detect(fixture("")));
  const auto folder = Sequence::Open(fixture("folder"));
  REQUIRE(folder->kind() == "ros2_bag");
  REQUIRE(dynamic_cast<const Ros2BagSequence&>(*folder).files() ==
          std::vector<std::string>{(fs::path(fixture("folder")) / "folder_0.mcap").string()});
  require_fixture_frames(*folder, true);
  require_fixture_intrinsics(*folder);
  REQUIRE(same(folder->load_image(2, cv::IMREAD_GRAYSCALE), expected_mono(2)));
}

TEST_CASE("Ros2BagSequence: a summary-less copy and an unfinished recording", "[core][ros2_bag][bad_input]") {
  // Cut inside the data section: no footer, so the records are scanned up to the last complete one.
  const std::string cut = copy_of("plain.mcap", "cut.mcap");
  std::vector<char> b = bytes_of(cut);
  b.resize(b.size() / 2);
  write_bytes(cut, b);
  Ros2BagSequence part(cut);
  REQUIRE(part.size() >= 1);
  REQUIRE(part.size() < 8);
  for (std::size_t i = 0; i < part.size(); ++i) REQUIRE(same(part.load_image(i, cv::IMREAD_GRAYSCALE), expected_mono(int(i))));
}

TEST_CASE("Ros2BagSequence refuses damaged MCAP files", "[core][ros2_bag][bad_input]") {
  const std::string text = test::temp_dir("ros2_bag_bad") + "/text.mcap";
  std::ofstream(text) << "not a bag at all\n";
  CHANGEDET_REJECTS_IO("Sequence::Open", "a .mcap file of text", Sequence::Open(text), "not an MCAP file");
  const std::string tiny = test::temp_dir("ros2_bag_bad") + "/tiny.mcap";
  write_bytes(tiny, {'\x89', 'M', 'C', 'A', 'P', '0', '\r', '\n'});
  CHANGEDET_REJECTS_IO("Sequence::Open", "the magic alone", Sequence::Open(tiny), "no header record");
  write_bytes(tiny, {'\x89', 'M', 'C', 'A', 'P', '1', '\r', '\n'});
  CHANGEDET_REJECTS_IO("Sequence::Open", "another format version", Sequence::Open(tiny), "unsupported MCAP version '1'");

  // The footer's summary start pointing past the footer.
  const std::string far = copy_of("plain.mcap", "far.mcap");
  std::vector<char> b = bytes_of(far);
  const std::size_t footer = b.size() - 8 - 29;
  REQUIRE(b[footer] == 0x02);
  for (int k = 0; k < 8; ++k) b[footer + 9 + k] = k == 7 ? 0x40 : 0;
  write_bytes(far, b);
  CHANGEDET_REJECTS_IO("Sequence::Open", "a summary start past the end", Sequence::Open(far), "summary start");

  // A flipped byte inside a zstd chunk: a zstd error or the chunk's CRC.
  const std::string flip = copy_of("zstd.mcap", "flip.mcap");
  b = bytes_of(flip);
  b[2000] = static_cast<char>(b[2000] ^ 0x5a);
  write_bytes(flip, b);
  CHANGEDET_REJECTS_IO("Sequence::Open", "a flipped byte in a zstd chunk", Sequence::Open(flip), "damaged");

  // An lz4 chunk declaring more uncompressed bytes than it holds.
  const std::string big = copy_of("lz4.mcap", "big.mcap");
  b = bytes_of(big);
  // A little-endian u64 of b.
  const auto u64_at = [&](std::size_t at) {
    std::uint64_t v = 0;
    for (int k = 7; k >= 0; --k) v = (v << 8) | static_cast<std::uint8_t>(b[at + k]);
    return v;
  };
  std::size_t chunk = 8;
  while (b[chunk] != 0x06) chunk += 9 + u64_at(chunk + 1);  // the first chunk record after the header
  b[chunk + 9 + 16 + 2] = static_cast<char>(b[chunk + 9 + 16 + 2] + 1);  // uncompressed size + 65536
  write_bytes(big, b);
  CHANGEDET_REJECTS_IO("Sequence::Open", "an lz4 chunk of a wrong uncompressed size",
                       Sequence::Open(big, SequenceOptions{"/camera/image_raw", "", ""}), "the chunk declares");

  // A message record of an uncompressed chunk (reached through its message index) declaring
  // 2^40 more bytes: refused from its chunk's size before a buffer is sized for it.
  const std::string longer = copy_of("plain.mcap", "longer.mcap");
  b = bytes_of(longer);
  chunk = 8;
  while (b[chunk] != 0x06) chunk += 9 + u64_at(chunk + 1);
  REQUIRE(b[chunk + 9 + 28] == 0);  // no compression name
  std::size_t message = chunk + 9 + 32 + 8;  // the chunk's first record
  while (b[message] != 0x05) message += 9 + u64_at(message + 1);
  b[message + 1 + 5] = static_cast<char>(b[message + 1 + 5] + 1);
  write_bytes(longer, b);
  CHANGEDET_REJECTS_IO("Sequence::Open", "a message record longer than its chunk", Sequence::Open(longer),
                       "runs past its chunk");
}

TEST_CASE("Ros2BagSequence reads rosbag2 .db3 files written by Python's sqlite3", "[core][ros2_bag]") {
  // A folder of 5 frames; the bag is written by tests/python/ros2_writer.py.
  const std::string dir = test::temp_dir("ros2_bag_db3");
  fs::create_directories(dir + "/seq/images");
  std::vector<Pose> poses;
  for (int i = 0; i < 5; ++i) {
    cv::Mat img(48, 64, CV_8UC3);
    for (int y = 0; y < img.rows; ++y)
      for (int x = 0; x < img.cols; ++x)
        img.at<cv::Vec3b>(y, x) = cv::Vec3b(static_cast<uchar>(3 * x + 10 * i), static_cast<uchar>(4 * y),
                                            static_cast<uchar>(128 + x - y));
    char file[32];
    std::snprintf(file, sizeof(file), "/seq/images/%06d.png", i);
    cv::imwrite(dir + file, img);
    poses.emplace_back(Eigen::AngleAxisd(0.1 * i, Eigen::Vector3d::UnitY()).toRotationMatrix(),
                       Eigen::Vector3d(0.5 * i, 0, 1.5 * i));
  }
  write_poses_file(dir + "/seq/poses.txt", poses);
  std::ofstream(dir + "/seq/calib.txt") << "60 61 31.5 23.5\n";
  REQUIRE(write_bag(dir + "/seq " + dir + "/run.db3 --encoding bgr8") == 0);
  REQUIRE(write_bag(dir + "/seq " + dir + "/run_bag --storage sqlite3 --encoding file") == 0);
  const SequenceFolder folder(dir + "/seq");
  for (const std::string& path : {dir + "/run.db3", dir + "/run_bag"}) {
    const auto seq = Sequence::Open(path);
    REQUIRE(seq->kind() == "ros2_bag");
    REQUIRE(dynamic_cast<const Ros2BagSequence&>(*seq).storage() == "sqlite3");
    REQUIRE(seq->size() == folder.size());
    const auto k = seq->intrinsics();
    REQUIRE((k && k->fx == 60 && k->fy == 61 && k->cx == 31.5 && k->cy == 23.5));
    for (std::size_t i = 0; i < seq->size(); ++i) {
      REQUIRE(seq->frame(i).timestamp == folder.frame(i).timestamp);
      REQUIRE(seq->frame(i).pose);
      REQUIRE((seq->frame(i).pose->matrix3x4() - folder.frame(i).pose->matrix3x4()).norm() < 1e-9);
      REQUIRE(same(seq->load_image(i), folder.load_image(i)));
    }
  }
  // SQLite refuses a damaged file; the reader refuses a database of another schema.
  std::vector<char> b = bytes_of(dir + "/run.db3");
  b.resize(b.size() / 3);
  write_bytes(dir + "/cut.db3", b);
  CHANGEDET_REJECTS_IO("Sequence::Open", "a .db3 cut to a third", Sequence::Open(dir + "/cut.db3"), "cut.db3");
}
