#include <filesystem>
#include <fstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include "changedet/core.hpp"
#include "test_util.hpp"

using namespace changedet;
namespace fs = std::filesystem;

TEST_CASE("KITTI mini sequence 2 reads as 51 frames with poses and P0 intrinsics", "[core][sequence][real]") {
  const std::string dir = test::shared_data("kitti-vo-mini/KITTI_sequence_2");
  CHANGEDET_REQUIRE_DATA(dir);
  const auto seq = Sequence::Open(dir);
  REQUIRE(seq->kind() == "kitti");
  REQUIRE(seq->size() == 51);
  REQUIRE(seq->has_poses());
  REQUIRE(seq->intrinsics());
  REQUIRE(seq->intrinsics()->fx == Approx(718.856));
  REQUIRE(seq->intrinsics()->cx == Approx(607.1928));
  REQUIRE(seq->intrinsics()->width == 1241);
  REQUIRE(seq->path_length() == Approx(51.8).margin(1.0));
  const cv::Mat img = seq->load_image(10, cv::IMREAD_GRAYSCALE);
  REQUIRE(img.cols == 1241);
  REQUIRE(img.rows == 376);
  REQUIRE(seq->frame(50).pose->t.x() == Approx(40.0).margin(0.5));
  REQUIRE_THROWS_AS(seq->frame(51), std::invalid_argument);
}

TEST_CASE("sequence folder: images, poses.txt and calib.txt, loaded lazily", "[core][sequence]") {
  const std::string dir = test::temp_dir("seq_folder");
  fs::create_directories(dir + "/images");
  std::vector<Pose> poses;
  for (int i = 0; i < 5; ++i) {
    cv::Mat img(48, 64, CV_8UC3, cv::Scalar(i * 40, 0, 0));
    cv::imwrite(dir + "/images/" + cv::format("%06d.png", i), img);
    poses.emplace_back(Eigen::Matrix3d::Identity(), Eigen::Vector3d(0, 0, 2.0 * i));
  }
  write_poses_file(dir + "/poses.txt", poses);
  std::ofstream(dir + "/calib.txt") << "50 51 32 24\n";
  const auto seq = Sequence::Open(dir);
  REQUIRE(seq->kind() == "folder");
  REQUIRE(seq->size() == 5);
  REQUIRE(seq->path_length() == Approx(8.0));
  REQUIRE(seq->intrinsics()->fy == Approx(51));
  REQUIRE(seq->intrinsics()->width == 64);
  REQUIRE(seq->load_image(3).at<cv::Vec3b>(0, 0)[0] == 120);

  SECTION("a deleted image is an IoError naming the file") {
    fs::remove(dir + "/images/000002.png");
    REQUIRE_THROWS_WITH(seq->load_image(2), Catch::Contains("000002.png"));
  }
  SECTION("pose count must match the image count") {
    poses.pop_back();
    write_poses_file(dir + "/poses.txt", poses);
    REQUIRE_THROWS_WITH(Sequence::Open(dir), Catch::Contains("poses.txt"));
  }
  SECTION("a malformed poses line names file and line") {
    std::ofstream(dir + "/poses.txt") << "1 0 0 0 0 1 0 0 0 0 1 0\n1 2 3\n";
    REQUIRE_THROWS_WITH(Sequence::Open(dir), Catch::Contains("poses.txt:2"));
  }
  SECTION("bad calib") {
    std::ofstream(dir + "/calib.txt") << "-1 1 2 3\n";
    REQUIRE_THROWS_WITH(Sequence::Open(dir), Catch::Contains("calib.txt"));
  }
}

TEST_CASE("KITTI layout: times.txt gives the time stamps, one finite number per image", "[core][sequence]") {
  const std::string dir = test::temp_dir("seq_kitti_times");
  fs::create_directories(dir + "/image_0");
  for (int i = 0; i < 3; ++i)
    cv::imwrite(dir + cv::format("/image_0/%06d.png", i), cv::Mat(24, 32, CV_8UC1, cv::Scalar::all(60 * i)));
  std::ofstream(dir + "/calib.txt") << "P0: 700 0 16 0 0 700 12 0 0 0 1 0\n";
  // Without times.txt the time stamps are the frame numbers.
  REQUIRE(Sequence::Open(dir)->frame(2).timestamp == 2.0);
  std::ofstream(dir + "/times.txt") << "0.000000e+00\n1.036330e-01\n\n2.072660e-01\n";
  const auto seq = Sequence::Open(dir);
  REQUIRE(seq->kind() == "kitti");
  REQUIRE(seq->frame(1).timestamp == Approx(0.103633));
  REQUIRE(seq->frame(2).timestamp == Approx(0.207266));
  SECTION("a time stamp that is not one finite number names file and line") {
    for (const char* bad : {"0.2 0.3", "x", "inf", "1e400"}) {
      INFO(bad);
      std::ofstream(dir + "/times.txt") << "0\n" << bad << "\n0.3\n";
      REQUIRE_THROWS_WITH(Sequence::Open(dir), Catch::Contains("times.txt:2"));
    }
  }
  SECTION("the count must match the images (it fell back to frame numbers silently)") {
    std::ofstream(dir + "/times.txt") << "0\n0.1\n";
    REQUIRE_THROWS_WITH(Sequence::Open(dir), Catch::Contains("2 time stamps for 3 images"));
  }
}

