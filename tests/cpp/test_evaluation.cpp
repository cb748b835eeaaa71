#include <cmath>
#include <fstream>

#include "changedet/evaluation.hpp"
#include "reliability.hpp"
#include "test_util.hpp"

using namespace changedet;
using namespace changedet::eval;

TEST_CASE("merged ranking: a box's rank is its best feature's, IAIR = 1/mean(1/rank)", "[evaluation]") {
  // Task 0: features with L 0.9 (in box), 0.5; task 1: 0.7 (in box), 0.1.
  const std::vector<std::vector<ScoredFeature>> f = {{{5, 5, 0.9f}, {50, 50, 0.5f}}, {{5, 5, 0.7f}, {60, 60, 0.1f}}};
  const std::vector<std::vector<Box>> b = {{Box(0, 0, 10, 10)}, {Box(0, 0, 10, 10)}};
  const RankResult r = merged_rank_iair(f, b);
  REQUIRE(r.features == 4);
  REQUIRE(r.box_ranks[0][0] == 1.0);
  REQUIRE(r.box_ranks[1][0] == 2.0);  // 0.7 is second in the merged list
  REQUIRE(r.iair == Approx(2.0 / (1.0 + 0.5)));
  // Per task, both boxes are first.
  REQUIRE(task_iair(f[1], b[1]) == 1.0);
}

TEST_CASE("merged ranking: ties share the mid-rank, empty boxes rank last", "[evaluation]") {
  const std::vector<std::vector<ScoredFeature>> f = {{{1, 1, 0.5f}, {20, 20, 0.5f}, {30, 30, 0.5f}, {40, 40, 0.1f}}};
  const std::vector<std::vector<Box>> b = {{Box(0, 0, 5, 5), Box(100, 100, 110, 110)}};
  const RankResult r = merged_rank_iair(f, b);
  REQUIRE(r.box_ranks[0][0] == 2.0);  // ranks 1..3 tie
  REQUIRE(r.box_ranks[0][1] == 5.0);  // no feature inside: features + 1
  REQUIRE(r.boxes_without_features == 1);
  REQUIRE_THROWS_AS(merged_rank_iair(f, {}), std::invalid_argument);
}

TEST_CASE("prior effect counts tasks where the prior ranks the boxes better", "[evaluation]") {
  const std::vector<std::vector<Box>> b = {{Box(0, 0, 10, 10)}, {Box(0, 0, 10, 10)}, {}};
  const std::vector<std::vector<ScoredFeature>> with = {{{5, 5, 2}, {50, 50, 1}}, {{5, 5, 1}, {50, 50, 2}}, {}};
  const std::vector<std::vector<ScoredFeature>> without = {{{5, 5, 1}, {50, 50, 2}}, {{5, 5, 1}, {50, 50, 2}}, {}};
  const PriorEffect e = prior_effect(with, without, b);
  REQUIRE(e.tasks == 2);
  REQUIRE(e.better == 1);
  REQUIRE(e.equal == 1);
  REQUIRE(e.better_share == 0.5);
}

TEST_CASE("localization rates and errors", "[evaluation]") {
  std::vector<std::optional<Pose>> poses;
  for (int i = 0; i < 100; ++i) poses.emplace_back(Pose(Eigen::Matrix3d::Identity(), Eigen::Vector3d(i, 0, 0)));
  Task t;
  t.query_frame = 10;
  t.query_pose = Pose(Eigen::Matrix3d::Identity(), Eigen::Vector3d(50, 0, 0));
  REQUIRE(is_correct_localization(t, 55, poses, 400, 10));
  REQUIRE_FALSE(is_correct_localization(t, 70, poses, 400, 10));
  REQUIRE(localization_error_m(t, 53, poses) == Approx(3));
  Task np;
  np.query_frame = 10;
  std::vector<std::optional<Pose>> none(100);
  REQUIRE(is_correct_localization(np, 15, none, 4, 10));
  REQUIRE_FALSE(is_correct_localization(np, 16, none, 4, 10));
  REQUIRE(std::isnan(localization_error_m(np, 15, none)));

  const std::vector<std::vector<int>> ranked = {{55, 1, 2}, {1, 2, 52}, {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 50}};
  const auto s = localization_stats(
      ranked, [&](std::size_t, int f) { return is_correct_localization(t, f, poses, 400, 10); },
      [&](std::size_t, int f) { return localization_error_m(t, f, poses); });
  REQUIRE(s.tasks == 3);
  REQUIRE(s.top1 == Approx(1.0 / 3));
  REQUIRE(s.top2 == Approx(1.0 / 3));
  REQUIRE(s.top5 == Approx(2.0 / 3));
  REQUIRE(s.top10 == Approx(2.0 / 3));  // the third task's hit is 11th
  REQUIRE(s.median_top1_error_m == Approx(49));
}

