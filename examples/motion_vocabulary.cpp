// Learns the motion vocabulary of a sequence and draws it like the paper's Fig. B: every
// motion word as a line segment from its start point to its end point.
//
//   motion_vocabulary SEQUENCE_DIR OUT.png [--unit FRAMES] [--words N] [--map OUT.map]
//
// Tracks and anomaly ego-motion flags come from the ego-motion component (KLT + five-point
// visual odometry, metric scale from the sequence's poses when it has them).
#include <cmath>
#include <cstdlib>
#include <iostream>
#include <string>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/core.hpp"
#include "changedet/egomotion.hpp"
#include "changedet/motion_prior.hpp"

using namespace changedet;

namespace {

int usage() {
  std::cerr << "usage: motion_vocabulary SEQUENCE_DIR OUT.png [--unit FRAMES] [--words N] [--map OUT.map]\n";
  return 2;
}

int to_int(const std::string& s, const char* what) {
  char* end = nullptr;
  const long v = std::strtol(s.c_str(), &end, 10);
  if (s.empty() || *end || v <= 0 || v > 1000000000) throw std::invalid_argument(std::string(what) + ": bad value '" + s + "'");
  return static_cast<int>(v);
}

}  // namespace

int main(int argc, char** argv) {
  try {
    std::vector<std::string> pos;
    MotionPriorOptions options;
    std::string map_out;
    for (int i = 1; i < argc; ++i) {
      const std::string a = argv[i];
      auto value = [&]() -> std::string {
        if (i + 1 >= argc) throw std::invalid_argument(a + " needs a value");
        return argv[++i];
      };
      if (a == "--unit") options.unit_offset = to_int(value(), "--unit");
      else if (a == "--words") options.words = to_int(value(), "--words");
      else if (a == "--map") map_out = value();
      else if (a == "--help" || a == "-h") return usage(), 0;
      else if (!a.empty() && a[0] == '-') throw std::invalid_argument("unknown option " + a);
      else pos.push_back(a);
    }
    if (pos.size() != 2) return usage();

    auto seq = Sequence::Open(pos[0]);
    const cv::Mat first = seq->load_image(0, cv::IMREAD_GRAYSCALE);
    std::vector<Track> tracks;
    std::vector<bool> anomaly;
    if (seq->intrinsics()) {
      VisualOdometry vo(*seq->intrinsics());
      for (const auto& f : vo.run(*seq)) anomaly.push_back(f.anomaly);
      tracks = vo.tracker().tracks();
    } else {  // no camera: tracks only, no anomaly filter
      KltTracker tracker;
      for (std::size_t i = 0; i < seq->size(); ++i) tracker.process(seq->load_image(i, cv::IMREAD_GRAYSCALE));
      tracks = tracker.tracks();
    }
    // Poses give the metric unit length when the sequence has them (SPEC.md §2).
    std::vector<Pose> poses;
    if (seq->has_poses())
      for (std::size_t i = 0; i < seq->size(); ++i) poses.push_back(*seq->frame(i).pose);

    MotionPriorLearner learner(options);
    learner.add_tracks(tracks, anomaly, first.cols, poses);
    const MotionVocabulary vocabulary = learner.learn();
    const MotionPriorStats& s = learner.stats();
    std::cout << seq->path() << ": " << seq->size() << " frames, " << s.tracks << " tracks, " << s.features_seen
              << " motion features (" << s.features_skipped_anomaly << " skipped on anomaly frames), unit "
              << (s.unit_length > 0 ? std::to_string(s.unit_length) + " m" : std::to_string(options.unit_offset) + " frames")
              << "\nclustering: N=" << s.database_size << ", " << s.rounds << " rounds, mutual share "
              << s.mutual_share << ", " << vocabulary.size() << " words (min passes " << s.min_word_passes << "), "
              << s.cluster_ms << " ms\n";

    // Fig. B: the first frame dimmed (and posterised, so the PNG stays small), every word a
    // segment start -> end, hue = direction.
    cv::Mat canvas, dim = (first / 32) * 10;
    cv::cvtColor(dim, canvas, cv::COLOR_GRAY2BGR);
    for (const MotionFeature& w : vocabulary.words()) {
      const double ang = std::atan2(w.y1 - w.y0, w.x1 - w.x0);
      const int hue = static_cast<int>(std::floor((ang + M_PI) / (2 * M_PI) * 12)) % 12;  // 12 colours
      cv::Mat hsv(1, 1, CV_8UC3, cv::Scalar(hue * 15, 220, 255)), bgr;
      cv::cvtColor(hsv, bgr, cv::COLOR_HSV2BGR);
      const cv::Vec3b c = bgr.at<cv::Vec3b>(0, 0);
      const cv::Point a(cvRound(w.x0), cvRound(w.y0)), b(cvRound(w.x1), cvRound(w.y1));
      cv::line(canvas, a, b, cv::Scalar(c[0], c[1], c[2]), 1, cv::LINE_8);
      cv::circle(canvas, a, 2, cv::Scalar(c[0], c[1], c[2]), cv::FILLED, cv::LINE_8);
    }
    cv::putText(canvas, std::to_string(vocabulary.size()) + " motion words (dot = start)", {10, 22},
                cv::FONT_HERSHEY_SIMPLEX, 0.6, cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
    std::vector<std::uint8_t> png;
    cv::imencode(".png", canvas, png, {cv::IMWRITE_PNG_COMPRESSION, 9});
    write_file_atomically(pos[1], png.data(), png.size());
    std::cout << "wrote " << pos[1] << " (" << png.size() / 1024 << " KB)\n";

    if (!map_out.empty()) {
      MapFileWriter map;
      vocabulary.save(map);
      map.write(map_out);
      std::cout << "wrote " << map_out << " (section " << MotionVocabulary::kSection << ")\n";
    }
    return 0;
  } catch (const std::invalid_argument& e) {
    std::cerr << "motion_vocabulary: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "motion_vocabulary: " << e.what() << "\n";
    return 1;
  }
}
