// changedet map build --sequence DIR --out MAP [--vocabulary FILE] [--config YAML]
#include <iostream>

#include "changedet/changedet.hpp"
#include "cli.hpp"
#include "options_flags.hpp"
#include "sequence_flags.hpp"

namespace changedet::cli {
namespace {

int run(const Args& a) {
  ChangeDetectorOptions opt = options_from_args(a);
  if (a.flag("no-prior")) opt.learn_motion_prior = false;
  if (a.flag("skip-unreadable")) opt.unreadable_frames = UnreadableFrames::Skip;
  // A vocabulary file carries the local-feature settings it was trained with: use them.
  std::shared_ptr<const Vocabulary> vocabulary;
  if (a.has("vocabulary"))
    vocabulary = open_vocabulary_file(a.get("vocabulary"), &opt.bolcf.features);
  ChangeDetector det(opt);
  if (vocabulary) det.set_vocabulary(vocabulary);
  const auto seq = open_sequence(a.get("sequence"), a);
  std::string stage;
  std::unique_ptr<Progress> bar;
  const MapBuildStats st = det.build_map(*seq, [&](const std::string& s, std::size_t done, std::size_t total) {
    if (s != stage) {
      if (bar) bar->finish();
      stage = s;
      bar = std::make_unique<Progress>("map build: " + s, total);
    }
    bar->update(done);
  });
  if (bar) bar->finish();
  if (st.vocabulary_trained_on_map)
    std::cerr << "map build: no --vocabulary given: the BoLCF vocabulary was trained on the map's own frames\n";
  if (!st.skipped_frames.empty()) {
    std::cerr << "map build: skipped " << st.skipped_frames.size() << " unreadable frame(s):";
    for (std::size_t i = 0; i < st.skipped_frames.size() && i < 5; ++i) std::cerr << " " << st.skipped_frames[i].path;
    if (st.skipped_frames.size() > 5) std::cerr << " ...";
    std::cerr << " (the map's frames are the " << st.frames << " readable ones)\n";
  }
  if (st.intrinsics_guessed)
    std::cerr << "map build: no calib.txt: assumed fx = fy = " << opt.focal_guess << " x image width\n";
  det.save(a.get("out"));
  std::cout << a.get("out") << ": " << st.frames << " frames, " << st.keyframes << " keyframes, "
            << st.anomaly_frames << " anomaly ego-motion frames, " << st.motion_words << " motion words, "
            << st.vocabulary_words << " BoLCF words;";
  for (const auto& [k, v] : st.ms) std::cout << " " << k << " " << static_cast<long>(v) << " ms";
  std::cout << "\n";
  return 0;
}

const Register reg({"map build",
                    "builds a view-sequence map file from a sequence folder",
                    "--sequence DIR --out MAP [--vocabulary FILE] [--config YAML] [--set KEY=VALUE,...] [--no-prior] [--skip-unreadable] [--topic T] [--pose-topic T]",
                    {{"sequence", "DIR", "the map's images (sequence folder, KITTI, Malaga, video or ROS bag)", "", true},
                     {"out", "MAP", "map file to write (atomically)", "", true},
                     {"vocabulary", "FILE", "BoLCF vocabulary from `changedet vocab train`: the map stores a reference (hash + file name), not the words; keep the file beside the map or pass it with --vocabulary when loading (else trained on the map and stored in it)", "", false},
                     kConfigOption,
                     kSetOption,
                     {"no-prior", "", "build without a motion prior (ablation)", "", false},
                     {"skip-unreadable", "", "leave out frames whose image is missing or undecodable (default: fail)", "", false},
                     kTopicOption,
                     kPoseTopicOption},
                    0,
                    {},
                    run});

}  // namespace
}  // namespace changedet::cli
