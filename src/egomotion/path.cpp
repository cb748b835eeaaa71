// Curvature, the anomaly ego-motion filter, keyframe selection and the map section.
#include <algorithm>
#include <cmath>
#include <string>

#include "changedet/core/check.hpp"
#include "changedet/core/serialize.hpp"
#include "changedet/egomotion.hpp"

namespace changedet {

std::vector<double> curvature(const std::vector<Eigen::Vector3d>& c, int L) {
  CHANGEDET_CHECK(L >= 2 && L % 2 == 0, "curvature: window L must be even and >= 2, got " << L);
  const int n = static_cast<int>(c.size());
  for (int i = 0; i < n; ++i) CHANGEDET_CHECK(c[i].allFinite(), "curvature: non-finite viewpoint at frame " << i);
  const int h = L / 2;
  double path = 0;
  for (int i = 1; i < n; ++i) path += (c[i] - c[i - 1]).norm();
  const double eps = 1e-9 * std::max(1.0, path);
  std::vector<double> out(n, 0.0);
  std::vector<double> head;
  for (int i = 0; i < n; ++i) {
    const int s = std::max(0, std::min(i, n - L));  // shift the window back near the end
    head.clear();
    for (int j = 0; j < h; ++j) {
      const int a = s + j, b = a + h;
      if (b >= n) break;
      const Eigen::Vector3d d = c[b] - c[a];
      if (std::hypot(d.x(), d.z()) < eps) continue;  // standing still: no heading
      head.push_back(std::atan2(d.x(), d.z()));
    }
    if (head.size() < 2) continue;
    double lo = 0, hi = 0;
    for (double v : head) {
      double r = v - head[0];  // relative to the first chord, wrapped to (-pi, pi]
      while (r > M_PI) r -= 2 * M_PI;
      while (r <= -M_PI) r += 2 * M_PI;
      lo = std::min(lo, r);
      hi = std::max(hi, r);
    }
    out[i] = (hi - lo) * 180.0 / M_PI;
  }
  return out;
}

std::vector<double> curvature(const std::vector<Pose>& poses, int L) {
  std::vector<Eigen::Vector3d> c;
  c.reserve(poses.size());
  for (const Pose& p : poses) c.push_back(p.center());
  return curvature(c, L);
}

int AnomalyEgoMotionResult::flagged() const {
  return static_cast<int>(std::count(anomaly.begin(), anomaly.end(), true));
}
double AnomalyEgoMotionResult::flagged_share() const {
  return anomaly.empty() ? 0.0 : static_cast<double>(flagged()) / static_cast<double>(anomaly.size());
}

AnomalyEgoMotionFilter::AnomalyEgoMotionFilter(const EgoMotionOptions& o)
    : window_(o.curvature_window), threshold_(o.curvature_threshold_deg) {
  o.check();
}

AnomalyEgoMotionResult AnomalyEgoMotionFilter::evaluate(const std::vector<Pose>& poses) const {
  AnomalyEgoMotionResult r;
  r.curvature_deg = curvature(poses, window_);
  r.anomaly.resize(r.curvature_deg.size());
  for (std::size_t i = 0; i < r.anomaly.size(); ++i) r.anomaly[i] = r.curvature_deg[i] > threshold_;
  return r;
}

AnomalyEgoMotionResult AnomalyEgoMotionFilter::apply(std::vector<OdometryFrame>& frames) const {
  AnomalyEgoMotionResult r = evaluate(chain_poses(frames));
  for (std::size_t i = 0; i < frames.size(); ++i) {
    frames[i].curvature_deg = r.curvature_deg[i];
    frames[i].anomaly = r.anomaly[i];
  }
  return r;
}

KeyframeSelector::KeyframeSelector(const EgoMotionOptions& o) : opt_(o) { opt_.check(); }

void KeyframeSelector::reset() {
  keyframes_.clear();
  kf_ids_.clear();
  rotation_.setIdentity();
  last_frame_ = -1;
}

bool KeyframeSelector::add_frame(int frame, const std::vector<std::int64_t>& ids, const Eigen::Matrix3d& rel_R) {
  CHANGEDET_CHECK(rel_R.allFinite(), "KeyframeSelector::add_frame: non-finite rotation at frame " << frame);
  CHANGEDET_CHECK(frame > last_frame_, "KeyframeSelector::add_frame: frame " << frame << " after frame "
                                                                             << last_frame_ << " (frames must increase)");
  last_frame_ = frame;
  rotation_ = rotation_ * rel_R;
  bool key = false;
  if (keyframes_.empty()) {
    key = true;
  } else if (opt_.keyframe_mode == KeyframeMode::EveryN) {
    key = frame - keyframes_.back() >= opt_.keyframe_step;
  } else {
    const int gap = frame - keyframes_.back();
    const double turned =
        std::acos(std::clamp((rotation_.trace() - 1.0) / 2.0, -1.0, 1.0)) * 180.0 / M_PI;
    if (gap >= opt_.keyframe_min_gap && opt_.keyframe_max_rotation_deg > 0 && turned > opt_.keyframe_max_rotation_deg) {
      key = true;
    } else if (kf_ids_.empty() && gap < opt_.keyframe_max_gap) {
      // The keyframe had no established tracks yet (start, after a cut): its reference set
      // is the first later frame's established tracks.
      kf_ids_ = ids;
      std::sort(kf_ids_.begin(), kf_ids_.end());
      return false;
    }
    if (key || gap >= opt_.keyframe_max_gap) {
      key = true;
    } else if (gap >= opt_.keyframe_min_gap) {
      std::vector<std::int64_t> v(ids);
      std::sort(v.begin(), v.end());
      std::size_t common = 0;
      for (std::size_t a = 0, b = 0; a < v.size() && b < kf_ids_.size();) {
        if (v[a] == kf_ids_[b]) {
          ++common, ++a, ++b;
        } else if (v[a] < kf_ids_[b]) {
          ++a;
        } else {
          ++b;
        }
      }
      const double survival = kf_ids_.empty() ? 0.0 : static_cast<double>(common) / kf_ids_.size();
      key = survival < opt_.keyframe_min_survival;
    }
  }
  if (key) {
    rotation_.setIdentity();
    keyframes_.push_back(frame);
    kf_ids_ = ids;
    std::sort(kf_ids_.begin(), kf_ids_.end());
  }
  return key;
}

std::vector<bool> KeyframeSelector::select(const std::vector<Track>& tracks, int n_frames,
                                           const std::vector<OdometryFrame>& frames) {
  CHANGEDET_CHECK(n_frames >= 0, "KeyframeSelector::select: n_frames " << n_frames);
  CHANGEDET_CHECK(frames.empty() || static_cast<int>(frames.size()) == n_frames,
                  "KeyframeSelector::select: " << frames.size() << " odometry frames for " << n_frames << " frames");
  std::vector<std::vector<std::int64_t>> visible(n_frames);
  for (const Track& t : tracks)
    for (int f = std::max(0, t.start_frame + opt_.keyframe_min_track_age - 1); f <= std::min(t.end_frame(), n_frames - 1);
         ++f)
      visible[f].push_back(t.id);
  reset();
  std::vector<bool> out(n_frames);
  for (int f = 0; f < n_frames; ++f)
    out[f] = add_frame(f, visible[f], frames.empty() ? Eigen::Matrix3d::Identity() : frames[f].R);
  return out;
}

namespace {
// Layout 2: u32 2, u64 frames, per frame: i32 index, 9 f64 R (row-major), 3 f64 t, i32 inliers,
// i32 tracks, f64 parallax, u8 status | anomaly << 3 | keyframe << 4, f64 curvature.
// Layout 1 (older maps, read): the same but status, anomaly and keyframe as three u8, then
// an f64 of the frame's milliseconds (written as 0 since maps keep no timings).
constexpr std::uint32_t kOdometryLayout = 2;
constexpr const char* kSection = "egomotion.odometry";
constexpr std::size_t kFrameBytes1 = 4 + 9 * 8 + 3 * 8 + 4 + 4 + 8 + 1 + 8 + 1 + 1 + 8;
constexpr std::size_t kFrameBytes2 = 4 + 9 * 8 + 3 * 8 + 4 + 4 + 8 + 1 + 8;
}  // namespace

void save_odometry(MapFileWriter& w, const std::vector<OdometryFrame>& frames) {
  ByteWriter b;
  b.put_u32(kOdometryLayout);
  b.put_u64(frames.size());
  for (const OdometryFrame& f : frames) {
    b.put_i32(f.index);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) b.put_f64(f.R(r, c));
    for (int k = 0; k < 3; ++k) b.put_f64(f.t(k));
    b.put_i32(f.inliers);
    b.put_i32(f.tracks);
    b.put_f64(f.parallax);
    // The frame's odometry time is not kept: two builds of one sequence give one file.
    b.put_u8(static_cast<std::uint8_t>(static_cast<unsigned>(f.status) | (f.anomaly ? 8u : 0u) | (f.keyframe ? 16u : 0u)));
    b.put_f64(f.curvature_deg);
  }
  w.add_section(kSection, b.take());
}

