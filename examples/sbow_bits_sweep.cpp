// IAIR of the SBoW change scorer with and without the motion prior, for B = 32, 64, 128,
// 256 bits, on a ground-truthed dataset with tasks.json (e.g. `changedet simulate`).
//
// Per task the R references are the GT-nearest map keyframes (one every 10 frames, outside
// the task's exclusion window, viewing within 90 degrees of the query): the sweep isolates
// the scorer from localization. Anomaly ego-motion keyframes come from the curvature of
// the GT poses (L = 10, Tc = 5 deg). The motion prior is learned with the motion-prior
// component from KLT tracks (egomotion's tracker) over the map frames. Each image's
// Harris-Laplace keypoints and SIFT descriptors are computed once; only the projection
// changes with B.
//
// usage: sbow_bits_sweep --dataset DIR [--bits 32,64,128,256] [--R 10] [--K 10]
//                        [--max-tasks N] [--prior-frames N] [--json FILE]
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <map>
#include <sstream>
#include <string>

#include <opencv2/imgcodecs.hpp>

#include "changedet/egomotion.hpp"
#include "changedet/evaluation.hpp"
#include "changedet/motion_prior.hpp"
#include "changedet/sbow.hpp"

using namespace changedet;

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

struct Extracted {
  std::vector<Keypoint> keypoints;
  cv::Mat sift;
  int width = 0, height = 0;
};

Extracted extract(const cv::Mat& gray) {
  static const cv::Ptr<sbow::HarrisLaplace> det = sbow::HarrisLaplace::create();
  std::vector<cv::KeyPoint> kps;
  Extracted e;
  det->detectAndCompute(gray, cv::noArray(), kps, e.sift);
  for (const auto& k : kps) {
    Keypoint p;
    p.x = k.pt.x;
    p.y = k.pt.y;
    p.scale = 0.5f * k.size;
    p.response = k.response;
    e.keypoints.push_back(p);
  }
  e.width = gray.cols;
  e.height = gray.rows;
  return e;
}

sbow::ImageFeatures to_features(const Extracted& e, const sbow::RandomProjection& p, int frame, bool anomaly) {
  sbow::ImageFeatures f;
  f.frame = frame;
  f.anomaly = anomaly;
  f.image_width = e.width;
  f.image_height = e.height;
  f.keypoints = e.keypoints;
  f.codes = e.sift.empty() ? sbow::BinaryCodes(p.bits(), 0) : p.project(e.sift);
  return f;
}

