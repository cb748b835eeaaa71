// Fuzz target: tasks.json (eval::TaskSet::Read, INTERFACES.md).
//
// Input: the file's bytes. Invariants of an accepted file: exclusion >= 0, every task has a
// query path, query_frame >= 0, finite non-empty boxes and finite poses; TaskSet::write of
// it reads back to the same tasks (exact numbers); clip_boxes keeps boxes inside the image.
#include <cmath>

#include "changedet/evaluation.hpp"
#include "fuzz_util.hpp"

namespace {

using namespace changedet;

bool same_boxes(const std::vector<Box>& a, const std::vector<Box>& b) {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i)
    if (a[i].x0 != b[i].x0 || a[i].y0 != b[i].y0 || a[i].x1 != b[i].x1 || a[i].y1 != b[i].y1) return false;
  return true;
}

void check(const eval::TaskSet& ts) {
  fuzz::expect(ts.exclusion >= 0, "negative exclusion accepted");
  for (const eval::Task& t : ts.tasks) {
    fuzz::expect(!t.query.empty() && t.query_frame >= 0, "empty query or negative query_frame accepted");
    for (const Box& b : t.changes)
      fuzz::expect(std::isfinite(b.x0) && std::isfinite(b.y0) && std::isfinite(b.x1) && std::isfinite(b.y1) &&
                       b.x0 < b.x1 && b.y0 < b.y1,
                   "non-finite or empty box accepted");
    if (t.query_pose) fuzz::expect(t.query_pose->finite(), "non-finite query pose accepted");
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  fuzz::clear_temp_dir();
  const std::string path = fuzz::write_temp_file("tasks.json", data, size);
  eval::TaskSet ts;
  if (!fuzz::accepts([&] { ts = eval::TaskSet::Read(path); })) return 0;
  check(ts);

  const std::string copy = fuzz::temp_dir() + "/tasks_written.json";
  ts.write(copy);
  eval::TaskSet back;
  if (!fuzz::accepts([&] { back = eval::TaskSet::Read(copy); }))
    fuzz::fail("TaskSet::write produced a file TaskSet::Read rejects");
  fuzz::expect(back.exclusion == ts.exclusion && back.tasks.size() == ts.tasks.size(), "write/read changed the task set");
  for (std::size_t i = 0; i < ts.tasks.size(); ++i) {
    const eval::Task& a = ts.tasks[i];
    const eval::Task& b = back.tasks[i];
    fuzz::expect(a.query == b.query && a.query_frame == b.query_frame, "write/read changed a task's query");
    fuzz::expect(same_boxes(a.changes, b.changes), "write/read changed a task's boxes");
    fuzz::expect(a.query_pose.has_value() == b.query_pose.has_value() &&
                     (!a.query_pose || a.query_pose->to_row_major() == b.query_pose->to_row_major()),
                 "write/read changed a task's pose");
    fuzz::expect(a.query_stamp == b.query_stamp && a.query_topic == b.query_topic,
                 "write/read changed a task's bag stamp or topic");
    fuzz::expect(!a.query_stamp || (std::isfinite(*a.query_stamp) && *a.query_stamp >= 0),
                 "a task's query_stamp is not a finite time >= 0");
    std::vector<Box> clipped = a.changes;
    eval::clip_boxes(clipped, 640, 480);
    for (const Box& c : clipped)
      fuzz::expect(c.x0 >= 0 && c.y0 >= 0 && c.x1 <= 640 && c.y1 <= 480 && !c.empty(), "clip_boxes left a box outside");
  }
  return 0;
}