std::vector<OdometryFrame> load_odometry(const MapFileReader& reader) {
  const std::string ctx = reader.path() + ": section '" + kSection + "'";
  CHANGEDET_IO_CHECK(reader.has_section(kSection), ctx << " is missing");
  const auto v = reader.view(kSection);
  ByteReader b(v.data, v.size, ctx);
  const std::uint32_t ver = b.get_u32();
  CHANGEDET_IO_CHECK(ver == 1 || ver == 2, ctx << ": unsupported version " << ver
                                               << (ver > kOdometryLayout ? " (a newer changedet wrote it)" : "")
                                               << "; this build reads layouts 1 and 2");
  const std::size_t n = b.get_count(ver == 1 ? kFrameBytes1 : kFrameBytes2, "frame");
  std::vector<OdometryFrame> frames(n);
  for (std::size_t i = 0; i < n; ++i) {
    OdometryFrame& f = frames[i];
    f.index = b.get_i32();
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) f.R(r, c) = b.get_f64();
    for (int k = 0; k < 3; ++k) f.t(k) = b.get_f64();
    f.inliers = b.get_i32();
    f.tracks = b.get_i32();
    f.parallax = b.get_f64();
    std::uint8_t s = b.get_u8();
    if (ver == 2) {
      CHANGEDET_IO_CHECK(s < 32, ctx << ": frame " << i << " has invalid flags " << int(s));
      f.anomaly = s & 8;
      f.keyframe = s & 16;
      s &= 7;
    }
    CHANGEDET_IO_CHECK(s < 7, ctx << ": frame " << i << " has invalid status " << int(s));
    f.status = static_cast<OdometryStatus>(s);
    f.curvature_deg = b.get_f64();
    if (ver == 1) {
      f.anomaly = b.get_u8() != 0;
      f.keyframe = b.get_u8() != 0;
      f.ms = b.get_f64();
    }
    CHANGEDET_IO_CHECK(f.R.allFinite() && f.t.allFinite(), ctx << ": frame " << i << " has a non-finite pose");
  }
  b.expect_end();
  return frames;
}

}  // namespace changedet
