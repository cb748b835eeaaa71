// Image-difference baselines: flow-registered difference and median background.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>

#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "changedet/core/serialize.hpp"
#include "changedet/image_difference.hpp"

namespace changedet::imgdiff {

void DifferenceOptions::check() const {
  CHANGEDET_CHECK(std::isfinite(sigma) && sigma >= 0 && sigma <= 100,
                  "DifferenceOptions.sigma must be in [0, 100] pixels, got " << sigma);
}

cv::Mat to_grey(const cv::Mat& image, const char* what) {
  check_image(image, what);
  cv::Mat g;
  if (image.channels() == 1) g = image;
  else if (image.channels() == 3) cv::cvtColor(image, g, cv::COLOR_BGR2GRAY);
  else cv::cvtColor(image, g, cv::COLOR_BGRA2GRAY);
  return g;
}

namespace {
cv::Mat smoothed_abs_difference(const cv::Mat& a8, const cv::Mat& b8, double sigma) {
  cv::Mat a, b, d;
  a8.convertTo(a, CV_32F);
  b8.convertTo(b, CV_32F);
  cv::absdiff(a, b, d);
  if (sigma > 0) cv::GaussianBlur(d, d, cv::Size(), sigma, sigma, cv::BORDER_REPLICATE);
  return d;
}
// The reference (grey, the query's size) warped onto the query by OpenCV's DIS optical flow
// (`preset`: flow_difference's baseline keeps MEDIUM) from the query to the reference: query
// pixel p sees reference pixel p + flow(p); linear, replicated border.
cv::Mat warped_by_flow(const cv::Mat& query_grey, const cv::Mat& reference_grey,
                       int preset = cv::DISOpticalFlow::PRESET_MEDIUM) {
  cv::Ptr<cv::DISOpticalFlow> dis = cv::DISOpticalFlow::create(preset);
  cv::Mat flow;
  dis->calc(query_grey, reference_grey, flow);
  cv::Mat map(query_grey.size(), CV_32FC2);
  for (int y = 0; y < query_grey.rows; ++y) {
    const cv::Point2f* f = flow.ptr<cv::Point2f>(y);
    cv::Point2f* m = map.ptr<cv::Point2f>(y);
    for (int x = 0; x < query_grey.cols; ++x) m[x] = cv::Point2f(x + f[x].x, y + f[x].y);
  }
  cv::Mat warped;
  cv::remap(reference_grey, warped, map, cv::noArray(), cv::INTER_LINEAR, cv::BORDER_REPLICATE);
  return warped;
}
}  // namespace

cv::Mat flow_difference(const cv::Mat& query, const std::vector<cv::Mat>& references, const DifferenceOptions& options) {
  options.check();
  CHANGEDET_CHECK(!references.empty(), "flow_difference: no reference images");
  const cv::Mat q = to_grey(query, "flow_difference: query");
  cv::Mat best;
  for (std::size_t r = 0; r < references.size(); ++r) {
    cv::Mat ref = to_grey(references[r], "flow_difference: reference");
    if (ref.size() != q.size()) cv::resize(ref, ref, q.size(), 0, 0, cv::INTER_AREA);
    const cv::Mat d = smoothed_abs_difference(q, warped_by_flow(q, ref), options.sigma);
    if (best.empty()) best = d;
    else cv::min(best, d, best);
  }
  return best;
}

namespace {
// The fields both evidence models (background, registered references) share, checked alike.
void check_evidence_fields(const char* what, double sigma, float blob_threshold, int blob_min_area, double weight) {
  CHANGEDET_CHECK(std::isfinite(sigma) && sigma >= 0 && sigma <= 50, what << ".sigma must be in [0, 50], got " << sigma);
  CHANGEDET_CHECK(std::isfinite(blob_threshold) && blob_threshold > 0 && blob_threshold <= 1000,
                  what << ".blob_threshold must be in (0, 1000], got " << blob_threshold);
  CHANGEDET_CHECK(blob_min_area >= 1 && blob_min_area <= 1000000,
                  what << ".blob_min_area must be in [1, 1e6] pixels, got " << blob_min_area);
  CHANGEDET_CHECK(std::isfinite(weight) && weight >= 0 && weight <= 1000, what << ".weight must be in [0, 1000], got " << weight);
}
}  // namespace

void RegisteredEvidenceOptions::check() const {
  CHANGEDET_CHECK(references >= 1 && references <= 100, "RegisteredEvidenceOptions.references must be in [1, 100], got " << references);
  CHANGEDET_CHECK(working_width >= 32 && working_width <= 16384,
                  "RegisteredEvidenceOptions.working_width must be in [32, 16384] pixels, got " << working_width);
  CHANGEDET_CHECK(flow == "ultrafast" || flow == "fast" || flow == "medium",
                  "RegisteredEvidenceOptions.flow must be ultrafast, fast or medium, got '" << flow << "'");
  CHANGEDET_CHECK(std::isfinite(normalise_sigma) && normalise_sigma >= 0.5 && normalise_sigma <= 100,
                  "RegisteredEvidenceOptions.normalise_sigma must be in [0.5, 100], got " << normalise_sigma);
  CHANGEDET_CHECK(std::isfinite(contrast_floor) && contrast_floor >= 0.1 && contrast_floor <= 255,
                  "RegisteredEvidenceOptions.contrast_floor must be in [0.1, 255] grey levels, got " << contrast_floor);
  check_evidence_fields("RegisteredEvidenceOptions", sigma, blob_threshold, blob_min_area, weight);
  CHANGEDET_CHECK(std::isfinite(max_evidence) && max_evidence > 0 && max_evidence <= 1000,
                  "RegisteredEvidenceOptions.max_evidence must be in (0, 1000], got " << max_evidence);
  CHANGEDET_CHECK(std::isfinite(peak_extent_threshold) && peak_extent_threshold > 0 &&
                      peak_extent_threshold <= blob_threshold,
                  "RegisteredEvidenceOptions.peak_extent_threshold must be in (0, blob_threshold = "
                      << blob_threshold << "], got " << peak_extent_threshold);
  CHANGEDET_CHECK(std::isfinite(max_residual) && max_residual > 0 && max_residual <= 100,
                  "RegisteredEvidenceOptions.max_residual must be in (0, 100], got " << max_residual);
}

namespace {
// (g - local mean) / (local contrast + floor), over a Gaussian window: what is left of a
// place's look after its brightness and contrast.
cv::Mat locally_normalised(const cv::Mat& grey8, double sigma, double floor) {
  cv::Mat g, mean, sq, var;
  grey8.convertTo(g, CV_32F);
  cv::GaussianBlur(g, mean, cv::Size(), sigma, sigma, cv::BORDER_REPLICATE);
  cv::GaussianBlur(g.mul(g), sq, cv::Size(), sigma, sigma, cv::BORDER_REPLICATE);
  var = sq - mean.mul(mean);
  cv::max(var, 0.0, var);
  cv::Mat sd;
  cv::sqrt(var, sd);
  return (g - mean) / (sd + floor);
}

float median_of_mat(const cv::Mat& m32) {
  std::vector<float> v(m32.begin<float>(), m32.end<float>());
  if (v.empty()) return 0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}
}  // namespace

struct RegistrationJob::State {
  RegisteredEvidenceOptions options;
  cv::Size query_size;      // the query's own size (the evidence is returned at it)
  cv::Size work;            // working size
  cv::Mat q, qn;            // query at the working size, and locally normalised
  int preset = cv::DISOpticalFlow::PRESET_MEDIUM;
  std::vector<cv::Mat> grey;   // the references, grey
  std::vector<cv::Mat> diffs;  // per reference, once registered
  std::atomic<int> next{0};
  std::atomic<int> completed{0};
};

RegistrationJob::RegistrationJob(const cv::Mat& query, const std::vector<cv::Mat>& references,
                                 const RegisteredEvidenceOptions& options)
    : state_(std::make_unique<State>()) {
  options.check();
  CHANGEDET_CHECK(!references.empty(), "registered_evidence: no reference images");
  State& st = *state_;
  st.options = options;
  const cv::Mat q_full = to_grey(query, "registered_evidence: query");
  st.query_size = q_full.size();
  // One working width for every image size: the smoothing and normalisation windows are in
  // its pixels, and a 1024 px query costs what a 640 px one does.
  const double scale = std::min(1.0, static_cast<double>(options.working_width) / q_full.cols);
  st.work = cv::Size(std::max(16, static_cast<int>(std::lround(q_full.cols * scale))),
                     std::max(16, static_cast<int>(std::lround(q_full.rows * scale))));
  if (st.work == q_full.size()) st.q = q_full;
  else cv::resize(q_full, st.q, st.work, 0, 0, cv::INTER_AREA);
  st.qn = locally_normalised(st.q, options.normalise_sigma, options.contrast_floor);
  const std::size_t count = std::min<std::size_t>(references.size(), static_cast<std::size_t>(options.references));
  st.preset = options.flow == "ultrafast" ? cv::DISOpticalFlow::PRESET_ULTRAFAST
              : options.flow == "fast"    ? cv::DISOpticalFlow::PRESET_FAST
                                          : cv::DISOpticalFlow::PRESET_MEDIUM;
  st.grey.resize(count);
  for (std::size_t r = 0; r < count; ++r) st.grey[r] = to_grey(references[r], "registered_evidence: reference");
  st.diffs.resize(count);
}

RegistrationJob::~RegistrationJob() = default;

int RegistrationJob::references() const { return static_cast<int>(state_->grey.size()); }

bool RegistrationJob::register_reference(int r) {
  State& st = *state_;
  CHANGEDET_CHECK(r >= 0 && r < references(), "RegistrationJob: no reference " << r);
  cv::Mat ref = st.grey[static_cast<std::size_t>(r)];
  if (ref.size() != st.work)
    cv::resize(ref, ref, st.work, 0, 0, ref.cols > st.work.width ? cv::INTER_AREA : cv::INTER_LINEAR);
  cv::Mat d;
  cv::absdiff(st.qn,
              locally_normalised(warped_by_flow(st.q, ref, st.preset), st.options.normalise_sigma,
                                 st.options.contrast_floor),
              d);
  if (st.options.sigma > 0) cv::GaussianBlur(d, d, cv::Size(), st.options.sigma, st.options.sigma, cv::BORDER_REPLICATE);
  st.diffs[static_cast<std::size_t>(r)] = d;
  return st.completed.fetch_add(1) + 1 == references();
}

bool RegistrationJob::work() {
  bool last = false;
  for (int r = state_->next++; r < references(); r = state_->next++) last = register_reference(r) || last;
  return last;
}

int RegistrationJob::untaken() const { return std::max(0, references() - state_->next.load()); }

cv::Mat RegistrationJob::evidence(double* residual) const {
  const State& st = *state_;
  for (const cv::Mat& d : st.diffs) CHANGEDET_CHECK(!d.empty(), "RegistrationJob::evidence: a reference is not registered yet");
  cv::Mat best = st.diffs[0].clone();
  for (std::size_t r = 1; r < st.diffs.size(); ++r) cv::min(best, st.diffs[r], best);
  const float median = median_of_mat(best);
  if (residual) *residual = median;
  cv::Mat dev = cv::abs(best - median);
  const float spread = std::max(1.4826f * median_of_mat(dev), 1e-6f);
  cv::Mat z = (best - median) / spread;
  if (z.size() != st.query_size) cv::resize(z, z, st.query_size, 0, 0, cv::INTER_LINEAR);
  return z;
}

cv::Mat registered_evidence(const cv::Mat& query, const std::vector<cv::Mat>& references,
                            const RegisteredEvidenceOptions& options, double* residual) {
  RegistrationJob job(query, references, options);
  // One reference per stripe: the flows are independent, and each is too small to keep two
  // cores busy by itself.
  cv::parallel_for_(cv::Range(0, job.references()), [&](const cv::Range& range) {
    for (int r = range.start; r < range.end; ++r) job.register_reference(r);
  }, static_cast<double>(job.references()));
  return job.evidence(residual);
}

namespace {
constexpr std::uint32_t kBackgroundLayout = 1;
// The spread is stored as twice the median absolute deviation in one byte (MAD of grey
// levels is a multiple of 0.5); spread = 1.4826 * MAD.
constexpr double kMadToSigma = 1.4826;

// Per-pixel median (lower) and twice the median absolute deviation of n grey frames.
void median_and_mad(const std::vector<cv::Mat>& grey, cv::Mat& median, cv::Mat& mad2) {
  const std::size_t n = grey.size();
  median.create(grey[0].size(), CV_8U);
  mad2.create(grey[0].size(), CV_8U);
  cv::parallel_for_(cv::Range(0, median.rows), [&](const cv::Range& rg) {
    std::vector<int> hist(256);
    std::vector<const std::uint8_t*> rows(n);
    for (int y = rg.start; y < rg.end; ++y) {
      for (std::size_t k = 0; k < n; ++k) rows[k] = grey[k].ptr<std::uint8_t>(y);
      std::uint8_t* m = median.ptr<std::uint8_t>(y);
      std::uint8_t* d = mad2.ptr<std::uint8_t>(y);
      for (int x = 0; x < median.cols; ++x) {
        std::fill(hist.begin(), hist.end(), 0);
        for (std::size_t k = 0; k < n; ++k) ++hist[rows[k][x]];
        std::size_t seen = 0;
        int v = 0;
        while ((seen += hist[v]) * 2 < n) ++v;
        m[x] = static_cast<std::uint8_t>(v);
        // The median of |value - v|: grow the deviation until half the frames are within it.
        seen = hist[v];
        int dev = 0;
        while (seen * 2 < n) {
          ++dev;
          if (v - dev >= 0) seen += hist[v - dev];
          if (v + dev <= 255) seen += hist[v + dev];
        }
        d[x] = static_cast<std::uint8_t>(std::min(255, 2 * dev));
      }
    }
  });
}

cv::Mat resized_to_side(const cv::Mat& m, int max_side, int interpolation) {
  const int side = std::max(m.cols, m.rows);
  if (side <= max_side) return m;
  const double f = double(max_side) / side;
  cv::Mat out;
  cv::resize(m, out, cv::Size(std::max(1, int(std::lround(m.cols * f))), std::max(1, int(std::lround(m.rows * f)))), 0, 0,
             interpolation);
  return out;
}
}  // namespace

cv::Mat median_background(const std::vector<cv::Mat>& frames) {
  CHANGEDET_CHECK(!frames.empty(), "median_background: no frames");
  std::vector<cv::Mat> grey;
  for (const cv::Mat& f : frames) {
    grey.push_back(to_grey(f, "median_background: frame"));
    CHANGEDET_CHECK(grey.back().size() == grey.front().size(),
                    "median_background: frames of " << grey.front().cols << "x" << grey.front().rows << " and "
                                                    << grey.back().cols << "x" << grey.back().rows);
  }
  cv::Mat median, mad2;
  median_and_mad(grey, median, mad2);
  return median;
}

cv::Mat background_difference(const cv::Mat& query, const cv::Mat& background, const DifferenceOptions& options) {
  options.check();
  const cv::Mat q = to_grey(query, "background_difference: query");
  cv::Mat b = to_grey(background, "background_difference: background");
  if (b.size() != q.size()) cv::resize(b, b, q.size(), 0, 0, cv::INTER_AREA);
  return smoothed_abs_difference(q, b, options.sigma);
}

bool is_static_viewpoint(const std::vector<cv::Mat>& frames, const cv::Mat& median, double max_mean_difference,
                         double* mean_difference) {
  CHANGEDET_CHECK(!frames.empty(), "is_static_viewpoint: no frames");
  const cv::Mat m = to_grey(median, "is_static_viewpoint: median");
  double sum = 0;
  for (const cv::Mat& f : frames) {
    const cv::Mat g = to_grey(f, "is_static_viewpoint: frame");
    CHANGEDET_CHECK(g.size() == m.size(), "is_static_viewpoint: a frame is " << g.cols << "x" << g.rows
                                                                             << ", the median " << m.cols << "x" << m.rows);
    cv::Mat d;
    cv::absdiff(g, m, d);
    sum += cv::mean(d)[0];
  }
  const double mean = sum / frames.size();
  if (mean_difference) *mean_difference = mean;
  return mean <= max_mean_difference;
}

void BackgroundModelOptions::check() const {
  CHANGEDET_CHECK(frames >= 2 && frames <= 100000, "BackgroundModelOptions.frames must be in [2, 100000], got " << frames);
  CHANGEDET_CHECK(std::isfinite(max_typical_difference) && max_typical_difference >= 0 && max_typical_difference <= 255,
                  "BackgroundModelOptions.max_typical_difference must be in [0, 255] grey levels, got "
                      << max_typical_difference);
  CHANGEDET_CHECK(max_side >= 16 && max_side <= 16384, "BackgroundModelOptions.max_side must be in [16, 16384], got " << max_side);
  CHANGEDET_CHECK(std::isfinite(noise_floor) && noise_floor >= 0.5 && noise_floor <= 255,
                  "BackgroundModelOptions.noise_floor must be in [0.5, 255] grey levels, got " << noise_floor);
  check_evidence_fields("BackgroundModelOptions", sigma, blob_threshold, blob_min_area, weight);
  CHANGEDET_CHECK(std::isfinite(shadow_min_ratio) && std::isfinite(shadow_max_ratio) && shadow_min_ratio > 0 &&
                      shadow_min_ratio <= shadow_max_ratio && shadow_max_ratio <= 1,
                  "BackgroundModelOptions: shadow ratios must satisfy 0 < min <= max <= 1, got " << shadow_min_ratio << ", "
                                                                                              << shadow_max_ratio);
  CHANGEDET_CHECK(std::isfinite(shadow_correlation) && shadow_correlation >= -1 && shadow_correlation <= 1,
                  "BackgroundModelOptions.shadow_correlation must be in [-1, 1], got " << shadow_correlation);
  CHANGEDET_CHECK(std::isfinite(shadow_weight) && shadow_weight >= 0 && shadow_weight <= 1,
                  "BackgroundModelOptions.shadow_weight must be in [0, 1], got " << shadow_weight);
}


std::optional<BackgroundModel> BackgroundModel::Create(const std::vector<cv::Mat>& frames,
                                                       const BackgroundModelOptions& options, double* difference) {
  options.check();
  CHANGEDET_CHECK(frames.size() >= 2, "BackgroundModel: needs at least 2 frames, got " << frames.size());
  std::vector<cv::Mat> grey;
  grey.reserve(frames.size());
  for (const cv::Mat& f : frames) {
    grey.push_back(to_grey(f, "BackgroundModel: frame"));
    CHANGEDET_CHECK(grey.back().size() == grey.front().size(),
                    "BackgroundModel: frames of " << grey.front().cols << "x" << grey.front().rows << " and "
                                                  << grey.back().cols << "x" << grey.back().rows);
  }
  BackgroundModel model;
  model.image_size_ = grey.front().size();
  model.frames_ = static_cast<int>(grey.size());
  cv::Mat median, mad2;
  median_and_mad(grey, median, mad2);
  const double typical = typical_difference(grey, median);
  if (difference) *difference = typical;
  if (typical > options.max_typical_difference) return std::nullopt;
  model.median_ = resized_to_side(median, options.max_side, cv::INTER_AREA);
  cv::Mat mad2_small = resized_to_side(mad2, options.max_side, cv::INTER_AREA);
  mad2_small.convertTo(model.spread_, CV_32F, kMadToSigma / 2.0);
  return model;
}

std::vector<std::uint8_t> BackgroundModel::bytes() const {
  ByteWriter w;
  w.put_u32(kBackgroundLayout);
  w.put_i32(image_size_.width);
  w.put_i32(image_size_.height);
  w.put_i32(frames_);
  w.put_mat(median_);
  cv::Mat mad2;
  spread_.convertTo(mad2, CV_8U, 2.0 / kMadToSigma);
  w.put_mat(mad2);
  return w.take();
}

BackgroundModel BackgroundModel::Read(const std::uint8_t* data, std::size_t size, const std::string& context) {
  ByteReader r(data, size, context);
  r.get_layout(kBackgroundLayout, "background model");
  BackgroundModel m;
  const int w = r.get_i32(), h = r.get_i32();
  m.frames_ = r.get_i32();
  CHANGEDET_IO_CHECK(w >= 1 && h >= 1 && w <= 16384 && h <= 16384,
                     context << ": background image size " << w << "x" << h << " outside 1..16384");
  CHANGEDET_IO_CHECK(m.frames_ >= 2, context << ": background made from " << m.frames_ << " frames (at least 2)");
  m.image_size_ = cv::Size(w, h);
  m.median_ = r.get_mat();
  const cv::Mat mad2 = r.get_mat();
  r.expect_end();
  CHANGEDET_IO_CHECK(m.median_.type() == CV_8U && mad2.type() == CV_8U && !m.median_.empty() &&
                         m.median_.size() == mad2.size(),
                     context << ": background median and spread must be two 8-bit images of one size");
  CHANGEDET_IO_CHECK(m.median_.cols <= w && m.median_.rows <= h,
                     context << ": background stored at " << m.median_.cols << "x" << m.median_.rows
                             << ", larger than its image size " << w << "x" << h);
  mad2.convertTo(m.spread_, CV_32F, kMadToSigma / 2.0);
  return m;
}

bool BackgroundModel::matches(const std::vector<cv::Mat>& frames, double max_typical_difference) const {
  CHANGEDET_CHECK(!frames.empty(), "BackgroundModel::matches: no frames");
  std::vector<cv::Mat> small;
  for (const cv::Mat& f : frames) {
    cv::Mat g = to_grey(f, "BackgroundModel::matches: frame");
    if (g.size() != median_.size()) cv::resize(g, g, median_.size(), 0, 0, cv::INTER_AREA);
    small.push_back(g);
  }
  return typical_difference(small, median_) <= max_typical_difference;
}

double typical_difference(const std::vector<cv::Mat>& frames, const cv::Mat& median) {
  CHANGEDET_CHECK(!frames.empty(), "typical_difference: no frames");
  CHANGEDET_CHECK(median.type() == CV_8U && !median.empty(), "typical_difference: the median must be a grey uint8 image");
  double sum = 0;
  for (const cv::Mat& f : frames) {
    CHANGEDET_CHECK(f.type() == CV_8U && f.size() == median.size(),
                    "typical_difference: frames must be grey uint8 of the median's size " << median.cols << "x"
                                                                                             << median.rows);
    cv::Mat d;
    cv::absdiff(f, median, d);
    int hist[256] = {0};
    for (int y = 0; y < d.rows; ++y) {
      const std::uint8_t* p = d.ptr<std::uint8_t>(y);
      for (int x = 0; x < d.cols; ++x) ++hist[p[x]];
    }
    std::size_t seen = 0;
    int v = 0;
    while ((seen += hist[v]) * 2 < d.total()) ++v;
    sum += v;
  }
  return sum / frames.size();
}

cv::Mat BackgroundModel::evidence(const cv::Mat& query, const BackgroundModelOptions& options) const {
  options.check();
  CHANGEDET_CHECK(!median_.empty(), "BackgroundModel::evidence: an empty model");
  const cv::Mat q8 = to_grey(query, "BackgroundModel::evidence: query");
  cv::Mat q;
  if (q8.size() != median_.size()) cv::resize(q8, q, median_.size(), 0, 0, cv::INTER_AREA);
  else q = q8;
  cv::Mat qf, mf, diff;
  q.convertTo(qf, CV_32F);
  median_.convertTo(mf, CV_32F);
  diff = qf - mf;
  // The median signed difference over the image: a global brightness change (auto exposure,
  // a cloud) moves every pixel alike and is not a change.
  std::vector<int> hist(511, 0);
  for (int y = 0; y < diff.rows; ++y) {
    const float* d = diff.ptr<float>(y);
    for (int x = 0; x < diff.cols; ++x) ++hist[static_cast<int>(d[x]) + 255];
  }
  const std::size_t total = diff.total();
  std::size_t seen = 0;
  int v = 0;
  while ((seen += hist[v]) * 2 < total) ++v;
  const float offset = static_cast<float>(v - 255);
  cv::Mat denom = spread_ + static_cast<float>(options.noise_floor);
  cv::Mat out = cv::abs(diff - offset);
  cv::divide(out, denom, out);
  if (options.shadow_weight < 1) {
    // Local statistics over 7x7 windows: a shadow darkens the background and keeps its texture.
    const cv::Mat qa = qf - offset;
    cv::Mat mq, mm, mqq, mmm, mqm;
    const cv::Size win(7, 7);
    cv::boxFilter(qa, mq, CV_32F, win, cv::Point(-1, -1), true, cv::BORDER_REPLICATE);
    cv::boxFilter(mf, mm, CV_32F, win, cv::Point(-1, -1), true, cv::BORDER_REPLICATE);
    cv::boxFilter(qa.mul(qa), mqq, CV_32F, win, cv::Point(-1, -1), true, cv::BORDER_REPLICATE);
    cv::boxFilter(mf.mul(mf), mmm, CV_32F, win, cv::Point(-1, -1), true, cv::BORDER_REPLICATE);
    cv::boxFilter(qa.mul(mf), mqm, CV_32F, win, cv::Point(-1, -1), true, cv::BORDER_REPLICATE);
    const float lo = static_cast<float>(options.shadow_min_ratio), hi = static_cast<float>(options.shadow_max_ratio);
    const float corr_min = static_cast<float>(options.shadow_correlation), keep = static_cast<float>(options.shadow_weight);
    constexpr float kFlatVariance = 9.0f;  // grey levels^2: no texture to compare
    for (int y = 0; y < out.rows; ++y) {
      float* o = out.ptr<float>(y);
      const float *a = qa.ptr<float>(y), *b = mf.ptr<float>(y);
      const float *aq = mq.ptr<float>(y), *am = mm.ptr<float>(y), *aqq = mqq.ptr<float>(y), *amm = mmm.ptr<float>(y),
                  *aqm = mqm.ptr<float>(y);
      for (int x = 0; x < out.cols; ++x) {
        const float ratio = (a[x] + 1) / (b[x] + 1);
        if (!(ratio >= lo && ratio <= hi)) continue;
        const float vq = std::max(0.0f, aqq[x] - aq[x] * aq[x]), vm = std::max(0.0f, amm[x] - am[x] * am[x]);
        const bool flat = vq < kFlatVariance && vm < kFlatVariance;
        const float corr = (aqm[x] - aq[x] * am[x]) / std::sqrt(vq * vm + 1e-6f);
        if (flat || corr >= corr_min) o[x] *= keep;
      }
    }
  }
  // Sigma in map pixels: scaled to the stored resolution.
  const double stored_sigma = options.sigma * median_.cols / std::max(1, image_size_.width);
  if (stored_sigma > 0) cv::GaussianBlur(out, out, cv::Size(), stored_sigma, stored_sigma, cv::BORDER_REPLICATE);
  if (out.size() != query.size()) cv::resize(out, out, query.size(), 0, 0, cv::INTER_LINEAR);
  return out;
}

std::vector<ChangeBlob> change_blobs(const cv::Mat& evidence, float threshold, int min_area, float extent_threshold) {
  CHANGEDET_CHECK(evidence.type() == CV_32F && !evidence.empty(), "change_blobs: expected a non-empty CV_32F map");
  CHANGEDET_CHECK(std::isfinite(threshold), "change_blobs: threshold must be finite");
  CHANGEDET_CHECK(min_area >= 1, "change_blobs: min_area must be >= 1, got " << min_area);
  if (std::isnan(extent_threshold)) extent_threshold = threshold;
  CHANGEDET_CHECK(std::isfinite(extent_threshold) && extent_threshold <= threshold,
                  "change_blobs: extent_threshold must be finite and at most threshold " << threshold << ", got "
                                                                                          << extent_threshold);
  // A blob is a connected region of evidence >= extent_threshold holding evidence >= threshold.
  cv::Mat mask = evidence >= extent_threshold;
  cv::Mat labels, stats, centroids;
  const int n = cv::connectedComponentsWithStats(mask, labels, stats, centroids, 8, CV_32S);
  std::vector<ChangeBlob> blobs(n > 0 ? n - 1 : 0);
  for (int i = 1; i < n; ++i) {
    ChangeBlob& b = blobs[i - 1];
    b.area = stats.at<int>(i, cv::CC_STAT_AREA);
    const int x = stats.at<int>(i, cv::CC_STAT_LEFT), y = stats.at<int>(i, cv::CC_STAT_TOP);
    b.box = Box(x, y, x + stats.at<int>(i, cv::CC_STAT_WIDTH), y + stats.at<int>(i, cv::CC_STAT_HEIGHT));
    b.peak_value = -std::numeric_limits<float>::infinity();
  }
  for (int y = 0; y < labels.rows; ++y) {
    const int* l = labels.ptr<int>(y);
    const float* e = evidence.ptr<float>(y);
    for (int x = 0; x < labels.cols; ++x) {
      if (l[x] == 0) continue;
      ChangeBlob& b = blobs[l[x] - 1];
      if (e[x] > b.peak_value) {
        b.peak_value = e[x];
        b.peak = cv::Point2f(static_cast<float>(x), static_cast<float>(y));
      }
    }
  }
  blobs.erase(std::remove_if(blobs.begin(), blobs.end(),
                             [&](const ChangeBlob& b) { return b.area < min_area || !(b.peak_value >= threshold); }),
              blobs.end());
  std::sort(blobs.begin(), blobs.end(), [](const ChangeBlob& a, const ChangeBlob& b) { return a.peak_value > b.peak_value; });
  return blobs;
}

std::vector<float> sample(const cv::Mat& map, const std::vector<cv::Point2f>& points) {
  CHANGEDET_CHECK(map.type() == CV_32F && !map.empty(), "imgdiff::sample: expected a non-empty CV_32F map");
  std::vector<float> out;
  out.reserve(points.size());
  const float xmax = static_cast<float>(map.cols - 1), ymax = static_cast<float>(map.rows - 1);
  for (const cv::Point2f& p : points) {
    CHANGEDET_CHECK(std::isfinite(p.x) && std::isfinite(p.y), "imgdiff::sample: point (" << p.x << ", " << p.y << ") is not finite");
    const float x = std::clamp(p.x, 0.0f, xmax), y = std::clamp(p.y, 0.0f, ymax);
    const int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
    const int x1 = std::min(x0 + 1, map.cols - 1), y1 = std::min(y0 + 1, map.rows - 1);
    const float ax = x - x0, ay = y - y0;
    const float v = (1 - ay) * ((1 - ax) * map.at<float>(y0, x0) + ax * map.at<float>(y0, x1)) +
                    ay * ((1 - ax) * map.at<float>(y1, x0) + ax * map.at<float>(y1, x1));
    out.push_back(v);
  }
  return out;
}

}  // namespace changedet::imgdiff
