// KLT tracker: goodFeaturesToTrack corners, pyramidal Lucas-Kanade with a forward-backward
// check, re-detection in grid cells whose tracks thinned out.
#include <algorithm>
#include <chrono>
#include <cmath>

#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "changedet/core/check.hpp"
#include "changedet/egomotion.hpp"
#include "egomotion_internal.hpp"

namespace changedet {

void EgoMotionOptions::check() const {
  CHANGEDET_CHECK(max_corners >= 8, "EgoMotionOptions.max_corners must be >= 8, got " << max_corners);
  CHANGEDET_CHECK(grid_cols >= 1 && grid_rows >= 1,
                  "EgoMotionOptions.grid_cols/grid_rows must be >= 1, got " << grid_cols << "x" << grid_rows);
  CHANGEDET_CHECK(quality_level > 0 && quality_level < 1,
                  "EgoMotionOptions.quality_level must be in (0, 1), got " << quality_level);
  CHANGEDET_CHECK(min_distance >= 0, "EgoMotionOptions.min_distance must be >= 0, got " << min_distance);
  CHANGEDET_CHECK(block_size >= 3 && block_size % 2 == 1,
                  "EgoMotionOptions.block_size must be odd and >= 3, got " << block_size);
  CHANGEDET_CHECK(redetect_fraction > 0 && redetect_fraction <= 1,
                  "EgoMotionOptions.redetect_fraction must be in (0, 1], got " << redetect_fraction);
  CHANGEDET_CHECK(lk_window >= 5 && lk_window % 2 == 1,
                  "EgoMotionOptions.lk_window must be odd and >= 5, got " << lk_window);
  CHANGEDET_CHECK(lk_levels >= 0 && lk_levels <= 8, "EgoMotionOptions.lk_levels must be in [0, 8], got " << lk_levels);
  CHANGEDET_CHECK(lk_iterations >= 1, "EgoMotionOptions.lk_iterations must be >= 1, got " << lk_iterations);
  CHANGEDET_CHECK(lk_epsilon > 0, "EgoMotionOptions.lk_epsilon must be > 0, got " << lk_epsilon);
  CHANGEDET_CHECK(fb_max_error > 0, "EgoMotionOptions.fb_max_error must be > 0, got " << fb_max_error);
  CHANGEDET_CHECK(border >= 0, "EgoMotionOptions.border must be >= 0, got " << border);
  CHANGEDET_CHECK(min_tracks >= 5, "EgoMotionOptions.min_tracks must be >= 5, got " << min_tracks);
  CHANGEDET_CHECK(min_inliers >= 5, "EgoMotionOptions.min_inliers must be >= 5, got " << min_inliers);
  CHANGEDET_CHECK(ransac_threshold > 0, "EgoMotionOptions.ransac_threshold must be > 0, got " << ransac_threshold);
  CHANGEDET_CHECK(ransac_confidence > 0 && ransac_confidence < 1,
                  "EgoMotionOptions.ransac_confidence must be in (0, 1), got " << ransac_confidence);
  CHANGEDET_CHECK(min_parallax >= 0, "EgoMotionOptions.min_parallax must be >= 0, got " << min_parallax);
  CHANGEDET_CHECK(min_rotation_deg >= 0, "EgoMotionOptions.min_rotation_deg must be >= 0, got " << min_rotation_deg);
  CHANGEDET_CHECK(blank_stddev >= 0, "EgoMotionOptions.blank_stddev must be >= 0, got " << blank_stddev);
  CHANGEDET_CHECK(speed >= 0 && std::isfinite(speed), "EgoMotionOptions.speed must be >= 0, got " << speed);
  CHANGEDET_CHECK(curvature_window >= 2 && curvature_window % 2 == 0,
                  "EgoMotionOptions.curvature_window (L) must be even and >= 2, got " << curvature_window);
  CHANGEDET_CHECK(curvature_threshold_deg >= 0 && std::isfinite(curvature_threshold_deg),
                  "EgoMotionOptions.curvature_threshold_deg (Tc) must be >= 0, got " << curvature_threshold_deg);
  CHANGEDET_CHECK(keyframe_step >= 1, "EgoMotionOptions.keyframe_step must be >= 1, got " << keyframe_step);
  CHANGEDET_CHECK(keyframe_min_survival > 0 && keyframe_min_survival <= 1,
                  "EgoMotionOptions.keyframe_min_survival must be in (0, 1], got " << keyframe_min_survival);
  CHANGEDET_CHECK(keyframe_min_gap >= 1, "EgoMotionOptions.keyframe_min_gap must be >= 1, got " << keyframe_min_gap);
  CHANGEDET_CHECK(keyframe_max_rotation_deg >= 0 && std::isfinite(keyframe_max_rotation_deg),
                  "EgoMotionOptions.keyframe_max_rotation_deg must be >= 0, got " << keyframe_max_rotation_deg);
  CHANGEDET_CHECK(keyframe_min_track_age >= 1,
                  "EgoMotionOptions.keyframe_min_track_age must be >= 1, got " << keyframe_min_track_age);
  CHANGEDET_CHECK(keyframe_max_gap >= keyframe_min_gap,
                  "EgoMotionOptions.keyframe_max_gap must be >= keyframe_min_gap, got " << keyframe_max_gap);
}

namespace detail {

cv::Mat to_gray(const cv::Mat& image, const char* what) {
  check_image(image, what);
  const int c = image.channels();
  if (c == 1) return image;
  cv::Mat g;
  cv::cvtColor(image, g, c == 3 ? cv::COLOR_BGR2GRAY : cv::COLOR_BGRA2GRAY);
  return g;
}

bool is_blank(const cv::Mat& gray, double min_stddev) {
  cv::Scalar mean, stddev;
  cv::meanStdDev(gray, mean, stddev);
  return stddev[0] < min_stddev;
}

}  // namespace detail

KltTracker::KltTracker(const EgoMotionOptions& options) : opt_(options) { opt_.check(); }

void KltTracker::reset() {
  tracks_.clear();
  active_.clear();
  stats_.clear();
  prev_pyramid_.clear();
  size_ = cv::Size();
  frames_ = 0;
  next_id_ = 0;
}

void KltTracker::end_all_tracks() {
  for (std::size_t k : active_) tracks_[k].points.shrink_to_fit();
  active_.clear();
  prev_pyramid_.clear();
  if (!opt_.keep_finished_tracks) tracks_.clear();
}

std::vector<std::int64_t> KltTracker::active_ids() const {
  std::vector<std::int64_t> ids;
  ids.reserve(active_.size());
  for (std::size_t k : active_) ids.push_back(tracks_[k].id);
  return ids;
}

std::vector<Track> KltTracker::take_finished_tracks() {
  std::vector<Track> done, keep;
  std::vector<char> is_active(tracks_.size(), 0);
  for (std::size_t k : active_) is_active[k] = 1;
  for (std::size_t k = 0; k < tracks_.size(); ++k) (is_active[k] ? keep : done).push_back(std::move(tracks_[k]));
  tracks_ = std::move(keep);
  active_.resize(tracks_.size());
  for (std::size_t k = 0; k < tracks_.size(); ++k) active_[k] = k;
  return done;
}

void KltTracker::detect(const cv::Mat& gray, TrackerFrameStats& st) {
  const int cells = opt_.grid_cols * opt_.grid_rows;
  const double quota = static_cast<double>(opt_.max_corners) / cells;
  const int cw = (gray.cols + opt_.grid_cols - 1) / opt_.grid_cols;
  const int ch = (gray.rows + opt_.grid_rows - 1) / opt_.grid_rows;
  auto cell_of = [&](const cv::Point2f& p) {
    const int cx = std::clamp(static_cast<int>(p.x) / cw, 0, opt_.grid_cols - 1);
    const int cy = std::clamp(static_cast<int>(p.y) / ch, 0, opt_.grid_rows - 1);
    return cy * opt_.grid_cols + cx;
  };
  std::vector<int> count(cells, 0);
  for (std::size_t k : active_) ++count[cell_of(tracks_[k].points.back())];
  std::vector<int> want(cells, 0);
  int total_want = 0;
  for (int c = 0; c < cells; ++c) {
    if (count[c] < opt_.redetect_fraction * quota) {
      want[c] = static_cast<int>(std::ceil(quota)) - count[c];
      total_want += want[c];
    }
  }
  if (total_want == 0) return;

  // Existing tracks (and the image border) are masked out; corners are then detected per
  // cell that needs them, on the cell's region only (quality relative to that cell), so the
  // cost follows the area that needs corners and thin cells get corners of their own.
  cv::Mat mask(gray.size(), CV_8U, cv::Scalar(255));
  const int b = std::max(opt_.border, opt_.block_size);
  if (gray.cols > 2 * b && gray.rows > 2 * b) {
    mask.rowRange(0, b).setTo(0);
    mask.rowRange(gray.rows - b, gray.rows).setTo(0);
    mask.colRange(0, b).setTo(0);
    mask.colRange(gray.cols - b, gray.cols).setTo(0);
  }
  const int radius = std::max(1, static_cast<int>(std::lround(opt_.min_distance)));
  for (std::size_t k : active_) cv::circle(mask, tracks_[k].points.back(), radius, cv::Scalar(0), cv::FILLED);

  const cv::Rect image_rect(0, 0, gray.cols, gray.rows);
  const int margin = opt_.block_size / 2 + 1;
  std::vector<std::vector<cv::Point2f>> found(cells);
  cv::parallel_for_(cv::Range(0, cells), [&](const cv::Range& range) {
    for (int c = range.start; c < range.end; ++c) {
      if (want[c] == 0) continue;
      const cv::Rect cell = cv::Rect(cv::Point((c % opt_.grid_cols) * cw, (c / opt_.grid_cols) * ch), cv::Size(cw, ch)) &
                            image_rect;
      if (cell.empty()) continue;
      const cv::Rect roi = cv::Rect(cell.x - margin, cell.y - margin, cell.width + 2 * margin,
                                    cell.height + 2 * margin) & image_rect;
      cv::Mat m = mask(roi).clone();
      // Only the cell itself may receive corners (the margin is context for the derivatives).
      cv::Mat keep(m.size(), CV_8U, cv::Scalar(0));
      keep(cv::Rect(cell.tl() - roi.tl(), cell.size())).setTo(255);
      cv::bitwise_and(m, keep, m);
      if (cv::countNonZero(m) == 0) continue;
      std::vector<cv::Point2f> pts;
      cv::goodFeaturesToTrack(gray(roi), pts, want[c], opt_.quality_level, opt_.min_distance, m, opt_.block_size);
      for (auto& p : pts) found[c].push_back(p + cv::Point2f(static_cast<float>(roi.x), static_cast<float>(roi.y)));
    }
  });
  std::vector<cv::Point2f> corners;
  for (auto& f : found) corners.insert(corners.end(), f.begin(), f.end());
  for (const auto& p : corners) {
    const int c = cell_of(p);
    if (want[c] <= 0) continue;
    --want[c];
    Track t;
    t.id = next_id_++;
    t.start_frame = frames_;
    t.points.push_back(p);
    active_.push_back(tracks_.size());
    tracks_.push_back(std::move(t));
    ++st.detected;
  }
}

TrackerFrameStats KltTracker::process(const cv::Mat& image) {
  const auto t0 = std::chrono::steady_clock::now();
  const cv::Mat gray = detail::to_gray(image, "KltTracker::process");
  if (frames_ > 0) {
    CHANGEDET_CHECK(gray.size() == size_, "KltTracker::process: frame " << frames_ << " is " << gray.cols << "x"
                                                                        << gray.rows << ", earlier frames were "
                                                                        << size_.width << "x" << size_.height);
  }
  size_ = gray.size();
  TrackerFrameStats st;
  st.frame = frames_;
  st.blank = detail::is_blank(gray, opt_.blank_stddev);

  const cv::Size win(opt_.lk_window, opt_.lk_window);
  std::vector<cv::Mat> pyramid;
  if (!st.blank) cv::buildOpticalFlowPyramid(gray, pyramid, win, opt_.lk_levels, true);

  std::vector<std::size_t> still_active;
  if (!active_.empty() && !prev_pyramid_.empty() && !st.blank) {
    std::vector<cv::Point2f> p0, p1, p0b;
    p0.reserve(active_.size());
    for (std::size_t k : active_) p0.push_back(tracks_[k].points.back());
    std::vector<uchar> s1, s2;
    std::vector<float> e1, e2;
    const cv::TermCriteria crit(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, opt_.lk_iterations, opt_.lk_epsilon);
    cv::calcOpticalFlowPyrLK(prev_pyramid_, pyramid, p0, p1, s1, e1, win, opt_.lk_levels, crit);
    p0b = p0;  // initial guess for the backward pass
    cv::calcOpticalFlowPyrLK(pyramid, prev_pyramid_, p1, p0b, s2, e2, win, opt_.lk_levels, crit,
                             cv::OPTFLOW_USE_INITIAL_FLOW);
    const float bx = static_cast<float>(opt_.border);
    const float max_fb2 = static_cast<float>(opt_.fb_max_error * opt_.fb_max_error);
    for (std::size_t i = 0; i < p0.size(); ++i) {
      const cv::Point2f d = p0b[i] - p0[i];
      const bool ok = s1[i] && s2[i] && d.dot(d) <= max_fb2 && std::isfinite(p1[i].x) && std::isfinite(p1[i].y) &&
                      p1[i].x >= bx && p1[i].y >= bx && p1[i].x <= size_.width - 1 - bx &&
                      p1[i].y <= size_.height - 1 - bx;
      if (ok) {
        tracks_[active_[i]].points.push_back(p1[i]);
        still_active.push_back(active_[i]);
      } else {
        // An ended track keeps its history (the motion prior learns from all of them): at
        // its exact size, not the vector's doubled capacity.
        tracks_[active_[i]].points.shrink_to_fit();
      }
    }
  } else {
    for (std::size_t k : active_) tracks_[k].points.shrink_to_fit();  // all of them end here
  }
  st.tracked = static_cast<int>(still_active.size());
  st.lost = static_cast<int>(active_.size()) - st.tracked;
  active_ = std::move(still_active);

  if (!opt_.keep_finished_tracks) {
    std::vector<Track> keep;
    keep.reserve(active_.size());
    for (std::size_t& k : active_) {
      keep.push_back(std::move(tracks_[k]));
      k = keep.size() - 1;
    }
    tracks_ = std::move(keep);
  }
  if (!st.blank) detect(gray, st);
  st.active = static_cast<int>(active_.size());
  prev_pyramid_ = std::move(pyramid);
  ++frames_;
  st.ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  stats_.push_back(st);
  return st;
}

}  // namespace changedet
