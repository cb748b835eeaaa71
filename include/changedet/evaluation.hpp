// The paper's evaluation protocol (SPEC.md "Evaluation"): tasks with ground-truth change
// boxes, merged ranking of change likelihoods over all tasks, IAIR, the motion-prior
// effect, and localization rates.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "changedet/core.hpp"

namespace changedet::eval {

/// One evaluation task of tasks.json (INTERFACES.md).
struct Task {
  std::string query;             ///< path relative to the dataset folder (an image, or a bag with query_stamp)
  int query_frame = 0;           ///< the query's place in time along the map sequence
  std::vector<Box> changes;      ///< ground-truth change boxes in the query image
  std::optional<Pose> query_pose;
  /// A query inside a ROS bag (`query` names the bag): the image message on `query_topic`
  /// ("" = the bag's only image topic) whose stamp is `query_stamp` seconds (within 1 ms).
  std::optional<double> query_stamp;
  std::string query_topic;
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

/// Reads tasks' query images: an image file, or an image message of a bag (Task::query_stamp),
/// each bag opened once per topic and kept. Thread-safe. IoError naming the task's query on a
/// missing file, a missing topic or no image within 1 ms of the stamp (naming the nearest).
class TaskQueryReader {
 public:
  explicit TaskQueryReader(std::string dataset_dir);
  ~TaskQueryReader();
  cv::Mat read(const Task& task, int imread_flags = 1) const;

 private:
  struct Bags;
  std::string dataset_dir_;
  std::unique_ptr<Bags> bags_;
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

// ---- Quality measures (docs/evaluation.md "Quality measures") ----

/// The best possible IAIR for `boxes` boxes: n / H_n with H_n = 1 + 1/2 + ... + 1/n
/// (every box's best feature above all other features, the boxes taking ranks 1..n).
/// 0 boxes give 0 (as merged_rank_iair's IAIR); a negative count throws std::invalid_argument.
double ideal_iair(int boxes);

/// Median of the merged ranks of all boxes of all tasks (RankResult::box_ranks, boxes
/// without a feature included at their rank); the mean of the two middle ranks for an even
/// count. NaN when there are no boxes.
double median_box_rank(const RankResult& ranks);

/// ROC AUC of the likelihood: positives are the features inside any ground-truth box of
/// their own task (Box::contains, x0/y0 inclusive, x1/y1 exclusive, as merged_rank_iair),
/// negatives all other features, of all tasks together. Computed as the Mann-Whitney
/// statistic with mid-ranks, so a tie between a positive and a negative counts 1/2:
/// 1 = every positive above every negative, 0.5 = chance (or all scores equal), 0 = inverted.
/// NaN when there are no positives or no negatives (the AUC is undefined; print it as such).
/// Throws std::invalid_argument when the task counts differ or a likelihood is not finite.
double feature_auc(const std::vector<std::vector<ScoredFeature>>& features,
                   const std::vector<std::vector<Box>>& boxes);

/// A detected change region of a query image and its score (higher = more likely a change).
struct ScoredRegion {
  Box box;
  float score = 0;
  int features = 0;  ///< features the region was made from (informational; not used by region_metrics)
};

struct RegionMetrics {
  double ap = 0;                  ///< area under the interpolated precision-recall curve
  double best_f1 = 0;             ///< best F1 over all score thresholds
  double best_f1_threshold = 0;   ///< regions with score >= this give best_f1 (NaN when best_f1 is 0)
  double precision_at_best = 0;   ///< precision and recall at that threshold
  double recall_at_best = 0;
  int regions = 0;                ///< regions of all tasks
  int boxes = 0;                  ///< ground-truth boxes of all tasks
};

/// Region detection quality over a dataset. The regions of all tasks are merged and sorted
/// by score, descending; equal scores keep task order, then the order within the task (a
/// stable sort). In that order each region is matched greedily: among the ground-truth boxes
/// of its own task not yet matched, the one of highest IoU (Box::iou; the first on equal
/// IoU); the region is a true positive when that IoU >= `iou`, and the box is then matched.
/// Otherwise it is a false positive, so a second detection of an already matched box is one.
/// AP (VOC 2010+ "all points"): precision after each region, made non-increasing from the
/// right (each precision replaced by the largest at any later position), summed over the
/// recall steps (1 / boxes at each true positive). Best F1 = max over thresholds of
/// 2 P R / (P + R); a threshold is the score of the last region included, and a tie group
/// of equal scores is included whole (cuts are only made between different scores); among
/// equal F1 the highest threshold wins. No ground-truth boxes: ap = best_f1 = 0 (and the
/// threshold NaN). Throws std::invalid_argument when the task counts differ, a score is
/// not finite, or `iou` is not in (0, 1].
RegionMetrics region_metrics(const std::vector<std::vector<ScoredRegion>>& regions,
                             const std::vector<std::vector<Box>>& boxes, double iou);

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
