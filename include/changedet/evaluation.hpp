// The paper's evaluation protocol (SPEC.md "Evaluation"): tasks with ground-truth change
// boxes, merged ranking of change likelihoods over all tasks, IAIR, the motion-prior
// effect, and localization rates.
#pragma once

#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "changedet/core.hpp"

namespace changedet::eval {

/// One evaluation task of tasks.json (INTERFACES.md).
struct Task {
  std::string query;             ///< path relative to the dataset folder
  int query_frame = 0;           ///< the query's place in time along the map sequence
  std::vector<Box> changes;      ///< ground-truth change boxes in the query image
  std::optional<Pose> query_pose;
};

struct TaskSet {
  /// Map frames with |frame - query_frame| <= exclusion are left out of a task's map;
  /// 0 means nothing is left out (a separate query traversal).
  int exclusion = 400;
  std::vector<Task> tasks;

  /// Reads tasks.json; errors name the file and the task. Boxes are validated
  /// (finite, x0 < x1, y0 < y1); clip them to the query image with `clip_boxes`.
  static TaskSet Read(const std::string& path);
  void write(const std::string& path) const;
};

/// Clips boxes to an image; boxes that end up empty are dropped. Returns how many were dropped.
int clip_boxes(std::vector<Box>& boxes, int width, int height);

/// A query feature's position and its likelihood of change.
struct ScoredFeature {
  float x = 0, y = 0;
  float likelihood = 0;
};

struct RankOptions {
  /// Rank given to a box that contains no feature at all (0: number of features + 1).
  double rank_of_empty_box = 0;
};

struct RankResult {
  double iair = 0;                             ///< 1 / mean(1 / box rank); smaller is better
  std::vector<std::vector<double>> box_ranks;  ///< per task, per box
  int boxes = 0;
  int boxes_without_features = 0;
  std::size_t features = 0;
};

/// Merges the features of all tasks, sorts by likelihood (descending) and ranks each box
/// by its best feature inside it. Equal likelihoods share the mid-rank of their tie group,
/// so the result does not depend on feature order. Tasks without boxes contribute features
/// (they can push other tasks' boxes down) but no boxes.
RankResult merged_rank_iair(const std::vector<std::vector<ScoredFeature>>& features,
                            const std::vector<std::vector<Box>>& boxes, const RankOptions& options = {});

/// IAIR of one task ranked on its own (for the per-task motion-prior comparison).
double task_iair(const std::vector<ScoredFeature>& features, const std::vector<Box>& boxes,
                 const RankOptions& options = {});

struct PriorEffect {
  int tasks = 0;       ///< tasks with at least one box
  int better = 0;      ///< with-prior IAIR strictly smaller
  int worse = 0;
  int equal = 0;
  double better_share = 0;  ///< better / tasks
};

/// Compares per-task IAIR with and without the motion prior.
PriorEffect prior_effect(const std::vector<std::vector<ScoredFeature>>& with_prior,
                         const std::vector<std::vector<ScoredFeature>>& without_prior,
                         const std::vector<std::vector<Box>>& boxes);

struct LocalizationStats {
  int tasks = 0;
  double top1 = 0, top2 = 0, top5 = 0, top10 = 0;  ///< share of tasks with a correct frame in the top k
  std::vector<double> top1_error_m;                 ///< per task (NaN without poses)
  double median_top1_error_m = 0;
};

/// `ranked[t]` = retrieved map frames of task t, best first; `correct(t, frame)` says
/// whether a frame is a correct localization for task t; `error_m(t, frame)` the distance
/// between the query's viewpoint and the frame's (NaN when unknown).
LocalizationStats localization_stats(const std::vector<std::vector<int>>& ranked,
                                     const std::function<bool(std::size_t, int)>& correct,
                                     const std::function<double(std::size_t, int)>& error_m);

/// INTERFACES.md's rule: correct when the frame's pose is within `radius_m` of the
/// query's pose (task.query_pose, else the pose of task.query_frame); without poses,
/// when the frame lies within exclusion + 1 frames of query_frame.
bool is_correct_localization(const Task& task, int frame, const std::vector<std::optional<Pose>>& map_poses,
                             int exclusion, double radius_m);
/// Distance in metres between the query's viewpoint and the frame's; NaN without poses.
double localization_error_m(const Task& task, int frame, const std::vector<std::optional<Pose>>& map_poses);

}  // namespace changedet::eval
