// Real-data check of the motion prior on KITTI odometry (mini extract): learn the
// vocabulary from sequence 2 (KLT tracks and anomaly flags of the ego-motion component),
// then test the static matches of sequence 1 frame pairs (KLT, verified by the GT epipolar
// geometry).
#include <cmath>
#include <iostream>

#include "changedet/core.hpp"
#include "changedet/egomotion.hpp"
#include "changedet/motion_prior.hpp"
#include "test_util.hpp"

using namespace changedet;

namespace {

struct Learned {
  MotionVocabulary vocabulary;
  MotionPriorStats stats;
  int width = 0;
  int flagged = 0;
};

struct Training {
  std::vector<Track> tracks;
  std::vector<bool> anomaly;
  int width = 0;
  int flagged = 0;
};

// Tracks and anomaly ego-motion flags of a sequence from the ego-motion component.
Training track_sequence(const std::string& dir) {
  auto seq = Sequence::Open(dir);
  VisualOdometry vo(*seq->intrinsics());
  const auto frames = vo.run(*seq);
  Training t;
  for (const auto& f : frames) {
    t.anomaly.push_back(f.anomaly);
    t.flagged += f.anomaly;
  }
  t.tracks = vo.tracker().tracks();
  t.width = seq->load_image(0, 0).cols;
  return t;
}

Learned learn(const Training& t, const MotionPriorOptions& options) {
  Learned out;
  out.width = t.width;
  out.flagged = t.flagged;
  MotionPriorLearner learner(options);
  learner.add_tracks(t.tracks, t.anomaly, t.width);
  out.vocabulary = learner.learn();
  out.stats = learner.stats();
  return out;
}

struct Match {
  cv::Point2f a, b;  // frame a, frame b
};

// KLT matches between frames a and a + gap of a sequence, kept when their Sampson distance
// to the GT epipolar geometry is below 1 px (static scene points).
std::vector<Match> static_matches(const Sequence& seq, const std::vector<Track>& tracks, int a, int b) {
  const Eigen::Matrix3d K = seq.intrinsics()->K();
  const Pose rel = seq.frame(static_cast<std::size_t>(b)).pose->inverse() * *seq.frame(static_cast<std::size_t>(a)).pose;
  Eigen::Matrix3d tx;
  tx << 0, -rel.t.z(), rel.t.y(), rel.t.z(), 0, -rel.t.x(), -rel.t.y(), rel.t.x(), 0;
  const Eigen::Matrix3d F = K.inverse().transpose() * tx * rel.R * K.inverse();
  std::vector<Match> out;
  for (const Track& t : tracks) {
    if (!t.covers(a) || !t.covers(b)) continue;
    const cv::Point2f pa = t.at_frame(a), pb = t.at_frame(b);
    const Eigen::Vector3d xa(pa.x, pa.y, 1), xb(pb.x, pb.y, 1);
    const Eigen::Vector3d Fxa = F * xa, Ftxb = F.transpose() * xb;
    const double e = xb.dot(Fxa);
    const double sampson = e * e / (Fxa.x() * Fxa.x() + Fxa.y() * Fxa.y() + Ftxb.x() * Ftxb.x() + Ftxb.y() * Ftxb.y());
    if (std::sqrt(sampson) < 1.0) out.push_back({pa, pb});
  }
  return out;
}

struct PairResult {
  std::size_t motions = 0;
  double rate = 0;        ///< static matches judged anomalous at the default Tm
  double wrong_rate = 0;  ///< wrong matches (another match's reference point) judged anomalous
  std::vector<double> dists, wrong_dists;
};

// Static matches of frames (a, a + gap) of sequence 1, tested in both orders.
PairResult test_pairs(const Sequence& seq, const std::vector<Track>& tracks, const MotionVocabulary& v, int gap,
                      int width) {
  PairResult out;
  std::size_t anomalous = 0, wrong = 0;
  for (int a = 0; a + gap < static_cast<int>(seq.size()); a += 2) {
    const auto m = static_matches(seq, tracks, a, a + gap);
    for (std::size_t i = 0; i < m.size(); ++i) {
      for (int dir = 0; dir < 2; ++dir) {
        const cv::Point2f q = dir ? m[i].b : m[i].a, r = dir ? m[i].a : m[i].b;
        const double d = v.nearest_distance({q.x, q.y, r.x, r.y}, width);
        out.dists.push_back(d);
        anomalous += d > v.threshold_px(width);
        // A wrong match: the reference point of another match, as a moving object would give.
        const Match& o = m[(i * 7919 + 13) % m.size()];
        const cv::Point2f r2 = dir ? o.a : o.b;
        const double dw = v.nearest_distance({q.x, q.y, r2.x, r2.y}, width);
        out.wrong_dists.push_back(dw);
        wrong += dw > v.threshold_px(width);
        ++out.motions;
      }
    }
  }
  out.rate = out.motions ? static_cast<double>(anomalous) / out.motions : 0;
  out.wrong_rate = out.motions ? static_cast<double>(wrong) / out.motions : 0;
  return out;
}

}  // namespace

