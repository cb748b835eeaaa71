// Harris-Laplace (Mikolajczyk & Schmid 2004), written from the method:
//  - scale space sigma_I = sigma0 * 2^(o + i / S) over octaves o (each a 2x pyrDown of the
//    previous) and S scales per octave;
//  - at each scale the scale-adapted second-moment matrix
//      M = sigma_D^2 * G(sigma_I) * [Lx^2, LxLy; LxLy, Ly^2](sigma_D),  sigma_D = 0.7 sigma_I,
//    and the Harris measure det(M) - alpha trace(M)^2; candidates are its 8-neighbour
//    spatial maxima above a threshold;
//  - a candidate is kept when the scale-normalised Laplacian-of-Gaussian
//    sigma_I^2 |Lxx + Lyy| attains a local maximum over the neighbouring scales (its
//    characteristic scale), with sub-pixel position and scale by quadratic fits.
// Every (octave, scale) map is computed in parallel with cv::parallel_for_.
#include <algorithm>
#include <cmath>
#include <mutex>

#include <opencv2/imgproc.hpp>

#include "changedet/sbow.hpp"

namespace changedet::sbow {

void HarrisLaplaceOptions::check() const {
  CHANGEDET_CHECK(std::isfinite(sigma0) && sigma0 >= 0.8 && sigma0 <= 8,
                  "HarrisLaplaceOptions.sigma0 must be in [0.8, 8], got " << sigma0);
  CHANGEDET_CHECK(scales_per_octave >= 1 && scales_per_octave <= 8,
                  "HarrisLaplaceOptions.scales_per_octave must be in [1, 8], got " << scales_per_octave);
  CHANGEDET_CHECK(octaves >= 0 && octaves <= 12, "HarrisLaplaceOptions.octaves must be in [0, 12], got " << octaves);
  CHANGEDET_CHECK(min_octave_size >= 8, "HarrisLaplaceOptions.min_octave_size must be >= 8, got " << min_octave_size);
  CHANGEDET_CHECK(std::isfinite(differentiation_ratio) && differentiation_ratio > 0.3 && differentiation_ratio <= 1,
                  "HarrisLaplaceOptions.differentiation_ratio must be in (0.3, 1], got " << differentiation_ratio);
  CHANGEDET_CHECK(std::isfinite(alpha) && alpha > 0 && alpha < 0.25,
                  "HarrisLaplaceOptions.alpha must be in (0, 0.25), got " << alpha);
  CHANGEDET_CHECK(std::isfinite(harris_threshold) && harris_threshold >= 0,
                  "HarrisLaplaceOptions.harris_threshold must be >= 0, got " << harris_threshold);
  CHANGEDET_CHECK(std::isfinite(laplacian_threshold) && laplacian_threshold >= 0,
                  "HarrisLaplaceOptions.laplacian_threshold must be >= 0, got " << laplacian_threshold);
  CHANGEDET_CHECK(max_features >= 0, "HarrisLaplaceOptions.max_features must be >= 0, got " << max_features);
  CHANGEDET_CHECK(border >= 2, "HarrisLaplaceOptions.border must be >= 2, got " << border);
}

HarrisLaplace::HarrisLaplace(const HarrisLaplaceOptions& options) : options_(options) { options_.check(); }

cv::Ptr<HarrisLaplace> HarrisLaplace::create(const HarrisLaplaceOptions& options) {
  return cv::makePtr<HarrisLaplace>(options);
}

namespace {

cv::Mat to_gray_u8(cv::InputArray image, const char* what) {
  const cv::Mat m = image.getMat();
  check_image(m, what);
  if (m.channels() == 1) return m;
  cv::Mat g;
  cv::cvtColor(m, g, m.channels() == 3 ? cv::COLOR_BGR2GRAY : cv::COLOR_BGRA2GRAY);
  return g;
}

int ksize_for(double sigma) { return 2 * static_cast<int>(std::ceil(3.0 * sigma)) + 1; }

// Blurs an image whose blur is sigma_have up to sigma_want.
void blur_to(const cv::Mat& src, cv::Mat& dst, double sigma_want, double sigma_have) {
  const double s = std::sqrt(std::max(sigma_want * sigma_want - sigma_have * sigma_have, 0.01));
  const int k = ksize_for(s);
  cv::GaussianBlur(src, dst, cv::Size(k, k), s, s, cv::BORDER_REFLECT_101);
}

struct Candidate {
  float x, y, sigma, response;
};

}  // namespace

void HarrisLaplace::detect(cv::InputArray image, std::vector<cv::KeyPoint>& keypoints, cv::InputArray mask_in) {
  const cv::Mat gray = to_gray_u8(image, "HarrisLaplace::detect");
  const cv::Mat mask = mask_in.getMat();
  if (!mask.empty()) {
    CHANGEDET_CHECK(mask.type() == CV_8UC1 && mask.size() == gray.size(),
                    "HarrisLaplace::detect: mask must be CV_8UC1 of the image size " << gray.cols << "x" << gray.rows
                                                                                   << ", got " << mask.cols << "x"
                                                                                   << mask.rows << " type " << mask.type());
  }
  const HarrisLaplaceOptions& o = options_;
  const int S = o.scales_per_octave;

  // Octave bases: octave 0 is the image (assumed blur 0.5); octave n+1 = pyrDown(octave n)
  // (binomial 5-tap, variance 1), so each base has blur about 0.56 in its own pixels.
  std::vector<cv::Mat> base;
  {
    cv::Mat f;
    gray.convertTo(f, CV_32F, 1.0 / 255.0);
    base.push_back(f);
    const int max_oct = o.octaves > 0 ? o.octaves : 64;
    while (static_cast<int>(base.size()) < max_oct) {
      const cv::Mat& last = base.back();
      if (std::min(last.cols, last.rows) / 2 < o.min_octave_size) break;
      cv::Mat d;
      cv::pyrDown(last, d);
      base.push_back(d);
    }
  }
  CHANGEDET_CHECK(std::min(gray.cols, gray.rows) >= 2 * o.border + 3,
                  "HarrisLaplace::detect: image " << gray.cols << "x" << gray.rows << " too small");
  const int n_oct = static_cast<int>(base.size());
  auto sigma_of = [&](int i) { return o.sigma0 * std::pow(2.0, static_cast<double>(i) / S); };
  auto base_blur = [](int oct) { return oct == 0 ? 0.5 : 0.56; };

  // Maps: LoG at scales -1..S (index i + 1), Harris at 0..S-1.
  std::vector<std::vector<cv::Mat>> log_maps(n_oct, std::vector<cv::Mat>(S + 2));
  std::vector<std::vector<cv::Mat>> harris(n_oct, std::vector<cv::Mat>(S));
  struct Task {
    int oct, i;
    bool is_log;
  };
  std::vector<Task> tasks;
  for (int oc = 0; oc < n_oct; ++oc) {
    for (int i = 0; i < S; ++i) tasks.push_back({oc, i, false});
    for (int i = -1; i <= S; ++i) tasks.push_back({oc, i, true});
  }
  const float alpha = static_cast<float>(o.alpha);
  cv::parallel_for_(cv::Range(0, static_cast<int>(tasks.size())), [&](const cv::Range& r) {
    for (int t = r.start; t < r.end; ++t) {
      const Task& task = tasks[t];
      const cv::Mat& I = base[task.oct];
      const double sI = sigma_of(task.i);
      if (task.is_log) {
        cv::Mat L, lap;
        blur_to(I, L, sI, base_blur(task.oct));
        cv::Laplacian(L, lap, CV_32F, 1, 1.0, 0.0, cv::BORDER_REFLECT_101);
        const float s2 = static_cast<float>(sI * sI);
        for (int y = 0; y < lap.rows; ++y) {
          float* p = lap.ptr<float>(y);
          for (int x = 0; x < lap.cols; ++x) p[x] = s2 * std::fabs(p[x]);
        }
        log_maps[task.oct][task.i + 1] = lap;
      } else {
        const double sD = o.differentiation_ratio * sI;
        cv::Mat Ld, Lx, Ly;
        blur_to(I, Ld, sD, base_blur(task.oct));
        cv::Sobel(Ld, Lx, CV_32F, 1, 0, 1, 0.5, 0.0, cv::BORDER_REFLECT_101);
        cv::Sobel(Ld, Ly, CV_32F, 0, 1, 1, 0.5, 0.0, cv::BORDER_REFLECT_101);
        cv::Mat a = Lx.mul(Lx), b = Lx.mul(Ly), c = Ly.mul(Ly);
        const int k = ksize_for(sI);
        cv::GaussianBlur(a, a, cv::Size(k, k), sI, sI, cv::BORDER_REFLECT_101);
        cv::GaussianBlur(b, b, cv::Size(k, k), sI, sI, cv::BORDER_REFLECT_101);
        cv::GaussianBlur(c, c, cv::Size(k, k), sI, sI, cv::BORDER_REFLECT_101);
        const float d2 = static_cast<float>(sD * sD);
        cv::Mat R(I.size(), CV_32F);
        for (int y = 0; y < R.rows; ++y) {
          const float* pa = a.ptr<float>(y);
          const float* pb = b.ptr<float>(y);
          const float* pc = c.ptr<float>(y);
          float* pr = R.ptr<float>(y);
          for (int x = 0; x < R.cols; ++x) {
            const float A = d2 * pa[x], B = d2 * pb[x], C = d2 * pc[x];
            const float tr = A + C;
            pr[x] = A * C - B * B - alpha * tr * tr;
          }
        }
        harris[task.oct][task.i] = R;
      }
    }
  }, static_cast<double>(tasks.size()));

  // Candidates per (octave, scale): Harris spatial maxima whose LoG peaks over scales.
  std::vector<std::vector<Candidate>> found(static_cast<std::size_t>(n_oct) * S);
  const float thr_h = static_cast<float>(o.harris_threshold);
  const float thr_l = static_cast<float>(o.laplacian_threshold);
  cv::parallel_for_(cv::Range(0, n_oct * S), [&](const cv::Range& r) {
    for (int t = r.start; t < r.end; ++t) {
      const int oc = t / S, i = t % S;
      const cv::Mat& R = harris[oc][i];
      const cv::Mat& Lp = log_maps[oc][i];
      const cv::Mat& Lc = log_maps[oc][i + 1];
      const cv::Mat& Ln = log_maps[oc][i + 2];
      const int bd = o.border;
      const float step = static_cast<float>(1 << oc);
      std::vector<Candidate>& out = found[t];
      for (int y = bd; y < R.rows - bd; ++y) {
        const float* r0 = R.ptr<float>(y - 1);
        const float* r1 = R.ptr<float>(y);
        const float* r2 = R.ptr<float>(y + 1);
        for (int x = bd; x < R.cols - bd; ++x) {
          const float v = r1[x];
          if (v <= thr_h) continue;
          if (!(v > r1[x - 1] && v > r1[x + 1] && v > r0[x - 1] && v > r0[x] && v > r0[x + 1] && v > r2[x - 1] &&
                v > r2[x] && v > r2[x + 1]))
            continue;
          const float lc = Lc.at<float>(y, x);
          if (lc <= thr_l) continue;
          const float lp = Lp.at<float>(y, x), ln = Ln.at<float>(y, x);
          if (!(lc > lp && lc > ln)) continue;
          // Sub-pixel position and scale from 1-D quadratic fits.
          auto peak = [](float m, float c0, float p) {
            const float den = m - 2 * c0 + p;
            if (den >= 0) return 0.0f;
            return std::clamp(0.5f * (m - p) / den, -0.5f, 0.5f);
          };
          const float dx = peak(r1[x - 1], v, r1[x + 1]);
          const float dy = peak(r0[x], v, r2[x]);
          const float ds = peak(lp, lc, ln);
          if (!mask.empty()) {
            const int mx = std::clamp(static_cast<int>(std::lround((x + dx) * step)), 0, mask.cols - 1);
            const int my = std::clamp(static_cast<int>(std::lround((y + dy) * step)), 0, mask.rows - 1);
            if (!mask.at<std::uint8_t>(my, mx)) continue;
          }
          const float sigma = static_cast<float>(o.sigma0 * std::pow(2.0, oc + (i + ds) / S));
          out.push_back({(x + dx) * step, (y + dy) * step, sigma, v});
        }
      }
    }
  });

  std::vector<Candidate> all;
  for (auto& f : found) all.insert(all.end(), f.begin(), f.end());
  std::sort(all.begin(), all.end(), [](const Candidate& a, const Candidate& b) {
    if (a.response != b.response) return a.response > b.response;
    if (a.y != b.y) return a.y < b.y;
    if (a.x != b.x) return a.x < b.x;
    return a.sigma < b.sigma;
  });
  if (o.max_features > 0 && all.size() > static_cast<std::size_t>(o.max_features)) all.resize(o.max_features);

  keypoints.clear();
  keypoints.reserve(all.size());
  for (const Candidate& c : all) keypoints.push_back(keypoint(c.x, c.y, c.sigma, c.response));
}

cv::KeyPoint HarrisLaplace::keypoint(float x, float y, float sigma, float response) {
  CHANGEDET_CHECK(std::isfinite(x) && std::isfinite(y) && std::isfinite(sigma) && sigma > 0,
                  "HarrisLaplace::keypoint: (" << x << ", " << y << ") sigma " << sigma << " is not usable");
  cv::KeyPoint kp(x, y, 2.0f * sigma, 0.0f, response);
  // SIFT's packing (octave | layer << 8): cv::SIFT::compute then samples its pyramid level
  // (octave, layer), whose blur is 1.6 * 2^(octave + layer / 3) pixels, nearest to sigma.
  const double tl = std::log2(std::max(sigma / 1.6, 1.0));
  int oc = static_cast<int>(std::floor(tl));
  int layer = static_cast<int>(std::lround(3.0 * (tl - oc)));
  if (layer >= 3) {
    layer -= 3;
    ++oc;
  }
  oc = std::min(oc, 15);
  kp.octave = (oc & 255) | ((layer & 255) << 8);
  kp.class_id = -1;
  return kp;
}

void HarrisLaplace::compute(cv::InputArray image, std::vector<cv::KeyPoint>& keypoints, cv::OutputArray descriptors) {
  detectAndCompute(image, cv::noArray(), keypoints, descriptors, true);
}

void HarrisLaplace::detectAndCompute(cv::InputArray image, cv::InputArray mask, std::vector<cv::KeyPoint>& keypoints,
                                     cv::OutputArray descriptors, bool useProvidedKeypoints) {
  const cv::Mat gray = to_gray_u8(image, "HarrisLaplace::detectAndCompute");
  if (!useProvidedKeypoints) detect(gray, keypoints, mask);
  for (const cv::KeyPoint& k : keypoints) {
    CHANGEDET_CHECK(std::isfinite(k.pt.x) && std::isfinite(k.pt.y) && std::isfinite(k.size) && k.size > 0,
                    "HarrisLaplace::compute: keypoint at (" << k.pt.x << ", " << k.pt.y << ") with size " << k.size
                                                            << " is not usable");
    const int oc = static_cast<signed char>(k.octave & 255), layer = (k.octave >> 8) & 255;
    CHANGEDET_CHECK(oc >= -1 && oc < 16 && layer <= 5,
                    "HarrisLaplace::compute: keypoint octave field " << k.octave << " is not SIFT-packed");
  }
  if (keypoints.empty()) {
    descriptors.create(0, 128, CV_32F);
    return;
  }
  // SIFT builds its pyramid up to the highest octave asked for: keep it above 8 pixels.
  int max_oc = 0;
  while ((std::min(gray.cols, gray.rows) >> (max_oc + 1)) >= 8) ++max_oc;
  for (cv::KeyPoint& k : keypoints) {
    const int oc = static_cast<signed char>(k.octave & 255);
    if (oc > max_oc) k.octave = (k.octave & ~255) | max_oc;
  }
  cv::Ptr<cv::SIFT> sift = cv::SIFT::create();
  cv::Mat desc;
  sift->compute(gray, keypoints, desc);
  CHANGEDET_RUNTIME(desc.rows == static_cast<int>(keypoints.size()),
                    "HarrisLaplace::compute: SIFT returned " << desc.rows << " descriptors for " << keypoints.size()
                                                             << " keypoints");
  desc.copyTo(descriptors);
}

}  // namespace changedet::sbow
