// changedet vocab train --sequence DIR --out FILE [--words N] [--config YAML]
#include <iostream>

#include "changedet/bolcf.hpp"
#include "cli.hpp"
#include "sequence_flags.hpp"

namespace changedet::cli {
namespace {

std::vector<std::string> split_commas(const std::string& s) {
  std::vector<std::string> out;
  std::size_t start = 0;
  for (;;) {
    const std::size_t comma = s.find(',', start);
    const std::string part = s.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    if (!part.empty()) out.push_back(part);
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return out;
}

int run(const Args& a) {
  BolcfOptions o = a.has("config") ? BolcfOptions::from_config_file(a.get("config")) : BolcfOptions{};
  if (a.has("words")) o.vocabulary.words = a.get_int("words");
  if (a.has("branching")) o.vocabulary.branching = a.get_int("branching");
  // pq16: 16 bytes a word, kept compressed in memory; same top-10 as uint8 on every set
  // measured (docs/bolcf.md, "Product quantization").
  VocabularyEncoding encoding = VocabularyEncoding::Pq16;
  try {
    o.vocabulary.check();
    if (a.has("encoding")) encoding = vocabulary_encoding_from_string(a.get("encoding"));
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  const std::vector<std::string> paths = split_commas(a.get("sequence"));
  if (paths.empty()) throw UsageError("--sequence: no sequence given");
  std::vector<std::unique_ptr<Sequence>> seqs;
  std::vector<const Sequence*> ptrs;
  std::size_t frames = 0;
  for (const auto& p : paths) {
    seqs.push_back(open_sequence(p, a));
    ptrs.push_back(seqs.back().get());
    frames += seqs.back()->size();
  }
  auto extractor = LocalFeatureExtractor::Create(o.features);
  VocabularyStats st;
  const Vocabulary v = train_vocabulary(ptrs, *extractor, o.vocabulary, &st);
  const std::uint64_t hash = save_vocabulary_file(a.get("out"), v, o.features, encoding);
  std::cout << a.get("out") << ": " << st.words << " words (asked " << o.vocabulary.words << "), depth " << st.depth
            << ", " << st.descriptors << " descriptors of " << v.dimension() << "-D from " << frames << " frames of "
            << seqs.size() << " sequence(s), mean quantisation error " << st.mean_quantization_error << ", "
            << st.ms / 1000 << " s; " << to_string(encoding) << " file, hash " << hash_hex(hash) << "\n";
  return 0;
}

const Register reg({"vocab train",
                    "trains a BoLCF vocabulary on an independent image set",
                    "--sequence DIR[,DIR...] --out FILE [--words N] [--branching B] [--encoding pq16|pq32|uint8|float32] [--config YAML] [--topic T]",
                    {{"sequence", "DIR[,DIR...]", "training images: one or more sequences (folder, KITTI, Malaga, video or ROS bag), comma-separated", "", true},
                     {"out", "FILE", "vocabulary file to write (atomically)", "", true},
                     {"words", "N", "maximum number of words (2..1048576, SPEC default 2^20)", "", false},
                     {"branching", "B", "k-means branching factor (default 32)", "", false},
                     {"encoding", "E", "centroid storage: product quantization pq16 / pq32 (16 / 32 bytes a word, kept compressed in memory), uint8 (8 bits a dimension + per-word offset and scale) or float32", "pq16", false},
                     {"config", "YAML", "options (a 'bolcf' mapping; see docs/bolcf.md)", "", false},
                     kTopicOption},
                    0,
                    {},
                    run});

}  // namespace
}  // namespace changedet::cli