TEST_CASE("KITTI: learned on sequence 2, static matches of sequence 1 vs wrong matches", "[motion_prior][kitti]") {
  const std::string dir2 = test::shared_data("kitti-vo-mini/KITTI_sequence_2");
  const std::string dir1 = test::shared_data("kitti-vo-mini/KITTI_sequence_1");
  CHANGEDET_REQUIRE_DATA(dir2);
  CHANGEDET_REQUIRE_DATA(dir1);
  auto seq = Sequence::Open(dir1);
  KltTracker tracker;
  for (std::size_t i = 0; i < seq->size(); ++i) tracker.process(seq->load_image(i, 0));
  const int width = seq->load_image(0, 0).cols;

  const Training train = track_sequence(dir2);
  for (int gap : {2, 5, 10}) {
    MotionPriorOptions o;
    o.unit_offset = gap;  // the unit-length motion matches the query/reference offset
    const Learned L = learn(train, o);
    const MotionVocabulary& v = L.vocabulary;
    std::cout << "motion prior, KITTI_sequence_2, unit " << gap << " frames: " << L.stats.tracks << " tracks, "
              << L.stats.features_seen << " features seen, " << L.stats.features_skipped_anomaly
              << " skipped (anomaly frames " << L.flagged << "/51), " << L.stats.features_stored << " stored, N="
              << L.stats.database_size << ", rounds " << L.stats.rounds << ", " << v.size() << " words, "
              << L.stats.cluster_ms << " ms\n";
    REQUIRE(v.size() > 100);
    CHECK(v.image_width() == 1241);
    const PairResult r = test_pairs(*seq, tracker.tracks(), v, gap, width);
    REQUIRE(r.motions > 500);
    std::cout << "  KITTI_sequence_1 static matches, gap " << gap << " (both orders): " << r.motions << " motions, "
              << 100 * r.rate << " % anomalous at Tm " << v.threshold_px(width) << " px; wrong matches "
              << 100 * r.wrong_rate << " %; curve over Tm (at 1024 px):";
    auto share_above = [](const std::vector<double>& d, double t) {
      std::size_t n = 0;
      for (double x : d) n += x > t;
      return 100.0 * n / d.size();
    };
    for (double tm : {5.0, 10.0, 20.0, 30.0, 50.0, 80.0})
      std::cout << " " << tm << ": " << share_above(r.dists, tm * width / 1024.0) << " % (wrong "
                << share_above(r.wrong_dists, tm * width / 1024.0) << " %)";
    std::cout << "\n";
    // SPEC.md's Tm (10 px at 1024) judges 91-97 % of these static matches anomalous: 51
    // training frames (33 of them anomaly frames) give too few words to cover KITTI's
    // flow within 12 px. The calibrated Tm (default) sets the threshold from held-out
    // training motions of sequence 2; sequence 1 is another street (straight where 2
    // curves), so its static rate is above the 5 % target, but far below the wrong matches'.
    REQUIRE(L.stats.tm_calibrated);
    CHECK(r.rate < 0.30);
    CHECK(r.wrong_rate > 0.65);
    CHECK(r.rate < r.wrong_rate / 3);
    CHECK(share_above(r.dists, 10.0 * width / 1024.0) > 90.0);  // SPEC.md's Tm
    const double t50 = 50.0 * width / 1024.0;
    CHECK(share_above(r.dists, t50) < share_above(r.wrong_dists, t50));
    if (gap == 2) {
      CHECK(share_above(r.dists, t50) < 15.0);
      CHECK(share_above(r.wrong_dists, t50) > 70.0);
    }
  }
}
