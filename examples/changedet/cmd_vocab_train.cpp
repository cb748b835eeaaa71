// changedet vocab train --sequence DIR --out FILE [--words N] [--config YAML]
#include <iostream>

#include "changedet/bolcf.hpp"
#include "cli.hpp"
#include "sequence_flags.hpp"

namespace changedet::cli {
namespace {

int run(const Args& a) {
  BolcfOptions o = a.has("config") ? BolcfOptions::from_config_file(a.get("config")) : BolcfOptions{};
  if (a.has("words")) o.vocabulary.words = a.get_int("words");
  if (a.has("branching")) o.vocabulary.branching = a.get_int("branching");
  try {
    o.vocabulary.check();
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  const auto seq = open_sequence(a.get("sequence"), a);
  auto extractor = LocalFeatureExtractor::Create(o.features);
  VocabularyStats st;
  const Vocabulary v = train_vocabulary(*seq, *extractor, o.vocabulary, &st);
  save_vocabulary_file(a.get("out"), v, o.features);
  std::cout << a.get("out") << ": " << st.words << " words (asked " << o.vocabulary.words << "), depth " << st.depth
            << ", " << st.descriptors << " descriptors of " << v.dimension() << "-D from " << seq->size() << " frames, "
            << "mean quantisation error " << st.mean_quantization_error << ", " << st.ms / 1000 << " s\n";
  return 0;
}

const Register reg({"vocab train",
                    "trains a BoLCF vocabulary on an independent image set",
                    "--sequence DIR --out FILE [--words N] [--branching B] [--config YAML] [--topic T]",
                    {{"sequence", "DIR", "training images (sequence folder, KITTI, Malaga, video or ROS bag)", "", true},
                     {"out", "FILE", "vocabulary file to write", "", true},
                     {"words", "N", "maximum number of words (2..1048576, SPEC default 2^20)", "", false},
                     {"branching", "B", "k-means branching factor (default 32)", "", false},
                     {"config", "YAML", "options (a 'bolcf' mapping; see docs/bolcf.md)", "", false},
                     kTopicOption},
                    0,
                    {},
                    run});

}  // namespace
}  // namespace changedet::cli
