#include "changedet/evaluation.hpp"

#include <algorithm>
#include <cmath>
#include <iomanip>
#include <map>
#include <mutex>
#include <numeric>
#include <utility>

namespace changedet::eval {

namespace {

Box box_from_json(const Json& j, const std::string& where) {
  CHANGEDET_IO_CHECK(j.is_array() && j.size() == 4, where << ": a change box must be [x0, y0, x1, y1]");
  double v[4];
  for (std::size_t k = 0; k < 4; ++k) {
    CHANGEDET_IO_CHECK(j.at(k).is_number(), where << ": box coordinate " << k << " is not a number");
    v[k] = j.at(k).as_number();
  }
  CHANGEDET_IO_CHECK(v[0] < v[2] && v[1] < v[3], where << ": box [" << v[0] << ", " << v[1] << ", " << v[2] << ", "
                                                       << v[3] << "] is empty or inverted");
  return Box(v[0], v[1], v[2], v[3]);
}

}  // namespace

TaskSet TaskSet::Read(const std::string& path) {
  const Json j = Json::parse_file(path);
  TaskSet ts;
  try {
    CHANGEDET_IO_CHECK(j.is_object(), path << ": expected a JSON object");
    if (j.contains("exclusion")) ts.exclusion = static_cast<int>(j.at("exclusion").as_int());
    CHANGEDET_IO_CHECK(ts.exclusion >= 0, path << ": exclusion must be >= 0, got " << ts.exclusion);
    const auto& tasks = j.at("tasks").as_array();
    for (std::size_t i = 0; i < tasks.size(); ++i) {
      const std::string where = path + ": task " + std::to_string(i);
      const Json& t = tasks[i];
      Task task;
      task.query = t.at("query").as_string();
      CHANGEDET_IO_CHECK(!task.query.empty(), where << ": empty query path");
      task.query_frame = static_cast<int>(t.at("query_frame").as_int());
      CHANGEDET_IO_CHECK(task.query_frame >= 0, where << ": query_frame must be >= 0");
      if (t.contains("changes")) {
        for (const Json& b : t.at("changes").as_array()) task.changes.push_back(box_from_json(b, where));
      }
      if (t.contains("query_stamp")) {
        task.query_stamp = t.at("query_stamp").as_number();
        CHANGEDET_IO_CHECK(std::isfinite(*task.query_stamp) && *task.query_stamp >= 0,
                           where << ": query_stamp must be a finite time >= 0 s");
        if (t.contains("query_topic")) task.query_topic = t.at("query_topic").as_string();
      } else {
        CHANGEDET_IO_CHECK(!t.contains("query_topic"), where << ": query_topic without query_stamp");
      }
      if (t.contains("query_pose") && !t.at("query_pose").is_null()) {
        const Json& p = t.at("query_pose");
        CHANGEDET_IO_CHECK(p.is_array() && p.size() == 12, where << ": query_pose must have 12 numbers");
        std::array<double, 12> a{};
        for (std::size_t k = 0; k < 12; ++k) a[k] = p.at(k).as_number();
        task.query_pose = Pose::from_row_major(a);
      }
      ts.tasks.push_back(std::move(task));
    }
  } catch (const std::invalid_argument& e) {
    // Wrong JSON types or missing keys: a file problem, named as such.
    throw IoError(path + ": " + e.what());
  }
  return ts;
}

struct TaskQueryReader::Bags {
  std::mutex mutex;
  std::map<std::pair<std::string, std::string>, std::shared_ptr<const Sequence>> open;  // (path, topic)
};

TaskQueryReader::TaskQueryReader(std::string dataset_dir)
    : dataset_dir_(std::move(dataset_dir)), bags_(std::make_unique<Bags>()) {}
TaskQueryReader::~TaskQueryReader() = default;

cv::Mat TaskQueryReader::read(const Task& task, int imread_flags) const {
  const std::string path = dataset_dir_ + "/" + task.query;
  if (!task.query_stamp) return read_image_file(path, imread_flags);
  std::shared_ptr<const Sequence> bag;
  {
    std::lock_guard<std::mutex> lock(bags_->mutex);
    auto& slot = bags_->open[{path, task.query_topic}];
    if (!slot) {
      SequenceOptions so;
      so.topic = task.query_topic;
      so.pose_topic = "none";
      slot = Sequence::Open(path, so);
    }
    bag = slot;
  }
  CHANGEDET_IO_CHECK(bag->size() > 0, path << ": no image messages");
  // Frames are in stamp order: the nearest stamp by binary search.
  std::size_t lo = 0, hi = bag->size();
  while (hi - lo > 1) {
    const std::size_t mid = (lo + hi) / 2;
    (bag->frame(mid).timestamp <= *task.query_stamp ? lo : hi) = mid;
  }
  std::size_t best = lo;
  if (lo + 1 < bag->size() &&
      std::abs(bag->frame(lo + 1).timestamp - *task.query_stamp) < std::abs(bag->frame(lo).timestamp - *task.query_stamp))
    best = lo + 1;
  const double nearest = bag->frame(best).timestamp;
  CHANGEDET_IO_CHECK(std::abs(nearest - *task.query_stamp) <= 1e-3,
                     path << ": no image at stamp " << std::setprecision(17) << *task.query_stamp << " s"
                          << (task.query_topic.empty() ? "" : " on " + task.query_topic) << " (the nearest is at "
                          << nearest << " s)");
  return bag->load_image(best, imread_flags);
}

void TaskSet::write(const std::string& path) const {
  Json j = Json::object();
  j["exclusion"] = exclusion;
  Json arr = Json::array();
  for (const Task& t : tasks) {
    Json o = Json::object();
    o["query"] = t.query;
    o["query_frame"] = t.query_frame;
    if (t.query_stamp) {
      o["query_stamp"] = *t.query_stamp;
      if (!t.query_topic.empty()) o["query_topic"] = t.query_topic;
    }
    Json ch = Json::array();
    for (const Box& b : t.changes) ch.push_back(Json(std::vector<double>{b.x0, b.y0, b.x1, b.y1}));
    o["changes"] = ch;
    if (t.query_pose) {
      const auto a = t.query_pose->to_row_major();
      o["query_pose"] = std::vector<double>(a.begin(), a.end());
    }
    arr.push_back(o);
  }
  j["tasks"] = arr;
  j.write_file(path);
}

int clip_boxes(std::vector<Box>& boxes, int width, int height) {
  CHANGEDET_CHECK(width > 0 && height > 0, "clip_boxes: image size must be positive, got " << width << "x" << height);
  int dropped = 0;
  std::vector<Box> out;
  for (const Box& b : boxes) {
    const Box c = b.clipped(width, height);
    if (c.empty()) {
      ++dropped;
    } else {
      out.push_back(c);
    }
  }
  boxes = std::move(out);
  return dropped;
}

RankResult merged_rank_iair(const std::vector<std::vector<ScoredFeature>>& features,
                            const std::vector<std::vector<Box>>& boxes, const RankOptions& options) {
  CHANGEDET_CHECK(features.size() == boxes.size(), "merged_rank_iair: " << features.size() << " feature lists for "
                                                                        << boxes.size() << " box lists");
  RankResult r;
  // All likelihoods, sorted descending, give each value its mid-rank among ties.
  std::vector<float> all;
  for (const auto& f : features) {
    for (const auto& x : f) {
      CHANGEDET_CHECK(std::isfinite(x.likelihood), "merged_rank_iair: non-finite likelihood");
      all.push_back(x.likelihood);
    }
  }
  r.features = all.size();
  std::sort(all.begin(), all.end(), std::greater<float>());
  const auto mid_rank = [&](float v) {
    const auto lo = std::lower_bound(all.begin(), all.end(), v, std::greater<float>());
    const auto hi = std::upper_bound(all.begin(), all.end(), v, std::greater<float>());
    const double first = static_cast<double>(lo - all.begin()) + 1.0;
    const double last = static_cast<double>(hi - all.begin());
    return 0.5 * (first + last);
  };
  const double empty_rank = options.rank_of_empty_box > 0 ? options.rank_of_empty_box : double(all.size()) + 1.0;
  double inv_sum = 0;
  r.box_ranks.resize(boxes.size());
  for (std::size_t t = 0; t < boxes.size(); ++t) {
    for (const Box& b : boxes[t]) {
      bool found = false;
      float best = 0;
      for (const auto& f : features[t]) {
        if (b.contains(f.x, f.y) && (!found || f.likelihood > best)) {
          best = f.likelihood;
          found = true;
        }
      }
      const double rank = found ? mid_rank(best) : empty_rank;
      if (!found) ++r.boxes_without_features;
      r.box_ranks[t].push_back(rank);
      inv_sum += 1.0 / rank;
      ++r.boxes;
    }
  }
  r.iair = r.boxes > 0 ? r.boxes / inv_sum : 0.0;
  return r;
}

double task_iair(const std::vector<ScoredFeature>& features, const std::vector<Box>& boxes,
                 const RankOptions& options) {
  return merged_rank_iair({features}, {boxes}, options).iair;
}

double ideal_iair(int boxes) {
  CHANGEDET_CHECK(boxes >= 0, "ideal_iair: box count must be >= 0, got " << boxes);
  if (boxes == 0) return 0.0;
  double harmonic = 0;
  for (int k = 1; k <= boxes; ++k) harmonic += 1.0 / k;
  return boxes / harmonic;
}

double median_box_rank(const RankResult& ranks) {
  std::vector<double> all;
  for (const auto& task : ranks.box_ranks) all.insert(all.end(), task.begin(), task.end());
  if (all.empty()) return std::nan("");
  std::sort(all.begin(), all.end());
  const std::size_t n = all.size();
  return n % 2 ? all[n / 2] : 0.5 * (all[n / 2 - 1] + all[n / 2]);
}

double feature_auc(const std::vector<std::vector<ScoredFeature>>& features,
                   const std::vector<std::vector<Box>>& boxes) {
  CHANGEDET_CHECK(features.size() == boxes.size(),
                  "feature_auc: " << features.size() << " feature lists for " << boxes.size() << " box lists");
  // (likelihood, positive) of every feature, sorted ascending for the rank sum.
  std::vector<std::pair<float, bool>> all;
  for (std::size_t t = 0; t < features.size(); ++t) {
    for (const auto& f : features[t]) {
      CHANGEDET_CHECK(std::isfinite(f.likelihood), "feature_auc: non-finite likelihood in task " << t);
      const bool inside = std::any_of(boxes[t].begin(), boxes[t].end(),
                                      [&](const Box& b) { return b.contains(f.x, f.y); });
      all.emplace_back(f.likelihood, inside);
    }
  }
  std::sort(all.begin(), all.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  double positives = 0, rank_sum = 0;
  for (std::size_t i = 0; i < all.size();) {
    std::size_t j = i;
    while (j < all.size() && all[j].first == all[i].first) ++j;
    const double mid = 0.5 * (double(i + 1) + double(j));  // ranks i+1..j share their mean
    for (std::size_t k = i; k < j; ++k) {
      if (all[k].second) {
        positives += 1;
        rank_sum += mid;
      }
    }
    i = j;
  }
  const double negatives = double(all.size()) - positives;
  if (positives == 0 || negatives == 0) return std::nan("");
  return (rank_sum - positives * (positives + 1) / 2) / (positives * negatives);
}

RegionMetrics region_metrics(const std::vector<std::vector<ScoredRegion>>& regions,
                             const std::vector<std::vector<Box>>& boxes, double iou) {
  CHANGEDET_CHECK(regions.size() == boxes.size(),
                  "region_metrics: " << regions.size() << " region lists for " << boxes.size() << " box lists");
  CHANGEDET_CHECK(iou > 0 && iou <= 1, "region_metrics: iou must be in (0, 1], got " << iou);
  RegionMetrics m;
  struct Ref {
    float score;
    std::size_t task, index;
  };
  std::vector<Ref> order;
  for (std::size_t t = 0; t < regions.size(); ++t) {
    m.boxes += static_cast<int>(boxes[t].size());
    for (std::size_t i = 0; i < regions[t].size(); ++i) {
      CHANGEDET_CHECK(std::isfinite(regions[t][i].score),
                      "region_metrics: non-finite score of region " << i << " of task " << t);
      order.push_back({regions[t][i].score, t, i});
    }
  }
  m.regions = static_cast<int>(order.size());
  m.best_f1_threshold = std::nan("");
  if (m.boxes == 0) return m;
  // Built in task, index order, so the stable sort breaks score ties by task, then index.
  std::stable_sort(order.begin(), order.end(), [](const Ref& a, const Ref& b) { return a.score > b.score; });

  std::vector<std::vector<bool>> matched(boxes.size());
  for (std::size_t t = 0; t < boxes.size(); ++t) matched[t].assign(boxes[t].size(), false);
  std::vector<bool> hit(order.size(), false);
  for (std::size_t k = 0; k < order.size(); ++k) {
    const Box& r = regions[order[k].task][order[k].index].box;
    const auto& gt = boxes[order[k].task];
    auto& used = matched[order[k].task];
    double best = -1;
    std::size_t best_j = 0;
    for (std::size_t j = 0; j < gt.size(); ++j) {
      if (used[j]) continue;
      const double v = r.iou(gt[j]);
      if (v > best) {
        best = v;
        best_j = j;
      }
    }
    if (best >= iou) {
      used[best_j] = true;
      hit[k] = true;
    }
  }

  const double n_boxes = m.boxes;
  std::vector<double> precision(order.size()), recall(order.size());
  double tp = 0;
  for (std::size_t k = 0; k < order.size(); ++k) {
    if (hit[k]) tp += 1;
    precision[k] = tp / double(k + 1);
    recall[k] = tp / n_boxes;
    // A threshold is possible only after the last region of a tie group.
    const bool group_end = k + 1 == order.size() || order[k + 1].score != order[k].score;
    if (group_end && tp > 0) {
      const double f1 = 2 * precision[k] * recall[k] / (precision[k] + recall[k]);
      if (f1 > m.best_f1) {
        m.best_f1 = f1;
        m.best_f1_threshold = order[k].score;
        m.precision_at_best = precision[k];
        m.recall_at_best = recall[k];
      }
    }
  }
  // Interpolate: precision made non-increasing from the right, then summed over recall steps.
  double running_max = 0;
  for (std::size_t k = order.size(); k-- > 0;) {
    running_max = std::max(running_max, precision[k]);
    if (hit[k]) m.ap += running_max / n_boxes;
  }
  return m;
}

PriorEffect prior_effect(const std::vector<std::vector<ScoredFeature>>& with_prior,
                         const std::vector<std::vector<ScoredFeature>>& without_prior,
                         const std::vector<std::vector<Box>>& boxes) {
  CHANGEDET_CHECK(with_prior.size() == boxes.size() && without_prior.size() == boxes.size(),
                  "prior_effect: task counts differ (" << with_prior.size() << ", " << without_prior.size() << ", "
                                                       << boxes.size() << ")");
  PriorEffect e;
  for (std::size_t t = 0; t < boxes.size(); ++t) {
    if (boxes[t].empty()) continue;
    ++e.tasks;
    const double a = task_iair(with_prior[t], boxes[t]);
    const double b = task_iair(without_prior[t], boxes[t]);
    if (a < b) {
      ++e.better;
    } else if (a > b) {
      ++e.worse;
    } else {
      ++e.equal;
    }
  }
  e.better_share = e.tasks > 0 ? double(e.better) / e.tasks : 0.0;
  return e;
}

LocalizationStats localization_stats(const std::vector<std::vector<int>>& ranked,
                                     const std::function<bool(std::size_t, int)>& correct,
                                     const std::function<double(std::size_t, int)>& error_m) {
  LocalizationStats s;
  s.tasks = static_cast<int>(ranked.size());
  int hits[4] = {0, 0, 0, 0};
  const int ks[4] = {1, 2, 5, 10};
  std::vector<double> finite_errors;
  for (std::size_t t = 0; t < ranked.size(); ++t) {
    int first_correct = -1;
    for (std::size_t i = 0; i < ranked[t].size() && i < 10; ++i) {
      if (correct(t, ranked[t][i])) {
        first_correct = static_cast<int>(i);
        break;
      }
    }
    for (int k = 0; k < 4; ++k)
      if (first_correct >= 0 && first_correct < ks[k]) ++hits[k];
    const double err = ranked[t].empty() ? std::nan("") : error_m(t, ranked[t][0]);
    s.top1_error_m.push_back(err);
    if (std::isfinite(err)) finite_errors.push_back(err);
  }
  if (s.tasks > 0) {
    s.top1 = double(hits[0]) / s.tasks;
    s.top2 = double(hits[1]) / s.tasks;
    s.top5 = double(hits[2]) / s.tasks;
    s.top10 = double(hits[3]) / s.tasks;
  }
  if (!finite_errors.empty()) {
    std::sort(finite_errors.begin(), finite_errors.end());
    const std::size_t n = finite_errors.size();
    s.median_top1_error_m = n % 2 ? finite_errors[n / 2] : 0.5 * (finite_errors[n / 2 - 1] + finite_errors[n / 2]);
  } else {
    s.median_top1_error_m = std::nan("");
  }
  return s;
}

namespace {
std::optional<Eigen::Vector3d> query_position(const Task& task, const std::vector<std::optional<Pose>>& map_poses) {
  if (task.query_pose) return task.query_pose->center();
  if (task.query_frame >= 0 && static_cast<std::size_t>(task.query_frame) < map_poses.size() &&
      map_poses[task.query_frame])
    return map_poses[task.query_frame]->center();
  return std::nullopt;
}
}  // namespace

double localization_error_m(const Task& task, int frame, const std::vector<std::optional<Pose>>& map_poses) {
  const auto q = query_position(task, map_poses);
  if (!q || frame < 0 || static_cast<std::size_t>(frame) >= map_poses.size() || !map_poses[frame]) return std::nan("");
  return (map_poses[frame]->center() - *q).norm();
}

bool is_correct_localization(const Task& task, int frame, const std::vector<std::optional<Pose>>& map_poses,
                             int exclusion, double radius_m) {
  const double err = localization_error_m(task, frame, map_poses);
  if (std::isfinite(err)) return err <= radius_m;
  return std::abs(frame - task.query_frame) <= exclusion + 1;
}

}  // namespace changedet::eval
