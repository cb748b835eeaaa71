// Measures the motion prior where the change scorer uses it: on SBoW matches between a
// query image and the reference keyframes of its place, in a simulated pair-mode dataset
// (a map traversal and a query traversal of the same route, different days).
//
//   motion_prior_eval [--frames N] [--size WxH] [--queries Q] [--spread F] [--dump DIR]
//
// 1. Map traversal: KLT tracks (ego-motion component), anomaly ego-motion flags from the
//    GT poses, and SBoW features of every keyframe (step 10).
// 2. Query traversal: every k-th frame is a query; its references are the keyframes
//    within --spread frames of the GT-nearest map frame (what retrieval + nearest-keyframe
//    replacement hands the scorer). Each query feature's K = 10 Hamming neighbours among
//    the references' features give motions (x_q, y_q, x_r, y_r), labelled from the
//    renderer's ground truth:
//      static-correct  static surface; the neighbour lies within 1 % of the width of the
//                      query point's true projection into that reference
//      static-wrong    static surface, any other neighbour
//      moving          the query point lies on a moving car or pedestrian
// 3. Motion vocabularies learned from the map tracks with the library's learner under
//    several settings; for each, the anomalous share of every class at its threshold,
//    and the separation of moving vs static-correct (ROC AUC of the nearest-word distance).
//
// --dump DIR writes the raw training features and the labelled matches (float32 tables)
// for offline analysis.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "changedet/egomotion.hpp"
#include "changedet/motion_prior.hpp"
#include "changedet/sbow.hpp"
#include "changedet/sim.hpp"

using namespace changedet;

namespace {

enum MatchClass { kStaticCorrect = 0, kStaticWrong = 1, kMoving = 2 };
const char* kClassName[] = {"static-correct", "static-wrong", "moving"};

struct Match {
  MotionFeature m;
  int cls = 0;
  int rank = 0;        // 0 = Hamming 1-NN
  int offset = 0;      // reference frame - GT-nearest map frame
  float hamming = 0;
};

double auc(std::vector<double> pos, std::vector<double> neg) {
  // P(distance of a positive > distance of a negative), ties count half.
  if (pos.empty() || neg.empty()) return std::nan("");
  std::sort(neg.begin(), neg.end());
  double s = 0;
  for (double p : pos) {
    const auto lo = std::lower_bound(neg.begin(), neg.end(), p);
    const auto hi = std::upper_bound(neg.begin(), neg.end(), p);
    s += (lo - neg.begin()) + 0.5 * (hi - lo);
  }
  return s / (static_cast<double>(pos.size()) * neg.size());
}

double share_above(const std::vector<double>& d, double t) {
  if (d.empty()) return std::nan("");
  std::size_t n = 0;
  for (double x : d) n += x > t;
  return static_cast<double>(n) / d.size();
}

int usage() {
  std::cerr << "usage: motion_prior_eval [--frames N] [--size WxH] [--queries Q] [--spread F] [--seed S] "
               "[--dump DIR]\n";
  return 2;
}

}  // namespace