TEST_CASE("tasks.json reads, validates and round-trips", "[evaluation]") {
  const std::string dir = test::temp_dir("tasks");
  std::ofstream(dir + "/tasks.json") << R"({"exclusion": 400, "tasks": [
    {"query": "images/000123.png", "query_frame": 123, "changes": [[1, 2, 30, 40], [-5, 10, 2000, 20]],
     "query_pose": [1,0,0,5, 0,1,0,0, 0,0,1,7]},
    {"query": "query/000001.png", "query_frame": 5, "changes": []}]})";
  const TaskSet ts = TaskSet::Read(dir + "/tasks.json");
  REQUIRE(ts.exclusion == 400);
  REQUIRE(ts.tasks.size() == 2);
  REQUIRE(ts.tasks[0].changes.size() == 2);
  REQUIRE(ts.tasks[0].query_pose->t.z() == 7);
  auto boxes = ts.tasks[0].changes;
  REQUIRE(clip_boxes(boxes, 640, 15) == 0);
  REQUIRE(boxes[1].x0 == 0);
  REQUIRE(boxes[1].x1 == 640);
  REQUIRE(boxes[1].y1 == 15);
  ts.write(dir + "/again.json");
  REQUIRE(TaskSet::Read(dir + "/again.json").tasks[0].changes[0].x1 == 30);

  std::ofstream(dir + "/bad1.json") << R"({"tasks": [{"query": "a.png", "query_frame": 1, "changes": [[5, 5, 1, 1]]}]})";
  REQUIRE_THROWS_WITH(TaskSet::Read(dir + "/bad1.json"), Catch::Contains("bad1.json") && Catch::Contains("task 0"));
  std::ofstream(dir + "/bad2.json") << R"({"tasks": [{"query": 3, "query_frame": 1}]})";
  REQUIRE_THROWS_AS(TaskSet::Read(dir + "/bad2.json"), IoError);
  std::ofstream(dir + "/bad3.json") << R"({"tasks": [{"query": "a", "query_frame": -4}]})";
  REQUIRE_THROWS_WITH(TaskSet::Read(dir + "/bad3.json"), Catch::Contains("query_frame"));
}

TEST_CASE("tasks.json may name a query by bag topic and stamp", "[evaluation]") {
  const std::string dir = test::temp_dir("tasks_stamp");
  std::ofstream(dir + "/tasks.json") << R"({"exclusion": 0, "tasks": [
    {"query": "run.bag", "query_frame": 12, "query_stamp": 1634567890.125, "query_topic": "/cam/image_raw"},
    {"query": "run.bag", "query_frame": 13, "query_stamp": 7},
    {"query": "images/a.png", "query_frame": 14}]})";
  const TaskSet ts = TaskSet::Read(dir + "/tasks.json");
  REQUIRE(ts.tasks[0].query_stamp == 1634567890.125);
  REQUIRE(ts.tasks[0].query_topic == "/cam/image_raw");
  REQUIRE(ts.tasks[1].query_stamp == 7.0);
  REQUIRE(ts.tasks[1].query_topic.empty());
  REQUIRE(!ts.tasks[2].query_stamp);
  ts.write(dir + "/again.json");
  const TaskSet back = TaskSet::Read(dir + "/again.json");
  for (std::size_t i = 0; i < 3; ++i) {
    REQUIRE(back.tasks[i].query_stamp == ts.tasks[i].query_stamp);
    REQUIRE(back.tasks[i].query_topic == ts.tasks[i].query_topic);
  }
  std::ofstream(dir + "/bad1.json") << R"({"tasks": [{"query": "a.bag", "query_frame": 1, "query_stamp": -1}]})";
  REQUIRE_THROWS_WITH(TaskSet::Read(dir + "/bad1.json"), Catch::Contains("task 0") && Catch::Contains("query_stamp"));
  std::ofstream(dir + "/bad2.json") << R"({"tasks": [{"query": "a.png", "query_frame": 1, "query_topic": "/x"}]})";
  REQUIRE_THROWS_WITH(TaskSet::Read(dir + "/bad2.json"), Catch::Contains("query_topic without query_stamp"));
  // A file query reads as before; a missing bag is an IoError naming it.
  const TaskQueryReader reader(dir);
  REQUIRE_THROWS_WITH(reader.read(ts.tasks[0]), Catch::Contains("run.bag"));
  REQUIRE_THROWS_WITH(reader.read(ts.tasks[2]), Catch::Contains("a.png"));
}

