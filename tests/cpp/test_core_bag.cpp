// ROS 1 bags as a Sequence (BagSequence): bags written at test time by Debian's python3-rosbag
// (tests/python/bag_writer.py, a writer independent of the reader) from a small folder give the
// folder's images, stamps, intrinsics and poses; damaged or ambiguous bags are refused.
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

const int kFrames = 6;

// A folder of kFrames smooth 64x48 colour images, poses.txt (a turning, moving camera) and calib.txt.
std::string make_folder(const std::string& name) {
  const std::string dir = test::temp_dir(name);
  fs::create_directories(dir + "/images");
  std::vector<Pose> poses;
  for (int i = 0; i < kFrames; ++i) {
    cv::Mat img(48, 64, CV_8UC3);
    for (int y = 0; y < img.rows; ++y)
      for (int x = 0; x < img.cols; ++x)
        img.at<cv::Vec3b>(y, x) = cv::Vec3b(static_cast<uchar>(3 * x + 10 * i), static_cast<uchar>(4 * y),
                                            static_cast<uchar>(128 + x - y));
    cv::circle(img, {10 + 7 * i, 24}, 6, cv::Scalar(250, 30, 90), -1);
    char file[32];
    std::snprintf(file, sizeof(file), "/images/%06d.png", i);
    cv::imwrite(dir + file, img);
    const Eigen::Matrix3d R = Eigen::AngleAxisd(0.1 * i, Eigen::Vector3d(0.2, 1, 0.1).normalized()).toRotationMatrix();
    poses.emplace_back(R, Eigen::Vector3d(0.5 * i, 0.02 * i * i, 1.5 * i));
  }
  write_poses_file(dir + "/poses.txt", poses);
  std::ofstream(dir + "/calib.txt") << "60 61 31.5 23.5\n";
  return dir;
}

// Runs bag_writer.py; 3 = python3-rosbag is absent (the caller skips).
int write_bag(const std::string& args) {
  const std::string cmd = std::string(CHANGEDET_PYTHON) + " " + CHANGEDET_SOURCE_DIR + "/tests/python/bag_writer.py write " +
                          args + " > /dev/null";
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

bool have_rosbag() {
  static const bool ok = [] {
    const std::string cmd = std::string(CHANGEDET_PYTHON) + " -c 'import rosbag, sensor_msgs.msg, nav_msgs.msg' 2>/dev/null";
    return std::system(cmd.c_str()) == 0;
  }();
  return ok;
}

#define CHANGEDET_REQUIRE_ROSBAG()                                                         \
  do {                                                                                     \
    if (!have_rosbag()) {                                                                  \
      WARN("skipped: python3-rosbag is not installed (bash scripts/install-deps.sh)");     \
      return;                                                                              \
    }                                                                                      \
  } while (0)

double mean_abs_diff(const cv::Mat& a, const cv::Mat& b) {
  REQUIRE(a.size() == b.size());
  REQUIRE(a.type() == b.type());
  cv::Mat d;
  cv::absdiff(a, b, d);
  return cv::mean(d.reshape(1))[0];
}

void require_same_frames(const Sequence& bag, const Sequence& folder) {
  REQUIRE(bag.size() == folder.size());
  for (std::size_t i = 0; i < bag.size(); ++i) {
    REQUIRE(bag.frame(i).index == static_cast<int>(i));
    REQUIRE(bag.frame(i).timestamp == folder.frame(i).timestamp);
    REQUIRE(bag.frame(i).pose.has_value());
    REQUIRE((bag.frame(i).pose->R - folder.frame(i).pose->R).norm() < 1e-9);
    REQUIRE((bag.frame(i).pose->t - folder.frame(i).pose->t).norm() < 1e-12);
  }
  REQUIRE(bag.intrinsics().has_value());
  const CameraIntrinsics k = *bag.intrinsics(), f = *folder.intrinsics();
  REQUIRE((k.fx == f.fx && k.fy == f.fy && k.cx == f.cx && k.cy == f.cy));
  REQUIRE((k.width == 64 && k.height == 48));
}

}  // namespace

