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