TEST_CASE("Sequence::Open refuses what it cannot read", "[core][sequence]") {
  const std::string dir = test::temp_dir("seq_bad");
  REQUIRE_THROWS_AS(Sequence::Open(dir), IoError);
  REQUIRE_THROWS_WITH(Sequence::Open(dir + "/nothing"), Catch::Contains("nothing"));
  std::ofstream(dir + "/not_a_video.avi") << "garbage";
  REQUIRE_THROWS_AS(Sequence::Open(dir + "/not_a_video.avi"), IoError);
}

TEST_CASE("Malaga extract: time stamps from names, poses from the GPS file", "[core][sequence]") {
  const std::string dir = test::temp_dir("seq_malaga");
  const std::string img_dir = dir + "/malaga-urban-dataset-extract-07_rectified_1024x768_Images";
  fs::create_directories(img_dir);
  for (int i = 0; i < 4; ++i) {
    cv::Mat img(32, 32, CV_8UC3, cv::Scalar::all(50 * i));
    const double t = 1261230000.0 + 0.05 * i;
    cv::imwrite(img_dir + cv::format("/img_CAMERA1_%.6f_left.jpg", t), img);
    cv::imwrite(img_dir + cv::format("/img_CAMERA1_%.6f_right.jpg", t), img);
  }
  {
    std::ofstream gps(dir + "/malaga-urban-dataset-extract-07_all-sensors_GPS.txt");
    gps.precision(15);
    gps << "% Time Lat Lon Alt fix #sats speed dir LocalX LocalY LocalZ rawlog_ID\n";
    // Driving north (local Y) at 10 m/s.
    for (int k = 0; k < 3; ++k)
      gps << 1261229999.9 + 0.2 * k << " 36.7 -4.4 50 1 8 10 0 0 " << 2.0 * k << " 0 " << k << "\n";
  }
  const auto seq = Sequence::Open(dir);
  REQUIRE(seq->kind() == "malaga");
  REQUIRE(seq->size() == 4);  // right images are ignored
  REQUIRE(seq->frame(1).timestamp == Approx(1261230000.05));
  REQUIRE(seq->has_poses());
  // Moving along world z (north) with the camera looking that way.
  REQUIRE(seq->frame(3).pose->t.z() - seq->frame(0).pose->t.z() == Approx(1.5).margin(1e-3));
  REQUIRE((seq->frame(2).pose->R * Eigen::Vector3d::UnitZ()).z() == Approx(1.0).margin(1e-6));
  REQUIRE(seq->intrinsics()->fx == Approx(795.11588));
  REQUIRE(seq->load_image(2).rows == 32);
}

TEST_CASE("video file: frames decoded on demand, in order and by seeking", "[core][sequence]") {
  const std::string dir = test::temp_dir("seq_video");
  const std::string file = dir + "/v.avi";
  {
    cv::VideoWriter vw(file, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 10, cv::Size(64, 48));
    if (!vw.isOpened()) {
      WARN("skipped: this OpenCV cannot write MJPG video");
      return;
    }
    for (int i = 0; i < 12; ++i) vw.write(cv::Mat(48, 64, CV_8UC3, cv::Scalar::all(i * 20)));
  }
  const auto seq = Sequence::Open(file);
  REQUIRE(seq->kind() == "video");
  REQUIRE(seq->size() == 12);
  REQUIRE(seq->frame(5).timestamp == Approx(0.5));
  const auto mean_at = [&](std::size_t i) { return cv::mean(seq->load_image(i, cv::IMREAD_GRAYSCALE))[0]; };
  REQUIRE(mean_at(0) == Approx(0).margin(3));
  REQUIRE(mean_at(1) == Approx(20).margin(3));
  REQUIRE(mean_at(9) == Approx(180).margin(3));
  REQUIRE(mean_at(4) == Approx(80).margin(3));
}

TEST_CASE("list_image_files: image files of a folder by name, any extension case", "[core][sequence]") {
  const std::string dir = test::temp_dir("list_image_files");
  for (const char* name : {"b.PNG", "a.jpg", "c.jpeg", "notes.txt", "d.tiff"}) std::ofstream(dir + "/" + name) << "x";
  std::filesystem::create_directories(dir + "/sub.png");  // a folder, not a file
  const std::vector<std::string> files = list_image_files(dir);
  REQUIRE(files == std::vector<std::string>{dir + "/a.jpg", dir + "/b.PNG", dir + "/c.jpeg", dir + "/d.tiff"});
  REQUIRE(list_image_files(dir + "/sub.png").empty());
  REQUIRE_THROWS_AS(list_image_files(dir + "/absent"), IoError);
}