TEST_CASE("BagSequence gives the folder's images, stamps, intrinsics and poses", "[core][bag]") {
  CHANGEDET_REQUIRE_ROSBAG();
  const std::string dir = make_folder("bag_roundtrip");
  const auto folder = Sequence::Open(dir);
  struct Case {
    const char* encoding;
    const char* compression;
    double max_color_diff;  // 0 = exact
    bool gray_exact;
  };
  for (const Case& c : {Case{"mono8", "none", -1, true}, Case{"bgr8", "none", 0, false}, Case{"rgb8", "lz4", 0, false},
                        Case{"bgra8", "bz2", 0, false}, Case{"mono16", "none", -1, true}, Case{"png", "none", 0, true},
                        Case{"png", "bz2", 0, true}, Case{"jpeg", "none", 4, false},
                        Case{"bayer_rggb8", "none", 6, false}}) {
    INFO(c.encoding << " " << c.compression);
    const std::string bag = dir + "/" + c.encoding + "_" + c.compression + ".bag";
    REQUIRE(write_bag(dir + " " + bag + " --encoding " + c.encoding + " --compression " + c.compression) == 0);
    const auto seq = Sequence::Open(bag);
    REQUIRE(seq->kind() == "bag");
    const auto& b = dynamic_cast<const BagSequence&>(*seq);
    REQUIRE(b.topic() == (std::string(c.encoding) == "png" || std::string(c.encoding) == "jpeg"
                              ? "/camera/image_raw/compressed" : "/camera/image_raw"));
    REQUIRE(b.pose_topic() == "/odom");
    require_same_frames(*seq, *folder);
    for (std::size_t i = 0; i < seq->size(); ++i) {
      const cv::Mat gray = seq->load_image(i, cv::IMREAD_GRAYSCALE);
      const cv::Mat color = seq->load_image(i, cv::IMREAD_COLOR);
      REQUIRE(gray.type() == CV_8UC1);
      REQUIRE(color.type() == CV_8UC3);
      const cv::Mat fgray = folder->load_image(i, cv::IMREAD_GRAYSCALE), fcolor = folder->load_image(i, cv::IMREAD_COLOR);
      if (c.gray_exact) REQUIRE(mean_abs_diff(gray, fgray) == 0);
      else REQUIRE(mean_abs_diff(gray, fgray) < 1 + c.max_color_diff);
      if (c.max_color_diff == 0) REQUIRE(mean_abs_diff(color, fcolor) == 0);
      else if (c.max_color_diff > 0) REQUIRE(mean_abs_diff(color, fcolor) < c.max_color_diff);
      else {
        cv::Mat gray3;
        cv::cvtColor(fgray, gray3, cv::COLOR_GRAY2BGR);
        REQUIRE(mean_abs_diff(color, gray3) == 0);
      }
    }
  }
}

