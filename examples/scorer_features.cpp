// Per-feature scores of every task of a dataset, as CSV, for studying scorers:
//   scorer_features DATASET MAP [--set KEY=VALUE,...] > features.csv
// Columns: task, x, y, scale, in_box (1 when inside a ground-truth box), box (index or -1),
// verified (the verified scorer's score), verified_cost (its Hamming cost), paper (L with
// the prior), paper_noprior, references_used (by the verified scorer).
#include <iostream>
#include <sstream>

#include "changedet/changedet.hpp"

using namespace changedet;

int main(int argc, char** argv) {
  if (argc < 3) {
    std::cerr << "usage: scorer_features DATASET MAP [--set KEY=VALUE,...]\n";
    return 2;
  }
  try {
    const std::string dataset = argv[1];
    ChangeDetector det = ChangeDetector::load(argv[2]);
    if (argc >= 5 && std::string(argv[3]) == "--set") {
      ChangeDetectorOptions o = det.options();
      std::stringstream ss(argv[4]);
      std::string kv;
      while (std::getline(ss, kv, ',')) {
        const auto eq = kv.find('=');
        set_option(o, kv.substr(0, eq), kv.substr(eq + 1));
      }
      det.mutable_options() = o;
    }
    const eval::TaskSet tasks = eval::TaskSet::Read(dataset + "/tasks.json");
    std::cout << "task,x,y,scale,in_box,box,verified,verified_cost,paper,paper_noprior,references_used,unobserved,probe\n";
    for (std::size_t t = 0; t < tasks.tasks.size(); ++t) {
      const auto& task = tasks.tasks[t];
      const cv::Mat img = read_image_file(dataset + "/" + task.query, cv::IMREAD_COLOR);
      std::vector<Box> boxes = task.changes;
      eval::clip_boxes(boxes, img.cols, img.rows);
      DetectOptions d;
      d.exclude_frame = tasks.exclusion > 0 ? task.query_frame : -1;
      d.exclusion = tasks.exclusion;
      const auto loc = det.localize(img, 0, d);
      const auto refs = det.references_for(loc, d);
      const auto hl = det.extract_query(img);
      std::vector<sbow::ImageFeatures> loaded;
      for (int f : refs) loaded.push_back(det.keyframe_features(f));
      std::vector<const sbow::ImageFeatures*> rp;
      for (const auto& l : loaded) rp.push_back(&l);
      const sbow::VerifiedDetection vd = det.verified_detection(det.to_map_size(img), hl, rp);
      const auto& q = vd.points;
      const std::size_t probes = vd.probes;
      const sbow::VerifiedScoreStats& vs = vd.stats;
      const auto& v = vd.scores;
      const auto p = det.score_features(q, rp, Scorer::Paper);
      const auto pn = det.score_features(q, rp, Scorer::PaperNoPrior);
      for (std::size_t i = 0; i < q.size(); ++i) {
        int box = -1;
        for (std::size_t b = 0; b < boxes.size(); ++b)
          if (boxes[b].contains(v[i].x, v[i].y)) box = static_cast<int>(b);
        std::cout << t << "," << v[i].x << "," << v[i].y << "," << v[i].scale << "," << (box >= 0) << "," << box << ","
                  << v[i].likelihood << "," << v[i].hamming << "," << p[i].likelihood << "," << pn[i].likelihood << ","
                  << vs.references_used << "," << v[i].unobserved << "," << (i >= hl.size()) << "\n";
      }
      std::cerr << "task " << t << ": " << hl.size() << " features + " << probes << " probes, " << refs.size() << " references, "
                << vs.references_used << " with a model, " << vs.inliers << " inliers of " << vs.tentative_matches
                << " tentative, " << vs.verified << " verified, null " << vs.cost_median << " +- " << vs.cost_scale
                << ", " << vs.ms_total << " ms (geometry " << vs.ms_geometry << ", probes " << vs.ms_probes << ", paper "
                << vs.ms_paper << ")\n";
    }
  } catch (const std::exception& e) {
    std::cerr << "scorer_features: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