TEST_CASE("TaskSet::write keeps boxes and poses exact (fuzz finding)", "[evaluation]") {
  // Found by fuzz_tasks: with 9 written digits, a box [1.0000000001, 0, 1.0000000002, 1]
  // came back empty (rejected) and pose entries came back rounded.
  const std::string dir = test::temp_dir("tasks_exact");
  TaskSet ts;
  Task t;
  t.query = "q.png";
  t.query_frame = 3;
  t.changes = {Box(1.0000000001, 0, 1.0000000002, 1)};
  std::array<double, 12> p{};
  for (int i = 0; i < 12; ++i) p[i] = 0.002171896879445522 * (i + 1) + 1.0 / 3.0;
  t.query_pose = Pose::from_row_major(p);
  ts.tasks.push_back(t);
  ts.write(dir + "/t.json");
  const TaskSet back = TaskSet::Read(dir + "/t.json");
  REQUIRE(back.tasks.size() == 1);
  REQUIRE(back.tasks[0].changes[0].x0 == t.changes[0].x0);
  REQUIRE(back.tasks[0].changes[0].x1 == t.changes[0].x1);
  REQUIRE(back.tasks[0].query_pose->to_row_major() == p);
  test::fixed("fuzz_tasks: TaskSet::write could write a box that TaskSet::Read rejects (rounded to an empty box) "
              "and rounded poses; tasks.json now keeps every number exactly");
}

TEST_CASE("ideal IAIR is n / H_n", "[evaluation][quality]") {
  REQUIRE(ideal_iair(0) == 0.0);
  REQUIRE(ideal_iair(1) == 1.0);
  REQUIRE(ideal_iair(2) == Approx(2.0 / 1.5));
  REQUIRE(ideal_iair(3) == Approx(3.0 / (11.0 / 6.0)));  // 18/11
  REQUIRE_THROWS_AS(ideal_iair(-1), std::invalid_argument);
  // It is what merged_rank_iair gives when each box's feature is above all others.
  const std::vector<std::vector<ScoredFeature>> f = {{{5, 5, 0.9f}, {25, 5, 0.8f}, {99, 99, 0.1f}}, {{5, 5, 0.7f}}};
  const std::vector<std::vector<Box>> b = {{Box(0, 0, 10, 10), Box(20, 0, 30, 10)}, {Box(0, 0, 10, 10)}};
  REQUIRE(merged_rank_iair(f, b).iair == Approx(ideal_iair(3)));
}

TEST_CASE("median box rank over all tasks' boxes", "[evaluation][quality]") {
  RankResult odd;
  odd.box_ranks = {{3, 1}, {7}};  // 1 3 7
  REQUIRE(median_box_rank(odd) == 3.0);
  RankResult even;
  even.box_ranks = {{4, 1}, {}, {10, 2}};  // 1 2 4 10
  REQUIRE(median_box_rank(even) == 3.0);
  RankResult none;
  none.box_ranks = {{}, {}};
  REQUIRE(std::isnan(median_box_rank(none)));
  // From merged_rank_iair: ranks 1 (L 0.9) and 4 (empty box: 3 features + 1).
  const std::vector<std::vector<ScoredFeature>> f = {{{5, 5, 0.9f}, {50, 50, 0.5f}, {60, 60, 0.4f}}};
  const std::vector<std::vector<Box>> b = {{Box(0, 0, 10, 10), Box(100, 100, 110, 110)}};
  REQUIRE(median_box_rank(merged_rank_iair(f, b)) == 2.5);
}