TEST_CASE("BagSequence: PoseStamped, interpolation, out-of-order stamps, big-endian mono16", "[core][bag]") {
  CHANGEDET_REQUIRE_ROSBAG();
  const std::string dir = make_folder("bag_poses");
  const auto folder = Sequence::Open(dir);
  {
    REQUIRE(write_bag(dir + " " + dir + "/ps.bag --poses pose_stamped") == 0);
    require_same_frames(*Sequence::Open(dir + "/ps.bag"), *folder);
  }
  {
    // Image stamps i + 0.25 between the poses at i and i + 1: linear position, slerp rotation;
    // the last frame lies after the last pose and gets none.
    REQUIRE(write_bag(dir + " " + dir + "/mid.bag --stamp-offset 0.25") == 0);
    const auto seq = Sequence::Open(dir + "/mid.bag");
    REQUIRE(seq->size() == kFrames);
    for (int i = 0; i + 1 < kFrames; ++i) {
      REQUIRE(seq->frame(i).timestamp == Approx(i + 0.25).margin(1e-9));
      const Pose& a = *folder->frame(i).pose;
      const Pose& b = *folder->frame(i + 1).pose;
      const Pose& p = *seq->frame(i).pose;
      REQUIRE((p.t - (0.75 * a.t + 0.25 * b.t)).norm() < 1e-9);
      const Eigen::Quaterniond qa(a.R), qb(b.R);
      REQUIRE((p.R - qa.slerp(0.25, qb).toRotationMatrix()).norm() < 1e-9);
    }
    REQUIRE_FALSE(seq->frame(kFrames - 1).pose.has_value());
    REQUIRE_FALSE(seq->has_poses());
    test::tried("BagSequence", "image stamps after the last pose", "those frames have no pose (has_poses() false)");
  }
  {
    // Header stamps in reverse order of recording: frames come in stamp order.
    REQUIRE(write_bag(dir + " " + dir + "/rev.bag --reverse-stamps --poses none") == 0);
    const auto seq = Sequence::Open(dir + "/rev.bag");
    for (int i = 0; i < kFrames; ++i) {
      REQUIRE(seq->frame(i).timestamp == i);
      REQUIRE(mean_abs_diff(seq->load_image(i, cv::IMREAD_GRAYSCALE), folder->load_image(kFrames - 1 - i, cv::IMREAD_GRAYSCALE)) == 0);
    }
    test::tried("BagSequence", "header stamps out of record order", "frames sorted by header stamp");
  }
  {
    REQUIRE(write_bag(dir + " " + dir + "/be.bag --encoding mono16 --big-endian") == 0);
    const auto seq = Sequence::Open(dir + "/be.bag");
    REQUIRE(mean_abs_diff(seq->load_image(2, cv::IMREAD_GRAYSCALE), folder->load_image(2, cv::IMREAD_GRAYSCALE)) == 0);
  }
  {
    // A padded step is read row by row.
    REQUIRE(write_bag(dir + " " + dir + "/pad.bag --encoding bgr8 --step-pad 5") == 0);
    REQUIRE(mean_abs_diff(Sequence::Open(dir + "/pad.bag")->load_image(3), folder->load_image(3)) == 0);
  }
}

