// Detector repeatability by the overlap-error protocol of Mikolajczyk et al. (IJCV 2005),
// for scale-invariant (circular) regions: region = circle of radius 3 sigma; region 2 is
// mapped into image 1 by the local affine approximation of H^-1; both are scaled so that
// region 1 has radius 30; overlap error = 1 - |intersection| / |union| on a 1-unit grid.
#include <algorithm>
#include <cmath>
#include <tuple>

#include "changedet/sbow.hpp"

namespace changedet::sbow {

namespace {

cv::Point2d apply(const cv::Matx33d& H, const cv::Point2d& p) {
  const double w = H(2, 0) * p.x + H(2, 1) * p.y + H(2, 2);
  return {(H(0, 0) * p.x + H(0, 1) * p.y + H(0, 2)) / w, (H(1, 0) * p.x + H(1, 1) * p.y + H(1, 2)) / w};
}

// Jacobian of the homography at p.
cv::Matx22d jacobian(const cv::Matx33d& H, const cv::Point2d& p) {
  const double w = H(2, 0) * p.x + H(2, 1) * p.y + H(2, 2);
  const double u = H(0, 0) * p.x + H(0, 1) * p.y + H(0, 2);
  const double v = H(1, 0) * p.x + H(1, 1) * p.y + H(1, 2);
  return {(H(0, 0) * w - u * H(2, 0)) / (w * w), (H(0, 1) * w - u * H(2, 1)) / (w * w),
          (H(1, 0) * w - v * H(2, 0)) / (w * w), (H(1, 1) * w - v * H(2, 1)) / (w * w)};
}

bool inside(const cv::Point2d& p, cv::Size s) { return p.x >= 0 && p.y >= 0 && p.x < s.width && p.y < s.height; }

constexpr double kMagnification = 3.0;  // region radius = 3 sigma
constexpr double kNormRadius = 30.0;

}  // namespace

RepeatabilityResult repeatability(const std::vector<cv::KeyPoint>& keypoints1,
                                  const std::vector<cv::KeyPoint>& keypoints2, const cv::Matx33d& H,
                                  cv::Size image1, cv::Size image2, double max_overlap_error) {
  CHANGEDET_CHECK(image1.area() > 0 && image2.area() > 0, "repeatability: image sizes must be positive");
  CHANGEDET_CHECK(max_overlap_error > 0 && max_overlap_error < 1,
                  "repeatability: max_overlap_error must be in (0, 1), got " << max_overlap_error);
  const cv::Matx33d Hm = H;
  CHANGEDET_CHECK(std::isfinite(cv::determinant(Hm)) && std::abs(cv::determinant(Hm)) > 1e-12,
                  "repeatability: the homography is singular or not finite");
  const cv::Matx33d Hinv = Hm.inv();

  struct R1 {
    cv::Point2d c;
    double r;
  };
  struct R2 {
    cv::Point2d c;   // centre mapped into image 1
    cv::Matx22d G;   // region 2 in image 1: c + G u, |u| <= 1 (unnormalised)
    double area;     // |det G|
  };
  std::vector<R1> r1;
  for (std::size_t i = 0; i < keypoints1.size(); ++i) {
    const auto& k = keypoints1[i];
    const cv::Point2d c(k.pt.x, k.pt.y);
    CHANGEDET_CHECK(std::isfinite(c.x) && std::isfinite(c.y) && k.size > 0,
                    "repeatability: keypoint " << i << " of image 1 is not usable");
    if (!inside(c, image1) || !inside(apply(Hm, c), image2)) continue;
    r1.push_back({c, kMagnification * 0.5 * k.size});
  }
  std::vector<R2> r2;
  for (std::size_t j = 0; j < keypoints2.size(); ++j) {
    const auto& k = keypoints2[j];
    const cv::Point2d c(k.pt.x, k.pt.y);
    CHANGEDET_CHECK(std::isfinite(c.x) && std::isfinite(c.y) && k.size > 0,
                    "repeatability: keypoint " << j << " of image 2 is not usable");
    if (!inside(c, image2)) continue;
    const cv::Point2d c1 = apply(Hinv, c);
    if (!inside(c1, image1)) continue;
    const double rr = kMagnification * 0.5 * k.size;
    const cv::Matx22d G = jacobian(Hinv, c) * rr;
    r2.push_back({c1, G, std::abs(G(0, 0) * G(1, 1) - G(0, 1) * G(1, 0))});
  }
  RepeatabilityResult res;
  res.common1 = static_cast<int>(r1.size());
  res.common2 = static_cast<int>(r2.size());
  if (r1.empty() || r2.empty()) return res;

  const double min_ratio = 1.0 - max_overlap_error;
  std::vector<std::vector<std::tuple<double, int, int>>> pairs(r1.size());
  cv::parallel_for_(cv::Range(0, static_cast<int>(r1.size())), [&](const cv::Range& rg) {
    for (int i = rg.start; i < rg.end; ++i) {
      const R1& a = r1[i];
      const double f = kNormRadius / a.r;
      const double area1 = a.r * a.r;  // areas without pi
      for (int j = 0; j < static_cast<int>(r2.size()); ++j) {
        const R2& b = r2[j];
        const double ratio = std::min(area1, b.area) / std::max(area1, b.area);
        if (ratio < min_ratio) continue;  // the error is at least 1 - ratio
        const cv::Matx22d G = b.G * f;
        const cv::Point2d m = (b.c - a.c) * f;
        const double hx = std::sqrt(G(0, 0) * G(0, 0) + G(0, 1) * G(0, 1));
        const double hy = std::sqrt(G(1, 0) * G(1, 0) + G(1, 1) * G(1, 1));
        if (std::abs(m.x) > kNormRadius + hx || std::abs(m.y) > kNormRadius + hy) continue;
        const double det = G(0, 0) * G(1, 1) - G(0, 1) * G(1, 0);
        if (!(std::abs(det) > 1e-12)) continue;
        const cv::Matx22d Q(G(1, 1) / det, -G(0, 1) / det, -G(1, 0) / det, G(0, 0) / det);
        const double x0 = std::min(-kNormRadius, m.x - hx), x1 = std::max(kNormRadius, m.x + hx);
        const double y0 = std::min(-kNormRadius, m.y - hy), y1 = std::max(kNormRadius, m.y + hy);
        long inter = 0, uni = 0;
        const double R2n = kNormRadius * kNormRadius;
        for (double y = y0 + 0.5; y < y1; y += 1.0) {
          for (double x = x0 + 0.5; x < x1; x += 1.0) {
            const bool in1 = x * x + y * y <= R2n;
            const double dx = x - m.x, dy = y - m.y;
            const double u = Q(0, 0) * dx + Q(0, 1) * dy, v = Q(1, 0) * dx + Q(1, 1) * dy;
            const bool in2 = u * u + v * v <= 1.0;
            inter += in1 && in2;
            uni += in1 || in2;
          }
        }
        if (uni == 0) continue;
        const double err = 1.0 - static_cast<double>(inter) / static_cast<double>(uni);
        if (err < max_overlap_error) pairs[i].emplace_back(err, i, j);
      }
    }
  });
  std::vector<std::tuple<double, int, int>> all;
  for (auto& p : pairs) all.insert(all.end(), p.begin(), p.end());
  std::sort(all.begin(), all.end());
  std::vector<char> used1(r1.size(), 0), used2(r2.size(), 0);
  for (const auto& [err, i, j] : all) {
    (void)err;
    if (used1[i] || used2[j]) continue;
    used1[i] = used2[j] = 1;
    ++res.correspondences;
  }
  res.repeatability = static_cast<double>(res.correspondences) / std::min(res.common1, res.common2);
  return res;
}

}  // namespace changedet::sbow
