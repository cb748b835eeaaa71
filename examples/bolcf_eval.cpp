// Measures BoLCF extractor candidates (vocabulary trained on an independent sequence):
//   bolcf_eval gp  GARDENS_POINT_DIR VOCAB_SEQUENCE_DIR [CANDIDATE...]
//       Gardens Point mini, day query i <-> night reference i: exact NBNN top-1/top-5.
//   bolcf_eval sim DATASET_DIR VOCAB_SEQUENCE_DIR [CANDIDATE...]
//       a `changedet simulate` loop dataset: map = its images, queries = tasks.json with the
//       ±exclusion window; top-1/5/10 recognition (a retrieved frame within 10 m of the
//       query pose) and the top-1 localization error.
// Candidates: default (RootSIFT, patch 0.25 of the width), rootsift0.125+0.25, rootsift0.125,
// rootsift0.4, sift, clahe, patchnorm, both, 3scales.
#include <algorithm>
#include <iomanip>
#include <iostream>
#include <map>

#include <opencv2/imgcodecs.hpp>

#include "changedet/bolcf.hpp"

using namespace changedet;

namespace {

std::map<std::string, LocalFeatureOptions> candidates() {
  std::map<std::string, LocalFeatureOptions> c;
  LocalFeatureOptions d;
  c["default"] = d;
  auto o = d;
  o.patch_scales = {0.125, 0.25};
  c["rootsift0.125+0.25"] = o;
  o.patch_scales = {0.125};
  c["rootsift0.125"] = o;
  o = d;
  o.root = false;
  c["sift"] = o;
  o = d;
  o.equalize = true;
  c["clahe"] = o;
  o = d;
  o.descriptor = "patchnorm";
  c["patchnorm"] = o;
  o.descriptor = "both";
  c["both"] = o;
  o = d;
  o.patch_scales = {0.125, 0.25, 0.5};
  c["3scales"] = o;
  o.patch_scales = {0.4};
  c["rootsift0.4"] = o;
  return c;
}

void run_gp(const std::string& gp, const std::string& name, BolcfLocalizer&& loc) {
  for (int i = 0; i < 10; ++i) loc.add_image(i, cv::imread(gp + "/ref/" + std::to_string(i) + ".jpg"));
  int top1 = 0, top5 = 0;
  for (int i = 0; i < 10; ++i) {
    QueryOptions q;
    q.exact = true;
    const auto r = loc.localize(cv::imread(gp + "/query/" + std::to_string(i) + ".jpg"), q);
    for (std::size_t k = 0; k < r.size(); ++k)
      if (r[k].frame == i) top1 += k == 0, top5 += k < 5;
  }
  std::cout << "gp  " << std::left << std::setw(14) << name << " D=" << std::setw(4) << loc.extractor().dimension()
            << " words=" << std::setw(7) << loc.vocabulary().size() << " top1=" << top1 / 10.0 << " top5=" << top5 / 10.0
            << std::endl;
}

void run_sim(const std::string& dir, const std::string& name, const LocalFeatureOptions& fo,
             std::shared_ptr<const Vocabulary> vocab) {
  const auto seq = Sequence::Open(dir);
  const Json tasks = Json::parse_file(dir + "/tasks.json");
  const int exclusion = static_cast<int>(tasks.at("exclusion").as_int());
  BolcfOptions bo;
  bo.features = fo;
  BolcfBuildStats bs;
  const BolcfLocalizer loc = BolcfLocalizer::build(*seq, bo, vocab, &bs);
  int n = 0, top1 = 0, top5 = 0, top10 = 0, fast_agree10 = 0;
  double recall_sum = 0, ms_fast = 0, ms_exact = 0;
  std::vector<double> err;
  for (const auto& t : tasks.at("tasks").as_array()) {
    const int qf = static_cast<int>(t.at("query_frame").as_int());
    Eigen::Vector3d qc;
    if (t.contains("query_pose")) {
      std::array<double, 12> v{};
      for (int k = 0; k < 12; ++k) v[k] = t.at("query_pose").at(static_cast<std::size_t>(k)).as_number();
      qc = Pose::from_row_major(v).center();
    } else {
      qc = seq->frame(static_cast<std::size_t>(qf)).pose->center();
    }
    const cv::Mat img = cv::imread(dir + "/" + t.at("query").as_string());
    QueryOptions q;
    q.exclude_frame = qf;
    q.exclusion = exclusion;
    QueryStats fs, es;
    const auto fast = loc.localize(img, q, &fs);
    q.exact = true;
    const auto ex = loc.localize(img, q, &es);
    ms_fast += fs.ms, ms_exact += es.ms;
    recall_sum += BolcfIndex::recall(ex, fast);
    auto ok = [&](const QueryResult& r) {
      return (seq->frame(static_cast<std::size_t>(r.frame)).pose->center() - qc).norm() <= 10.0;
    };
    bool h1 = false, h5 = false, h10 = false, f10 = false;
    for (std::size_t k = 0; k < ex.size(); ++k)
      if (ok(ex[k])) h1 |= k == 0, h5 |= k < 5, h10 |= k < 10;
    for (std::size_t k = 0; k < fast.size() && k < 10; ++k) f10 |= ok(fast[k]);
    if (!ex.empty()) err.push_back((seq->frame(static_cast<std::size_t>(ex[0].frame)).pose->center() - qc).norm());
    ++n, top1 += h1, top5 += h5, top10 += h10, fast_agree10 += f10;
  }
  std::sort(err.begin(), err.end());
  std::cout << "sim " << std::left << std::setw(14) << name << " frames=" << seq->size() << " tasks=" << n
            << " words=" << loc.vocabulary().size() << " top1=" << double(top1) / n << " top5=" << double(top5) / n
            << " top10=" << double(top10) / n << " fast_top10=" << double(fast_agree10) / n
            << " fast_recall@10=" << recall_sum / n << " median_err_m=" << (err.empty() ? 0 : err[err.size() / 2])
            << " ms_fast=" << ms_fast / n << " ms_exact=" << ms_exact / n
            << " extract_ms=" << bs.extract_ms / std::max<std::size_t>(1, bs.frames) << std::endl;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 4) {
    std::cerr << "usage: bolcf_eval gp|sim DIR VOCAB_SEQUENCE_DIR [CANDIDATE...]\n";
    return 2;
  }
  try {
    const std::string mode = argv[1], dir = argv[2];
    const auto train_seq = Sequence::Open(argv[3]);
    const auto all = candidates();
    std::vector<std::string> names;
    for (int i = 4; i < argc; ++i) names.push_back(argv[i]);
    if (names.empty())
      for (const auto& [k, v] : all) names.push_back(k);
    for (const auto& name : names) {
      const auto it = all.find(name);
      if (it == all.end()) throw std::invalid_argument("unknown candidate '" + name + "'");
      auto ex = LocalFeatureExtractor::Create(it->second);
      auto vocab = std::make_shared<const Vocabulary>(train_vocabulary(*train_seq, *ex, VocabularyOptions{}));
      if (mode == "gp") {
        run_gp(dir, name, BolcfLocalizer(LocalFeatureExtractor::Create(it->second), vocab));
      } else if (mode == "sim") {
        run_sim(dir, name, it->second, vocab);
      } else {
        throw std::invalid_argument("mode '" + mode + "' is not gp or sim");
      }
    }
  } catch (const std::exception& e) {
    std::cerr << "bolcf_eval: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