TEST_CASE("feature AUC: perfect, inverted, tied", "[evaluation][quality]") {
  const std::vector<std::vector<Box>> b = {{Box(0, 0, 10, 10)}};
  REQUIRE(feature_auc({{{1, 1, 0.9f}, {2, 2, 0.8f}, {50, 50, 0.3f}, {60, 60, 0.1f}}}, b) == 1.0);
  REQUIRE(feature_auc({{{1, 1, 0.1f}, {2, 2, 0.2f}, {50, 50, 0.8f}, {60, 60, 0.9f}}}, b) == 0.0);
  REQUIRE(feature_auc({{{1, 1, 0.5f}, {2, 2, 0.5f}, {50, 50, 0.5f}, {60, 60, 0.5f}}}, b) == 0.5);
  // Undefined without positives or without negatives.
  REQUIRE(std::isnan(feature_auc({{{50, 50, 0.5f}, {60, 60, 0.4f}}}, b)));
  REQUIRE(std::isnan(feature_auc({{{1, 1, 0.5f}, {2, 2, 0.4f}}}, b)));
  REQUIRE(std::isnan(feature_auc({{}}, b)));
  REQUIRE_THROWS_AS(feature_auc({{}, {}}, b), std::invalid_argument);
  REQUIRE_THROWS_AS(feature_auc({{{1, 1, std::nanf("")}}}, b), std::invalid_argument);
}

TEST_CASE("feature AUC: mixed case over tasks, own-task boxes, exclusive edges", "[evaluation][quality]") {
  const std::vector<std::vector<Box>> b = {
      {Box(0, 0, 10, 10)}, {Box(20, 20, 30, 30), Box(50, 50, 60, 60)}, {}};
  const std::vector<std::vector<ScoredFeature>> f = {
      {{5, 5, 0.9f},     // positive
       {10, 5, 0.7f},    // negative: x1 is exclusive
       {0, 0, 0.3f}},    // positive: x0, y0 inclusive
      {{55, 55, 0.5f},   // positive (second box)
       {5, 5, 0.5f},     // negative: inside task 0's box, not its own task's
       {25, 30, 0.2f}},  // negative: y1 exclusive
      {{25, 25, 0.1f}}}; // negative: task 2 has no boxes
  // Positives {0.9, 0.5, 0.3}, negatives {0.7, 0.5, 0.2, 0.1}. Pairs won by a positive:
  // 0.9 -> 4, 0.5 -> 2 + 1/2 (tie), 0.3 -> 2; 8.5 of 12.
  REQUIRE(feature_auc(f, b) == Approx(17.0 / 24.0));
}

namespace {
// 3 ground-truth boxes (task 0: A, B; task 1: C) and 5 regions, given out of score order.
const std::vector<std::vector<Box>> kGt = {{Box(0, 0, 10, 10), Box(20, 0, 30, 10)}, {Box(0, 0, 10, 10)}};
const std::vector<std::vector<ScoredRegion>> kRegions = {
    {{Box(0, 0, 10, 10), 0.9f, 4},    // A exactly: hit
     {Box(20, 0, 24, 10), 0.5f, 2},   // IoU 40/100 = 0.4 with B: hit at 0.3 only
     {Box(0, 0, 10, 10), 0.7f, 3}},   // A again: A is taken, B has IoU 0: miss
    {{Box(40, 40, 50, 50), 0.8f, 1},  // nothing there: miss
     {Box(0, 0, 10, 5), 0.6f, 2}}};   // IoU 50/100 = 0.5 with C: hit at 0.5 and 0.3
}  // namespace

