// Measures BoLCF extractor candidates on Gardens Point mini (day query i <-> night
// reference i): vocabulary trained on an independent sequence, exact NBNN top-1/top-5.
//   bolcf_eval GARDENS_POINT_DIR VOCAB_SEQUENCE_DIR
#include <iomanip>
#include <iostream>

#include <opencv2/imgcodecs.hpp>

#include "changedet/bolcf.hpp"

using namespace changedet;

int main(int argc, char** argv) {
  if (argc < 3) {
    std::cerr << "usage: bolcf_eval GARDENS_POINT_DIR VOCAB_SEQUENCE_DIR\n";
    return 2;
  }
  try {
    const std::string gp = argv[1];
    const auto train_seq = Sequence::Open(argv[2]);
    struct Candidate {
      std::string name;
      LocalFeatureOptions o;
    };
    std::vector<Candidate> cands;
    auto add = [&](const std::string& name, std::vector<double> scales, bool root, bool eq, int width, int grid) {
      LocalFeatureOptions o;
      o.patch_scales = std::move(scales);
      o.root = root;
      o.equalize = eq;
      o.image_width = width;
      o.grid_cols = o.grid_rows = grid;
      cands.push_back({name, o});
    };
    add("rootsift 2 scales (default)", {0.125, 0.25}, true, false, 320, 13);
    add("sift 2 scales", {0.125, 0.25}, false, false, 320, 13);
    add("rootsift 0.125", {0.125}, true, false, 320, 13);
    add("rootsift 0.25", {0.25}, true, false, 320, 13);
    add("rootsift 0.4", {0.4}, true, false, 320, 13);
    add("rootsift 3 scales", {0.125, 0.25, 0.5}, true, false, 320, 13);
    add("rootsift 2 scales clahe", {0.125, 0.25}, true, true, 320, 13);
    add("rootsift 0.25,0.5", {0.25, 0.5}, true, false, 320, 13);
    add("rootsift 0.25,0.5 clahe", {0.25, 0.5}, true, true, 320, 13);
    add("rootsift 2 scales w160", {0.125, 0.25}, true, false, 160, 13);
    for (const auto& c : cands) {
      auto ex = LocalFeatureExtractor::Create(c.o);
      VocabularyOptions vo;
      auto vocab = std::make_shared<const Vocabulary>(train_vocabulary(*train_seq, *ex, vo));
      BolcfLocalizer loc(std::move(ex), vocab);
      for (int i = 0; i < 10; ++i) loc.add_image(i, cv::imread(gp + "/ref/" + std::to_string(i) + ".jpg"));
      int top1 = 0, top5 = 0;
      double rank_sum = 0;
      for (int i = 0; i < 10; ++i) {
        QueryOptions q;
        q.exact = true;
        const auto r = loc.localize(cv::imread(gp + "/query/" + std::to_string(i) + ".jpg"), q);
        for (std::size_t k = 0; k < r.size(); ++k)
          if (r[k].frame == i) {
            top1 += k == 0;
            top5 += k < 5;
            rank_sum += k + 1;
          }
      }
      std::cout << std::left << std::setw(30) << c.name << " D=" << std::setw(4) << loc.extractor().dimension()
                << " words=" << std::setw(7) << vocab->size() << " top1=" << top1 / 10.0 << " top5=" << top5 / 10.0
                << " mean_rank=" << rank_sum / 10 << std::endl;
    }
  } catch (const std::exception& e) {
    std::cerr << "bolcf_eval: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