std::vector<int> parse_list(const std::string& s) {
  std::vector<int> v;
  std::stringstream ss(s);
  std::string t;
  while (std::getline(ss, t, ',')) v.push_back(std::stoi(t));
  return v;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    std::string dataset, json_out;
    std::vector<int> bits_list = {32, 64, 128, 256};
    int R = 10, K = 10, max_tasks = 0, prior_frames = 0;
    for (int i = 1; i < argc; ++i) {
      const std::string a = argv[i];
      auto next = [&]() -> std::string {
        if (i + 1 >= argc) throw std::invalid_argument(a + " needs a value");
        return argv[++i];
      };
      if (a == "--dataset") dataset = next();
      else if (a == "--bits") bits_list = parse_list(next());
      else if (a == "--R") R = std::stoi(next());
      else if (a == "--K") K = std::stoi(next());
      else if (a == "--max-tasks") max_tasks = std::stoi(next());
      else if (a == "--prior-frames") prior_frames = std::stoi(next());
      else if (a == "--json") json_out = next();
      else {
        std::cerr << "usage: sbow_bits_sweep --dataset DIR [--bits 32,64,128,256] [--R 10] [--K 10] "
                     "[--max-tasks N] [--prior-frames N] [--json FILE]\n";
        return 2;
      }
    }
    CHANGEDET_CHECK(!dataset.empty(), "--dataset DIR is required");
    CHANGEDET_CHECK(R >= 1 && K >= 1, "--R and --K must be >= 1");
    const auto seq = Sequence::Open(dataset);
    eval::TaskSet tasks = eval::TaskSet::Read(dataset + "/tasks.json");
    if (max_tasks > 0 && static_cast<int>(tasks.tasks.size()) > max_tasks) {
      // An even subsample over the whole task list.
      std::vector<eval::Task> sub;
      for (int t = 0; t < max_tasks; ++t) sub.push_back(tasks.tasks[t * tasks.tasks.size() / max_tasks]);
      tasks.tasks = sub;
    }
    const int n = static_cast<int>(seq->size());
    std::vector<Pose> poses(n);
    for (int i = 0; i < n; ++i) {
      CHANGEDET_CHECK(seq->frame(i).pose.has_value(), dataset << ": frame " << i << " has no pose (GT needed)");
      poses[i] = *seq->frame(i).pose;
    }
    const auto t0 = Clock::now();

    // Anomaly ego-motion frames from the GT path.
    const std::vector<double> curv = curvature(poses, 10);
    std::vector<bool> anomaly(n);
    int n_anom = 0;
    for (int i = 0; i < n; ++i) n_anom += (anomaly[i] = curv[i] > 5.0) ? 1 : 0;

    // Motion prior from KLT tracks over the map.
    const int pf = prior_frames > 0 ? std::min(prior_frames, n) : n;
    KltTracker tracker;
    int width = 0;
    for (int i = 0; i < pf; ++i) {
      const cv::Mat g = seq->load_image(i, cv::IMREAD_GRAYSCALE);
      width = g.cols;
      tracker.process(g);
    }
    MotionPriorLearner learner;
    std::vector<bool> anomaly_pf(anomaly.begin(), anomaly.begin() + pf);
    std::vector<Pose> poses_pf(poses.begin(), poses.begin() + pf);
    learner.add_tracks(tracker.tracks(), anomaly_pf, width, poses_pf);
    const MotionVocabulary prior = learner.learn();
    std::printf("dataset %s: %d frames, %zu tasks, %d anomaly ego-motion frames; motion prior: %zu tracks over %d "
                "frames -> %zu features -> %zu words (%.1f s)\n",
                dataset.c_str(), n, tasks.tasks.size(), n_anom, tracker.tracks().size(), pf,
                learner.stats().features_stored, prior.size(), ms_since(t0) / 1000);

    // References per task: GT-nearest keyframes.
    std::vector<std::vector<int>> refs(tasks.tasks.size());
    std::vector<std::vector<Box>> boxes(tasks.tasks.size());
    std::map<int, Extracted> kf_cache;
    std::vector<Extracted> queries(tasks.tasks.size());
    const auto t1 = Clock::now();
    double ref_dist_sum = 0;
    for (std::size_t t = 0; t < tasks.tasks.size(); ++t) {
      const eval::Task& task = tasks.tasks[t];
      CHANGEDET_CHECK(task.query_pose || (task.query_frame >= 0 && task.query_frame < n),
                      "task " << t << ": no query pose and query_frame " << task.query_frame << " outside the map");
      const Pose qp = task.query_pose ? *task.query_pose : poses[task.query_frame];
      std::vector<std::pair<double, int>> cand;
      for (int k = 0; k < n; k += 10) {
        if (tasks.exclusion > 0 && std::abs(k - task.query_frame) <= tasks.exclusion) continue;
        const Eigen::Vector3d zq = qp.R.col(2), zk = poses[k].R.col(2);
        if (zq.dot(zk) < 0) continue;  // facing away
        cand.emplace_back((poses[k].center() - qp.center()).norm(), k);
      }
      std::sort(cand.begin(), cand.end());
      for (int r = 0; r < R && r < static_cast<int>(cand.size()); ++r) refs[t].push_back(cand[r].second);
      if (!cand.empty()) ref_dist_sum += cand[0].first;
      const cv::Mat q = cv::imread(dataset + "/" + task.query, cv::IMREAD_GRAYSCALE);
      CHANGEDET_IO_CHECK(!q.empty(), dataset << "/" << task.query << ": cannot read the query image");
      queries[t] = extract(q);
      boxes[t] = task.changes;
      eval::clip_boxes(boxes[t], q.cols, q.rows);
      for (int k : refs[t])
        if (!kf_cache.count(k)) kf_cache[k] = extract(seq->load_image(k, cv::IMREAD_GRAYSCALE));
    }
    const double extract_ms = ms_since(t1) / (tasks.tasks.size() + kf_cache.size());
    std::printf("features: %zu queries + %zu keyframes, %.1f ms per image (Harris-Laplace + SIFT); "
                "mean distance to the nearest reference %.2f m\n\n",
                tasks.tasks.size(), kf_cache.size(), extract_ms, ref_dist_sum / std::max<std::size_t>(1, tasks.tasks.size()));

    Json rows = Json::array();
    std::printf("| B | IAIR with prior | IAIR without prior | prior better / worse / equal (tasks) | "
                "score ms/query |\n|---|---|---|---|---|\n");
    for (int bits : bits_list) {
      const sbow::RandomProjection proj(bits);
      std::map<int, sbow::ImageFeatures> kf;
      for (const auto& [k, e] : kf_cache) kf[k] = to_features(e, proj, k, anomaly[k]);
      std::vector<std::vector<eval::ScoredFeature>> with(tasks.tasks.size()), without(tasks.tasks.size());
      double score_ms = 0;
      for (std::size_t t = 0; t < tasks.tasks.size(); ++t) {
        const sbow::ImageFeatures q = to_features(queries[t], proj, -1, false);
        std::vector<const sbow::ImageFeatures*> rp;
        for (int k : refs[t]) rp.push_back(&kf.at(k));
        sbow::ScorerOptions so;
        so.k = K;
        const auto ts = Clock::now();
        const auto a = sbow::score(q, rp, &prior, so);
        score_ms += ms_since(ts);
        const auto b = sbow::score(q, rp, nullptr, so);
        for (const auto& s : a) with[t].push_back({s.x, s.y, s.likelihood});
        for (const auto& s : b) without[t].push_back({s.x, s.y, s.likelihood});
      }
      const auto rw = eval::merged_rank_iair(with, boxes), ro = eval::merged_rank_iair(without, boxes);
      const auto eff = eval::prior_effect(with, without, boxes);
      std::printf("| %d | %.2f | %.2f | %d / %d / %d (of %d) | %.1f |\n", bits, rw.iair, ro.iair, eff.better,
                  eff.worse, eff.equal, eff.tasks, score_ms / std::max<std::size_t>(1, tasks.tasks.size()));
      std::fflush(stdout);
      Json j = Json::object();
      j["bits"] = bits;
      j["iair"] = rw.iair;
      j["iair_without_motion_prior"] = ro.iair;
      j["motion_prior_better_share"] = eff.better_share;
      j["boxes"] = rw.boxes;
      j["tasks"] = static_cast<int>(tasks.tasks.size());
      rows.push_back(j);
    }
    // Chance level: the same features with random likelihoods (mean over 20 draws).
    {
      cv::RNG rng(12345);
      double sum = 0;
      for (int draw = 0; draw < 20; ++draw) {
        std::vector<std::vector<eval::ScoredFeature>> rnd(tasks.tasks.size());
        for (std::size_t t = 0; t < tasks.tasks.size(); ++t)
          for (const auto& k : queries[t].keypoints) rnd[t].push_back({k.x, k.y, rng.uniform(0.0f, 1.0f)});
        sum += eval::merged_rank_iair(rnd, boxes).iair;
      }
      std::printf("| random L (chance) | %.2f | | | |\n", sum / 20);
    }
    if (!json_out.empty()) {
      Json out = Json::object();
      out["rows"] = rows;
      out.write_file(json_out);
    }
    return 0;
  } catch (const std::invalid_argument& e) {
    std::cerr << "sbow_bits_sweep: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "sbow_bits_sweep: " << e.what() << "\n";
    return 1;
  }
}