TEST_CASE("region AP and best F1 at IoU 0.5: hit, miss, duplicate, hit, miss", "[evaluation][quality]") {
  // Sorted: 0.9 hit, 0.8 miss, 0.7 miss (duplicate), 0.6 hit, 0.5 miss (IoU 0.4 < 0.5).
  // Precision 1, 1/2, 1/3, 1/2, 2/5; recall 1/3, 1/3, 1/3, 2/3, 2/3.
  // Interpolated precision at the hits: 1 and max(1/2, 2/5) = 1/2; AP = 1/3 + 1/6 = 1/2.
  // F1 = 2 TP / (k + 3): 1/2, 2/5, 1/3, 4/7, 1/2 -> best 4/7 at score 0.6.
  const RegionMetrics m = region_metrics(kRegions, kGt, 0.5);
  REQUIRE(m.regions == 5);
  REQUIRE(m.boxes == 3);
  REQUIRE(m.ap == Approx(0.5));
  REQUIRE(m.best_f1 == Approx(4.0 / 7.0));
  REQUIRE(m.best_f1_threshold == Approx(0.6));
  REQUIRE(m.precision_at_best == Approx(0.5));
  REQUIRE(m.recall_at_best == Approx(2.0 / 3.0));
}

TEST_CASE("region AP at IoU 0.3 differs from 0.5, precision is interpolated", "[evaluation][quality]") {
  // Now the 0.5 region hits B: precision ..., 1/2, 3/5 at the hits of k = 4, 5 (recall 2/3, 1).
  // Interpolated: 1, max(1/2, 3/5) = 3/5, 3/5; AP = 1/3 + 1/5 + 1/5 = 11/15
  // (without interpolation it would be 1/3 + 1/6 + 1/5 = 0.7).
  // F1: ..., 4/7, 6/8 -> best 3/4 at score 0.5 with P 3/5, R 1.
  const RegionMetrics m = region_metrics(kRegions, kGt, 0.3);
  REQUIRE(m.ap == Approx(11.0 / 15.0));
  REQUIRE(m.best_f1 == Approx(0.75));
  REQUIRE(m.best_f1_threshold == Approx(0.5));
  REQUIRE(m.precision_at_best == Approx(0.6));
  REQUIRE(m.recall_at_best == 1.0);
}

TEST_CASE("region matching: a duplicate is a miss unless another unmatched box fits", "[evaluation][quality]") {
  // A = [0,10)x[0,10), B = [5,15)x[0,10). The region [0,10)x[0,10) has IoU 1 with A and
  // 50/150 = 1/3 with B. Its first detection takes A; the second detection's best unmatched
  // box is B at IoU 1/3: a hit at 0.3, a miss (duplicate) at 0.5.
  const std::vector<std::vector<Box>> gt = {{Box(0, 0, 10, 10), Box(5, 0, 15, 10)}};
  const std::vector<std::vector<ScoredRegion>> r = {{{Box(0, 0, 10, 10), 0.9f}, {Box(0, 0, 10, 10), 0.8f}}};
  const RegionMetrics at05 = region_metrics(r, gt, 0.5);
  REQUIRE(at05.ap == Approx(0.5));  // recall 1/2 at precision 1
  REQUIRE(at05.best_f1 == Approx(2.0 / 3.0));
  REQUIRE(at05.best_f1_threshold == Approx(0.9));
  const RegionMetrics at03 = region_metrics(r, gt, 0.3);
  REQUIRE(at03.ap == Approx(1.0));
  REQUIRE(at03.best_f1 == Approx(1.0));
  REQUIRE(at03.best_f1_threshold == Approx(0.8));
  // One box detected twice: the second detection is a false positive.
  const RegionMetrics dup = region_metrics(r, {{Box(0, 0, 10, 10)}}, 0.5);
  REQUIRE(dup.ap == Approx(1.0));
  REQUIRE(dup.best_f1 == Approx(1.0));
  REQUIRE(dup.best_f1_threshold == Approx(0.9));
  REQUIRE(dup.precision_at_best == 1.0);
}