int main(int argc, char** argv) try {
  int frames = 700, queries = 40, spread = 20, width = 1024, height = 768;
  std::uint64_t seed = 3;
  std::string dump;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) throw std::invalid_argument(a + " needs a value");
      return argv[++i];
    };
    if (a == "--frames") frames = std::stoi(next());
    else if (a == "--queries") queries = std::stoi(next());
    else if (a == "--spread") spread = std::stoi(next());
    else if (a == "--seed") seed = std::stoull(next());
    else if (a == "--dump") dump = next();
    else if (a == "--size") {
      const std::string s = next();
      if (std::sscanf(s.c_str(), "%dx%d", &width, &height) != 2) throw std::invalid_argument("--size: " + s);
    } else if (a == "--help" || a == "-h") return usage(), 0;
    else return usage();
  }

  sim::Options so;
  so.mode = sim::Mode::Pair;
  so.frames = frames;
  so.seed = seed;
  so.width = width;
  so.height = height;
  so.fx = so.fy = 795.0 * width / 1024;
  sim::Simulator s(so);
  const CameraIntrinsics K = s.intrinsics();
  const int step = 10;

  // 1. Map traversal.
  KltTracker tracker;
  std::vector<Pose> poses;
  sbow::FeatureExtractor extractor;
  std::map<int, sbow::ImageFeatures> keyframes;
  for (int f = 0; f < frames; ++f) {
    const sim::RenderedFrame r = s.render(0, f);
    tracker.process(r.image);
    poses.push_back(s.pose(0, f));
    if (f % step == 0) {
      keyframes[f] = extractor.extract(r.image);
      keyframes[f].frame = f;
      keyframes[f].image_width = width;
      keyframes[f].image_height = height;
    }
  }
  const auto flags = AnomalyEgoMotionFilter().evaluate(poses);
  std::cerr << "map: " << frames << " frames, " << flags.flagged() << " anomaly, " << tracker.tracks().size()
            << " tracks, " << keyframes.size() << " keyframes\n";

  // 2. Queries.
  std::vector<Match> matches;
  const int qstep = std::max(1, frames / queries);
  for (int qi = qstep / 2; qi < frames; qi += qstep) {
    const sim::RenderedFrame fq = s.render(1, qi);
    const Pose pq = s.pose(1, qi);
    int nearest = 0;
    double best = 1e18;
    for (int f = 0; f < frames; ++f) {
      const double d = (poses[f].center() - pq.center()).norm();
      if (d < best && poses[f].R.col(2).dot(pq.R.col(2)) > 0.7) best = d, nearest = f;
    }
    if (best > 3.0) continue;
    std::vector<int> refs;
    for (const auto& [f, kf] : keyframes)
      if (std::abs(f - nearest) <= spread && !flags.anomaly[f]) refs.push_back(f);
    if (refs.empty()) continue;
    sbow::ImageFeatures q = extractor.extract(fq.image);
    // All reference features in one table.
    std::vector<std::pair<int, int>> owner;  // (reference frame, feature)
    std::size_t total = 0;
    for (int f : refs) total += keyframes[f].size();
    sbow::BinaryCodes all(q.codes.bits(), total);
    std::size_t row = 0;
    for (int f : refs) {
      const auto& kf = keyframes[f];
      for (std::size_t i = 0; i < kf.size(); ++i, ++row) {
        std::copy(kf.codes.row(i), kf.codes.row(i) + kf.codes.words(), all.row(row));
        owner.emplace_back(f, static_cast<int>(i));
      }
    }
    const sbow::KnnResult knn = sbow::hamming_knn(q.codes, all, 10);
    std::vector<int> dynamic_ids;
    for (const auto& o : fq.objects)
      if (o.dynamic) dynamic_ids.push_back(o.id);
    for (std::size_t i = 0; i < q.size(); ++i) {
      const auto& kp = q.keypoints[i];
      const int u = std::clamp(static_cast<int>(kp.x), 0, width - 1), v = std::clamp(static_cast<int>(kp.y), 0, height - 1);
      const int id = fq.object_ids.at<int>(v, u);
      const bool moving = id >= 0 && std::find(dynamic_ids.begin(), dynamic_ids.end(), id) != dynamic_ids.end();
      if (id >= 0 && !moving) continue;  // parked cars: present or not in the map, neither class
      const float z = fq.depth.at<float>(v, u);
      if (!moving && !(std::isfinite(z) && z > 0)) continue;  // sky
      const Eigen::Vector3d Xw = pq * Eigen::Vector3d((kp.x - K.cx) * z / K.fx, (kp.y - K.cy) * z / K.fy, z);
      for (int k = 0; k < knn.k; ++k) {
        const int j = knn.index[i * knn.k + k];
        if (j < 0) continue;
        const auto [rf, ri] = owner[j];
        const auto& rk = keyframes[rf].keypoints[ri];
        Match m;
        m.m = MotionFeature(kp.x, kp.y, rk.x, rk.y);
        m.rank = k;
        m.offset = rf - nearest;
        m.hamming = static_cast<float>(knn.distance[i * knn.k + k]);
        if (moving) {
          m.cls = kMoving;
        } else {
          const Eigen::Vector3d Xr = poses[rf].inverse() * Xw;
          bool correct = false;
          if (Xr.z() > 0.3) {
            const Eigen::Vector2d p = K.project(Xr);
            correct = std::hypot(p.x() - rk.x, p.y() - rk.y) <= 0.01 * width;
          }
          m.cls = correct ? kStaticCorrect : kStaticWrong;
        }
        matches.push_back(m);
      }
    }
  }
  std::size_t count[3] = {0, 0, 0};
  for (const auto& m : matches) ++count[m.cls];
  std::cerr << "matches: " << count[0] << " static-correct, " << count[1] << " static-wrong, " << count[2]
            << " moving\n";

  if (!dump.empty()) {
    std::ofstream mt(dump + "/matches.f32", std::ios::binary);
    for (const auto& m : matches) {
      const float row[9] = {m.m.x0, m.m.y0, m.m.x1, m.m.y1, float(m.cls), float(m.rank), float(m.offset), m.hamming, 0};
      mt.write(reinterpret_cast<const char*>(row), sizeof row);
    }
    // Tracks as (frame, x, y, track id) rows; anomaly flags.
    std::ofstream tr(dump + "/tracks.f32", std::ios::binary);
    for (const auto& t : tracker.tracks())
      for (int f = t.start_frame; f <= t.end_frame(); ++f) {
        const auto& p = t.at_frame(f);
        const float row[4] = {float(f), p.x, p.y, float(t.id)};
        tr.write(reinterpret_cast<const char*>(row), sizeof row);
      }
    std::ofstream an(dump + "/anomaly.txt");
    for (bool b : flags.anomaly) an << int(b) << "\n";
    std::ofstream ps(dump + "/poses.txt");
    for (const auto& p : poses) {
      for (double x : p.to_row_major()) ps << x << " ";
      ps << "\n";
    }
  }

  // 3. Vocabularies.
  struct Setting {
    std::string name;
    MotionPriorOptions o;
  };
  std::vector<Setting> settings;
  {
    Setting a{"SPEC.md: one 10-frame piece per start, 1000 words, Tm 10", {}};
    a.o.use_poses = false;
    a.o.all_offsets = false;
    a.o.tm = 10;
    settings.push_back(a);
    Setting b{"SPEC.md pieces, Tm calibrated", a.o};
    b.o.tm = 0;
    settings.push_back(b);
    Setting c{"default: pieces up to 10 frames, 1000 words, Tm calibrated", {}};
    c.o.use_poses = false;
    settings.push_back(c);
    Setting d{"default with 4000 words", c.o};
    d.o.words = 4000;
    settings.push_back(d);
  }
  for (const auto& st : settings) {
    MotionPriorLearner learner(st.o);
    learner.add_tracks(tracker.tracks(), flags.anomaly, width);
    const MotionVocabulary voc = learner.learn();
    std::vector<double> d[3];
    for (const auto& m : matches)
      if (m.rank == 0) d[m.cls].push_back(voc.nearest_distance(m.m, width));
    const double t = voc.threshold_px(width);
    const auto& ls = learner.stats();
    std::cout << st.name << ": " << voc.size() << " words from " << ls.features_stored << " features; Tm " << voc.tm()
              << (ls.tm_calibrated ? " (calibrated on " + std::to_string(ls.calibration_features) + " held-out motions)" : "")
              << " = " << t << " px; " << ls.cluster_ms << " ms\n";
    for (int c = 0; c < 3; ++c)
      std::cout << "  " << kClassName[c] << ": " << d[c].size() << " 1-NN matches, " << 100 * share_above(d[c], t)
                << " % anomalous\n";
    // What the scorer makes of it: L(f) = min over the K neighbours of d * (1 + M), per query
    // feature; how well L separates moving-object features from static ones (AUC), with and
    // without the prior.
    std::vector<double> l_with[2], l_without[2];
    for (std::size_t i = 0; i < matches.size();) {
      std::size_t e = i + 1;
      while (e < matches.size() && matches[e].rank != 0) ++e;
      double lw = 1e30, lo = 1e30;
      for (std::size_t k = i; k < e; ++k) {
        lo = std::min<double>(lo, matches[k].hamming);
        lw = std::min<double>(lw, matches[k].hamming * (voc.is_anomalous(matches[k].m, width) ? 2.0 : 1.0));
      }
      const int moving = matches[i].cls == kMoving;
      l_with[moving].push_back(lw);
      l_without[moving].push_back(lo);
      i = e;
    }
    std::cout << "  L(f) AUC moving vs static features: " << auc(l_with[1], l_with[0]) << " with the prior, "
              << auc(l_without[1], l_without[0]) << " without\n";
    std::cout << "  AUC moving vs static-correct " << auc(d[kMoving], d[kStaticCorrect]) << "; curve over Tm (px at "
              << "1024) static-correct / moving anomalous %:";
    for (double tm : {5.0, 10.0, 20.0, 30.0, 40.0, 60.0, 80.0, 120.0})
      std::cout << " " << tm << ": " << std::lround(100 * share_above(d[kStaticCorrect], tm * width / 1024.0)) << "/"
                << std::lround(100 * share_above(d[kMoving], tm * width / 1024.0));
    std::cout << "\n";
  }
  return 0;
} catch (const std::exception& e) {
  std::cerr << "motion_prior_eval: " << e.what() << "\n";
  return 1;
}
