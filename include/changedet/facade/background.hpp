// A static camera's background model in the default scorer; part of the changedet facade
// (changedet/changedet.hpp includes every part). The model is imgdiff::BackgroundModel,
// kept in the map; these helpers wire it between the map's frames, the verified scorer's
// points and the change regions (docs/scoring.md, "Static cameras").
#pragma once

#include <algorithm>
#include <cmath>
#include <optional>
#include <vector>

#include <opencv2/core.hpp>

#include "changedet/core.hpp"
#include "changedet/image_difference.hpp"
#include "changedet/sbow.hpp"

namespace changedet::facade_detail {

/// Up to `count` positions of [first, first + n), evenly spaced.
inline std::vector<std::size_t> evenly_spaced_positions(std::size_t first, std::size_t n, std::size_t count) {
  std::vector<std::size_t> positions;
  count = std::min(count, n);
  for (std::size_t k = 0; k < count; ++k) positions.push_back(first + k * n / count);
  return positions;
}

/// The frames at evenly_spaced_positions, grey.
inline std::vector<cv::Mat> evenly_spaced_frames(const Sequence& sequence, std::size_t first, std::size_t n,
                                                 std::size_t count) {
  std::vector<cv::Mat> frames;
  for (std::size_t p : evenly_spaced_positions(first, n, count))
    frames.push_back(sequence.load_image(p, cv::IMREAD_GRAYSCALE));
  return frames;
}

/// The background model of a map's frames, or nothing when they are not one static viewpoint.
/// Five frames decide first whether the camera moved (a moving camera's frames differ by tens
/// of grey levels almost everywhere), so a moving map reads 5 more images, not 60.
inline std::optional<imgdiff::BackgroundModel> background_of(const Sequence& sequence,
                                                             const imgdiff::BackgroundModelOptions& options) {
  if (!options.enabled || sequence.size() < 2) return std::nullopt;
  const std::vector<cv::Mat> few = evenly_spaced_frames(sequence, 0, sequence.size(), 5);
  if (!imgdiff::BackgroundModel::Create(few, options)) return std::nullopt;
  return imgdiff::BackgroundModel::Create(
      evenly_spaced_frames(sequence, 0, sequence.size(), static_cast<std::size_t>(options.frames)), options);
}

/// One point at each blob's peak (at most `max_points`, highest blobs first), kept far enough
/// inside the image for its SIFT window: a changed area is scored where it differs most from
/// the background even when it has no corner of its own.
inline std::vector<Keypoint> blob_peak_keypoints(const std::vector<imgdiff::ChangeBlob>& blobs, cv::Size image,
                                                 std::size_t max_points = 64) {
  std::vector<Keypoint> out;
  for (const auto& b : blobs) {
    if (out.size() >= max_points) break;
    const float side = static_cast<float>(std::sqrt(static_cast<double>(b.area)));
    const float sigma = std::clamp(side / 4.0f, 1.6f, 32.0f);
    const float margin = 4 * sigma;
    if (image.width <= 2 * margin || image.height <= 2 * margin) continue;
    Keypoint k;
    k.x = std::clamp(b.peak.x, margin, image.width - margin);
    k.y = std::clamp(b.peak.y, margin, image.height - margin);
    k.scale = sigma;
    out.push_back(k);
  }
  return out;
}

/// Change regions from the background's blobs: each blob's box, its members the scored points
/// inside it, its score the best member's (every blob holds at least its peak point when
/// blob_peak_keypoints gave it one; a blob without members scores weight * peak evidence).
/// Best first.
inline std::vector<sbow::ChangeRegion> blob_regions(const std::vector<imgdiff::ChangeBlob>& blobs,
                                                    const std::vector<sbow::FeatureScore>& scores, double weight) {
  std::vector<sbow::ChangeRegion> regions;
  for (const auto& b : blobs) {
    sbow::ChangeRegion g;
    g.box = b.box;
    g.score = static_cast<float>(weight * b.peak_value);
    bool any = false;
    for (std::size_t i = 0; i < scores.size(); ++i) {
      if (!b.box.contains(scores[i].x, scores[i].y)) continue;
      g.members.push_back(static_cast<int>(i));
      g.score = any ? std::max(g.score, scores[i].likelihood) : scores[i].likelihood;
      any = true;
    }
    g.features = static_cast<int>(g.members.size());
    regions.push_back(std::move(g));
  }
  std::stable_sort(regions.begin(), regions.end(),
                   [](const sbow::ChangeRegion& a, const sbow::ChangeRegion& b) { return a.score > b.score; });
  return regions;
}

/// Share of `inner`'s area inside `outer` (0 for an empty inner box).
inline double nested_share(const Box& inner, const Box& outer) {
  const double w = std::min(inner.x1, outer.x1) - std::max(inner.x0, outer.x0);
  const double h = std::min(inner.y1, outer.y1) - std::max(inner.y0, outer.y0);
  const double area = (inner.x1 - inner.x0) * (inner.y1 - inner.y0);
  return w > 0 && h > 0 && area > 0 ? w * h / area : 0.0;
}

/// The regions of both lists as one list of changes, best first. In score order each region
/// either joins one kept before it or is kept itself: a kept region lying inside it (at least
/// `nested` of its area) takes its box, the outer extent of one change (a blob fragment of an
/// object whose points span it, or grouped points on part of a textureless car's blob); one it
/// lies inside takes its members; one it overlaps by IoU >= `overlap` makes it a duplicate.
/// A kept region keeps its score (the better one's) and the union of the members.
inline std::vector<sbow::ChangeRegion> merge_nested(std::vector<sbow::ChangeRegion> a,
                                                    const std::vector<sbow::ChangeRegion>& b, double nested,
                                                    double overlap) {
  a.insert(a.end(), b.begin(), b.end());
  std::stable_sort(a.begin(), a.end(),
                   [](const sbow::ChangeRegion& x, const sbow::ChangeRegion& y) { return x.score > y.score; });
  std::vector<sbow::ChangeRegion> kept;
  const auto join = [](sbow::ChangeRegion& into, const sbow::ChangeRegion& from) {
    into.members.insert(into.members.end(), from.members.begin(), from.members.end());
    std::sort(into.members.begin(), into.members.end());
    into.members.erase(std::unique(into.members.begin(), into.members.end()), into.members.end());
    into.features = static_cast<int>(into.members.size());
  };
  for (auto& g : a) {
    bool joined = false;
    for (auto& k : kept) {
      if (nested_share(k.box, g.box) >= nested) {
        k.box = g.box;
        join(k, g);
      } else if (nested_share(g.box, k.box) >= nested) {
        join(k, g);
      } else if (g.box.iou(k.box) < overlap) {
        continue;
      }
      joined = true;
      break;
    }
    if (!joined) kept.push_back(std::move(g));
  }
  return kept;
}

}  // namespace changedet::facade_detail