TEST_CASE("BagSequence refuses damaged, ambiguous and unsupported bags", "[core][bag][bad_input]") {
  CHANGEDET_REQUIRE_ROSBAG();
  const std::string dir = make_folder("bag_bad");
  REQUIRE(write_bag(dir + " " + dir + "/good.bag") == 0);
  const std::string good = dir + "/good.bag";
  std::vector<char> bytes;
  {
    std::ifstream in(good, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), {});
  }
  const auto write = [&](const std::string& name, std::size_t n) {
    std::ofstream(dir + "/" + name, std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(n));
    return dir + "/" + name;
  };
  for (const std::size_t n : {std::size_t(0), std::size_t(10), std::size_t(13), std::size_t(200), bytes.size() / 2,
                              bytes.size() - 1}) {
    CHANGEDET_REJECTS_IO("Sequence::Open (bag)", "a bag truncated to " + std::to_string(n) + " bytes",
                         Sequence::Open(write("cut" + std::to_string(n) + ".bag", n)), "bag");
  }
  {
    std::ofstream(dir + "/garbage.bag") << "this is not a bag at all, just text\n";
    CHANGEDET_REJECTS_IO("Sequence::Open (bag)", "a text file named .bag", Sequence::Open(dir + "/garbage.bag"),
                         "not a ROS bag");
  }
  {
    // Every byte after the format line flipped in turn would take long; flip a spread of them.
    int refused = 0, accepted = 0;
    for (std::size_t at = 13; at < bytes.size(); at += bytes.size() / 97) {
      std::vector<char> b = bytes;
      b[at] = static_cast<char>(b[at] ^ 0x5A);
      std::ofstream(dir + "/flip.bag", std::ios::binary).write(b.data(), static_cast<std::streamsize>(b.size()));
      try {
        const auto seq = Sequence::Open(dir + "/flip.bag");
        for (std::size_t i = 0; i < seq->size(); ++i) {
          try {
            seq->load_image(i);
          } catch (const IoError&) {
          }
        }
        ++accepted;
      } catch (const IoError&) {
        ++refused;
      }
    }
    REQUIRE(refused > 0);
    test::tried("Sequence::Open (bag)", "single flipped bytes", std::to_string(refused) + " refused (IoError), " +
                                                                     std::to_string(accepted) + " opened, no crash");
  }
  // fuzz_bag finding: rosbag skips an index entry at time 0 and prints an error on stderr.
  REQUIRE(write_bag(dir + " " + dir + "/zero.bag --zero-record-time --poses none") == 0);
  CHANGEDET_REJECTS_IO("Sequence::Open (bag)", "a message recorded at time 0", Sequence::Open(dir + "/zero.bag"),
                       "invalid time 0 s 0 ns");
  test::fixed("fuzz_bag: an index entry at time 0 made rosbag print an error and skip the message");
  REQUIRE(write_bag(dir + " " + dir + "/noimg.bag --no-images") == 0);
  CHANGEDET_REJECTS_IO("Sequence::Open (bag)", "a bag without image topics", Sequence::Open(dir + "/noimg.bag"),
                       "no image topic");
  REQUIRE_THROWS_WITH(Sequence::Open(dir + "/noimg.bag"), Catch::Contains("/odom (nav_msgs/Odometry, 6 messages)"));

  REQUIRE(write_bag(dir + " " + dir + "/two.bag --extra-image-topic /left/image_raw") == 0);
  CHANGEDET_REJECTS_IO("Sequence::Open (bag)", "two image topics and no topic", Sequence::Open(dir + "/two.bag"),
                       "2 image topics");
  REQUIRE_THROWS_WITH(Sequence::Open(dir + "/two.bag"),
                      Catch::Contains("/camera/image_raw (sensor_msgs/Image, 6 messages)") &&
                          Catch::Contains("/left/image_raw (sensor_msgs/Image, 6 messages)") && Catch::Contains("--topic"));
  SequenceOptions o;
  o.topic = "/left/image_raw";
  const auto left = Sequence::Open(dir + "/two.bag", o);
  REQUIRE(left->size() == kFrames);
  REQUIRE_FALSE(left->intrinsics().has_value());  // no /left/camera_info
  o.topic = "/right/image_raw";
  CHANGEDET_REJECTS_IO("Sequence::Open (bag)", "an unknown topic", Sequence::Open(dir + "/two.bag", o),
                       "is not a topic of the bag");
  o.topic = "/odom";
  CHANGEDET_REJECTS_IO("Sequence::Open (bag)", "a pose topic as the image topic", Sequence::Open(dir + "/two.bag", o),
                       "not an image topic");
  o = {};
  o.topic = "/camera/image_raw";
  CHANGEDET_REJECTS_ARG("Sequence::Open", "a topic for a folder", Sequence::Open(dir, o), "for ROS bags");

  REQUIRE(write_bag(dir + " " + dir + "/enc.bag --encoding 32FC1") == 0);
  const auto enc = Sequence::Open(dir + "/enc.bag");
  CHANGEDET_REJECTS_IO("BagSequence::load_image", "encoding 32FC1", enc->load_image(0), "unsupported image encoding '32FC1'");

  REQUIRE(write_bag(dir + " " + dir + "/step.bag --encoding bgr8 --step 100") == 0);
  CHANGEDET_REJECTS_IO("BagSequence::load_image", "step 100 for a 64-pixel bgr8 row", Sequence::Open(dir + "/step.bag")->load_image(0),
                       "step 100 is less than");
  REQUIRE(write_bag(dir + " " + dir + "/long.bag --encoding mono8 --step 80") == 0);
  CHANGEDET_REJECTS_IO("BagSequence::load_image", "step x height beyond the data", Sequence::Open(dir + "/long.bag")->load_image(0),
                       "data bytes for 48 rows of step 80");
  // An unreadable frame can be skipped like an unreadable file.
  const ReadableFrames readable(*enc);
  REQUIRE(readable.size() == 0);
  REQUIRE(readable.skipped().size() == kFrames);
  REQUIRE_THAT(readable.skipped()[0].error, Catch::Contains("message 0"));
}