TEST_CASE("region metrics: equal scores keep task/index order, F1 cuts between scores only",
          "[evaluation][quality]") {
  const std::vector<std::vector<Box>> gt = {{Box(0, 0, 10, 10), Box(20, 0, 30, 10)}};
  const Box hit(0, 0, 10, 10), miss(50, 50, 60, 60);
  // Hit first: precision 1 at recall 1/2 -> AP 1/2. Miss first: precision 1/2 -> AP 1/4.
  const RegionMetrics hit_first = region_metrics({{{hit, 0.8f}, {miss, 0.8f}}}, gt, 0.5);
  const RegionMetrics miss_first = region_metrics({{{miss, 0.8f}, {hit, 0.8f}}}, gt, 0.5);
  REQUIRE(hit_first.ap == Approx(0.5));
  REQUIRE(miss_first.ap == Approx(0.25));
  // The threshold 0.8 takes both regions: P = R = 1/2, F1 = 1/2 (not 2/3 after the hit alone).
  for (const RegionMetrics& m : {hit_first, miss_first}) {
    REQUIRE(m.best_f1 == Approx(0.5));
    REQUIRE(m.best_f1_threshold == Approx(0.8));
    REQUIRE(m.precision_at_best == 0.5);
    REQUIRE(m.recall_at_best == 0.5);
  }
  // Across tasks: task 0's region comes before task 1's on equal scores.
  const std::vector<std::vector<Box>> gt2 = {{}, {Box(0, 0, 10, 10)}};
  REQUIRE(region_metrics({{{miss, 0.8f}}, {{hit, 0.8f}}}, gt2, 0.5).ap == Approx(0.5));
}

TEST_CASE("region metrics: no boxes, no regions, bad input", "[evaluation][quality]") {
  const RegionMetrics none = region_metrics({{{Box(0, 0, 10, 10), 0.9f}}, {}}, {{}, {}}, 0.5);
  REQUIRE(none.ap == 0.0);
  REQUIRE(none.best_f1 == 0.0);
  REQUIRE(std::isnan(none.best_f1_threshold));
  REQUIRE(none.regions == 1);
  REQUIRE(none.boxes == 0);
  const RegionMetrics empty = region_metrics({{}}, {{Box(0, 0, 10, 10)}}, 0.5);
  REQUIRE(empty.ap == 0.0);
  REQUIRE(empty.best_f1 == 0.0);
  REQUIRE(empty.boxes == 1);
  const RegionMetrics all_miss = region_metrics({{{Box(50, 50, 60, 60), 0.9f}}}, {{Box(0, 0, 10, 10)}}, 0.5);
  REQUIRE(all_miss.ap == 0.0);
  REQUIRE(std::isnan(all_miss.best_f1_threshold));
  REQUIRE_THROWS_AS(region_metrics({{}}, {{}, {}}, 0.5), std::invalid_argument);
  REQUIRE_THROWS_AS(region_metrics({{}}, {{}}, 0.0), std::invalid_argument);
  REQUIRE_THROWS_AS(region_metrics({{}}, {{}}, 1.5), std::invalid_argument);
  REQUIRE_THROWS_AS(region_metrics({{{Box(0, 0, 1, 1), std::nanf("")}}}, {{}}, 0.5), std::invalid_argument);
}

TEST_CASE("region metrics: equal F1 keeps the highest threshold, equal IoU takes the first box",
          "[evaluation][quality]") {
  const std::vector<std::vector<Box>> gt = {{Box(0, 0, 10, 10), Box(20, 0, 30, 10)}};
  // hit, miss, miss, hit: F1 = 2/3, 1/2, 2/5, 2/3 -> 2/3 at 0.9 (not 0.6);
  // AP = 1/2 * 1 + 1/2 * 1/2 = 3/4.
  const Box far(50, 50, 60, 60);
  const RegionMetrics m = region_metrics(
      {{{Box(0, 0, 10, 10), 0.9f}, {far, 0.8f}, {far, 0.7f}, {Box(20, 0, 30, 10), 0.6f}}}, gt, 0.5);
  REQUIRE(m.best_f1 == Approx(2.0 / 3.0));
  REQUIRE(m.best_f1_threshold == Approx(0.9));
  REQUIRE(m.precision_at_best == 1.0);
  REQUIRE(m.recall_at_best == 0.5);
  REQUIRE(m.ap == Approx(0.75));
  // [5,15)x[0,10) has IoU 50/150 = 1/3 with both A = [0,10) and B' = [10,20): it takes A,
  // the first, so the later exact detection of A finds only B' (IoU 0) and misses.
  const std::vector<std::vector<Box>> gt2 = {{Box(0, 0, 10, 10), Box(10, 0, 20, 10)}};
  const RegionMetrics t = region_metrics({{{Box(5, 0, 15, 10), 0.9f}, {Box(0, 0, 10, 10), 0.8f}}}, gt2, 0.3);
  REQUIRE(t.ap == Approx(0.5));
  REQUIRE(t.recall_at_best == 0.5);
}
