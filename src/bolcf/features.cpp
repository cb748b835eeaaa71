// Local feature extractors: the built-in dense RootSIFT grid and OpenCV dnn networks,
// plus a small reader of ONNX TensorProto files for testing networks against their
// stored reference outputs.
#include <cmath>
#include <cstdint>
#include <fstream>
#include <iterator>
#include <mutex>

#include <opencv2/dnn.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/bolcf.hpp"

namespace changedet {

// ---------------------------------------------------------------------------------------
// Options
// ---------------------------------------------------------------------------------------

void LocalFeatureOptions::check() const {
  CHANGEDET_CHECK(type == "dense_rootsift" || type == "dnn",
                  "LocalFeatureOptions.type: '" << type << "' is not one of dense_rootsift, dnn");
  if (type == "dense_rootsift") {
    CHANGEDET_CHECK(grid_cols >= 1 && grid_cols <= 256, "LocalFeatureOptions.grid_cols: " << grid_cols << " not in 1..256");
    CHANGEDET_CHECK(grid_rows >= 1 && grid_rows <= 256, "LocalFeatureOptions.grid_rows: " << grid_rows << " not in 1..256");
    CHANGEDET_CHECK(image_width == 0 || (image_width >= 16 && image_width <= 8192),
                    "LocalFeatureOptions.image_width: " << image_width << " (0 or 16..8192)");
    CHANGEDET_CHECK(!patch_scales.empty() && patch_scales.size() <= 8,
                    "LocalFeatureOptions.patch_scales: " << patch_scales.size() << " scales (1..8 expected)");
    CHANGEDET_CHECK(descriptor == "rootsift" || descriptor == "patchnorm" || descriptor == "both",
                    "LocalFeatureOptions.descriptor: '" << descriptor << "' is not one of rootsift, patchnorm, both");
    for (double s : patch_scales)
      CHANGEDET_CHECK(std::isfinite(s) && s > 0 && s <= 1,
                      "LocalFeatureOptions.patch_scales: " << s << " is not a fraction of the width in (0, 1]");
  } else {
    CHANGEDET_CHECK(!model.empty(), "LocalFeatureOptions.model: empty (type dnn needs a model file)");
    CHANGEDET_CHECK(input_width >= 1 && input_width <= 8192,
                    "LocalFeatureOptions.input_width: " << input_width << " not in 1..8192");
    CHANGEDET_CHECK(input_height >= 1 && input_height <= 8192,
                    "LocalFeatureOptions.input_height: " << input_height << " not in 1..8192");
    CHANGEDET_CHECK(std::isfinite(scale) && scale != 0, "LocalFeatureOptions.scale: " << scale);
  }
  // A map stores every field as JSON, which has no NaN: a non-finite mean, scale or patch
  // scale of either type would make the map unloadable (fuzz_options finding).
  for (int i = 0; i < 4; ++i)
    CHANGEDET_CHECK(std::isfinite(mean[i]), "LocalFeatureOptions.mean: value " << i << " is " << mean[i]);
  CHANGEDET_CHECK(std::isfinite(scale), "LocalFeatureOptions.scale: " << scale);
  for (double s : patch_scales) CHANGEDET_CHECK(std::isfinite(s), "LocalFeatureOptions.patch_scales: " << s);
}

Json LocalFeatureOptions::to_json() const {
  Json j = Json::object();
  j["type"] = type;
  j["grid_cols"] = grid_cols;
  j["grid_rows"] = grid_rows;
  j["image_width"] = image_width;
  j["patch_scales"] = patch_scales;
  j["descriptor"] = descriptor;
  j["root"] = root;
  j["equalize"] = equalize;
  j["model"] = model;
  j["config"] = config;
  j["framework"] = framework;
  j["layer"] = layer;
  j["input_width"] = input_width;
  j["input_height"] = input_height;
  j["mean"] = std::vector<double>{mean[0], mean[1], mean[2], mean[3]};
  j["scale"] = scale;
  j["swap_rb"] = swap_rb;
  j["l2_normalize"] = l2_normalize;
  return j;
}

LocalFeatureOptions LocalFeatureOptions::from_json(const Json& j) {
  CHANGEDET_CHECK(j.is_object(), "LocalFeatureOptions: JSON object expected");
  LocalFeatureOptions o;
  for (const auto& [key, v] : j.as_object()) {
    if (key == "type") o.type = v.as_string();
    else if (key == "grid_cols") o.grid_cols = static_cast<int>(v.as_int());
    else if (key == "grid_rows") o.grid_rows = static_cast<int>(v.as_int());
    else if (key == "image_width") o.image_width = static_cast<int>(v.as_int());
    else if (key == "patch_scales") {
      o.patch_scales.clear();
      for (const auto& s : v.as_array()) o.patch_scales.push_back(s.as_number());
    } else if (key == "root") o.root = v.as_bool();
    else if (key == "descriptor") o.descriptor = v.as_string();
    else if (key == "equalize") o.equalize = v.as_bool();
    else if (key == "model") o.model = v.as_string();
    else if (key == "config") o.config = v.as_string();
    else if (key == "framework") o.framework = v.as_string();
    else if (key == "layer") o.layer = v.as_string();
    else if (key == "input_width") o.input_width = static_cast<int>(v.as_int());
    else if (key == "input_height") o.input_height = static_cast<int>(v.as_int());
    else if (key == "mean") {
      const auto& a = v.as_array();
      CHANGEDET_CHECK(a.size() >= 1 && a.size() <= 4, "LocalFeatureOptions.mean: 1..4 numbers expected");
      o.mean = cv::Scalar(0, 0, 0, 0);
      for (std::size_t i = 0; i < a.size(); ++i) o.mean[static_cast<int>(i)] = a[i].as_number();
    } else if (key == "scale") o.scale = v.as_number();
    else if (key == "swap_rb") o.swap_rb = v.as_bool();
    else if (key == "l2_normalize") o.l2_normalize = v.as_bool();
    else CHANGEDET_CHECK(false, "LocalFeatureOptions: unknown key '" << key << "'");
  }
  o.check();
  return o;
}

std::unique_ptr<LocalFeatureExtractor> LocalFeatureExtractor::Create(const LocalFeatureOptions& options) {
  options.check();
  if (options.type == "dnn") return std::make_unique<DnnFeatureExtractor>(options);
  return std::make_unique<DenseRootSiftExtractor>(options);
}

namespace {

cv::Mat to_gray(const cv::Mat& image) {
  check_image(image, "LocalFeatureExtractor::extract");
  cv::Mat gray;
  if (image.channels() == 3) cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
  else if (image.channels() == 4) cv::cvtColor(image, gray, cv::COLOR_BGRA2GRAY);
  else gray = image;
  return gray;
}

cv::Mat to_bgr(const cv::Mat& image) {
  check_image(image, "LocalFeatureExtractor::extract");
  cv::Mat bgr;
  if (image.channels() == 1) cv::cvtColor(image, bgr, cv::COLOR_GRAY2BGR);
  else if (image.channels() == 4) cv::cvtColor(image, bgr, cv::COLOR_BGRA2BGR);
  else if (image.channels() == 3) bgr = image;
  else CHANGEDET_CHECK(false, "extract: 1, 3 or 4 channels expected, got " << image.channels());
  return bgr;
}

// Per pixel, what every block needs of its gradient: the magnitude, the lower of the two
// orientation bins it is shared between and the upper one's weight. Computed once per image
// (a pixel lies in ~10 overlapping patches of the grid).
struct GradientBins {
  cv::Mat mag;                  // CV_32F
  cv::Mat bin;                  // CV_8U, 0..7
  cv::Mat upper;                // CV_32F, weight of bin + 1
};

GradientBins gradient_bins(const cv::Mat& mag, const cv::Mat& ori_deg) {
  constexpr int kBins = 8;
  GradientBins g;
  g.mag = mag;
  g.bin.create(mag.size(), CV_8U);
  g.upper.create(mag.size(), CV_32F);
  for (int y = 0; y < mag.rows; ++y) {
    const float* o = ori_deg.ptr<float>(y);
    std::uint8_t* b = g.bin.ptr<std::uint8_t>(y);
    float* u = g.upper.ptr<float>(y);
    for (int x = 0; x < mag.cols; ++x) {
      const float fo = o[x] * (kBins / 360.f);
      int bo = static_cast<int>(std::floor(fo));
      u[x] = fo - bo;
      bo %= kBins;
      if (bo < 0) bo += kBins;
      b[x] = static_cast<std::uint8_t>(bo);
    }
  }
  return g;
}

// One SIFT-like 4x4x8 histogram of the patch of side `patch` centred at (cx, cy), from the
// gradient bins; trilinear binning and a Gaussian window. The window is separable, so it is
// two 1-D tables; spatial bins are tabulated per column and row. The histogram has a border
// of one cell on each side, where the out-of-patch shares of the interpolation fall and are
// dropped, so the inner loop has no bounds checks.
void sift_block(const GradientBins& g, float cx, float cy, float patch, bool root, float* out) {
  constexpr int kCells = 4, kBins = 8, kPadded = kCells + 2;
  float padded[kPadded * kPadded * kBins] = {0};
  const float cell = patch / kCells;
  const float half = patch * 0.5f;
  const float inv_two_sigma2 = 1.f / (2.f * half * half);
  const cv::Mat& mag = g.mag;
  const int x0 = std::max(0, static_cast<int>(std::floor(cx - half)));
  const int x1 = std::min(mag.cols - 1, static_cast<int>(std::ceil(cx + half)));
  const int y0 = std::max(0, static_cast<int>(std::floor(cy - half)));
  const int y1 = std::min(mag.rows - 1, static_cast<int>(std::ceil(cy + half)));
  if (x1 < x0 || y1 < y0) {
    std::fill(out, out + kCells * kCells * kBins, 0.f);
    return;
  }
  // Columns: the padded cell index of the left share, its weight, the window's x factor.
  const int nx = x1 - x0 + 1;
  thread_local std::vector<int> col_cell;
  thread_local std::vector<float> col_right, col_window;
  col_cell.resize(static_cast<std::size_t>(nx));
  col_right.resize(static_cast<std::size_t>(nx));
  col_window.resize(static_cast<std::size_t>(nx));
  int xa = nx, xb = -1;  // the columns inside the patch's bins
  for (int x = x0; x <= x1; ++x) {
    const float fx = (x - (cx - half)) / cell - 0.5f;
    const int k = x - x0;
    if (fx <= -1.f || fx >= kCells) continue;
    xa = std::min(xa, k);
    xb = std::max(xb, k);
    const int bx = static_cast<int>(std::floor(fx));
    col_cell[k] = bx + 1;
    col_right[k] = fx - bx;
    const float dx = x - cx;
    col_window[k] = std::exp(-dx * dx * inv_two_sigma2);
  }
  for (int y = y0; y <= y1; ++y) {
    const float fy = (y - (cy - half)) / cell - 0.5f;
    if (fy <= -1.f || fy >= kCells) continue;
    const int by = static_cast<int>(std::floor(fy));
    const float wy = fy - by;
    const float dy = y - cy;
    const float window_y = std::exp(-dy * dy * inv_two_sigma2);
    const float* m = mag.ptr<float>(y) + x0;
    const std::uint8_t* ob = g.bin.ptr<std::uint8_t>(y) + x0;
    const float* ou = g.upper.ptr<float>(y) + x0;
    float* row0 = padded + (by + 1) * kPadded * kBins;  // the upper cell row's share
    float* row1 = row0 + kPadded * kBins;                // the lower's
    for (int k = xa; k <= xb; ++k) {
      const float w = m[k] * window_y * col_window[k];
      if (w <= 0) continue;
      const int bo = ob[k], bo1 = (bo + 1) & (kBins - 1);
      const float wo = ou[k];
      const float wx = col_right[k];
      const float w00 = w * (1.f - wy) * (1.f - wx), w01 = w * (1.f - wy) * wx;
      const float w10 = w * wy * (1.f - wx), w11 = w * wy * wx;
      float* h00 = row0 + col_cell[k] * kBins;
      float* h10 = row1 + col_cell[k] * kBins;
      h00[bo] += w00 * (1.f - wo);
      h00[bo1] += w00 * wo;
      h00[kBins + bo] += w01 * (1.f - wo);
      h00[kBins + bo1] += w01 * wo;
      h10[bo] += w10 * (1.f - wo);
      h10[bo1] += w10 * wo;
      h10[kBins + bo] += w11 * (1.f - wo);
      h10[kBins + bo1] += w11 * wo;
    }
  }
  float hist[kCells * kCells * kBins];
  for (int yy = 0; yy < kCells; ++yy)
    for (int xx = 0; xx < kCells; ++xx)
      std::copy_n(padded + ((yy + 1) * kPadded + xx + 1) * kBins, kBins, hist + (yy * kCells + xx) * kBins);
  constexpr int n = kCells * kCells * kBins;
  double norm = 0;
  for (int i = 0; i < n; ++i) norm += double(hist[i]) * hist[i];
  if (norm <= 1e-20) {
    std::fill(out, out + n, 0.f);
    return;
  }
  // SIFT: unit length, clip at 0.2, unit length again.
  float inv = static_cast<float>(1.0 / std::sqrt(norm));
  norm = 0;
  for (int i = 0; i < n; ++i) {
    hist[i] = std::min(hist[i] * inv, 0.2f);
    norm += double(hist[i]) * hist[i];
  }
  inv = static_cast<float>(1.0 / std::sqrt(norm));
  for (int i = 0; i < n; ++i) hist[i] *= inv;
  if (root) {  // RootSIFT: L1 normalise, square root (unit L2 length)
    double l1 = 0;
    for (int i = 0; i < n; ++i) l1 += hist[i];
    for (int i = 0; i < n; ++i) out[i] = static_cast<float>(std::sqrt(hist[i] / l1));
  } else {
    std::copy(hist, hist + n, out);
  }
}

// The patch of side `patch` centred at (cx, cy) averaged to 8x8 cells (integral image),
// zero mean, unit length: insensitive to the patch's brightness and contrast.
void patchnorm_block(const cv::Mat& integral, float cx, float cy, float patch, float* out) {
  constexpr int kCells = 8;
  const int w = integral.cols - 1, h = integral.rows - 1;
  const float cell = patch / kCells;
  double mean = 0;
  for (int j = 0; j < kCells; ++j)
    for (int i = 0; i < kCells; ++i) {
      int x0 = static_cast<int>(std::lround(cx - patch / 2 + i * cell));
      int y0 = static_cast<int>(std::lround(cy - patch / 2 + j * cell));
      int x1 = static_cast<int>(std::lround(cx - patch / 2 + (i + 1) * cell));
      int y1 = static_cast<int>(std::lround(cy - patch / 2 + (j + 1) * cell));
      x0 = std::clamp(x0, 0, w - 1), y0 = std::clamp(y0, 0, h - 1);
      x1 = std::clamp(std::max(x1, x0 + 1), 1, w), y1 = std::clamp(std::max(y1, y0 + 1), 1, h);
      const double sum = integral.at<double>(y1, x1) - integral.at<double>(y0, x1) - integral.at<double>(y1, x0) +
                         integral.at<double>(y0, x0);
      const double v = sum / std::max(1, (x1 - x0) * (y1 - y0));
      out[j * kCells + i] = static_cast<float>(v);
      mean += v;
    }
  mean /= kCells * kCells;
  double norm = 0;
  for (int i = 0; i < kCells * kCells; ++i) {
    out[i] = static_cast<float>(out[i] - mean);
    norm += double(out[i]) * out[i];
  }
  const float inv = norm > 1e-12 ? static_cast<float>(1.0 / std::sqrt(norm)) : 0.f;
  for (int i = 0; i < kCells * kCells; ++i) out[i] *= inv;
}

int block_dim(const std::string& descriptor) {
  return descriptor == "rootsift" ? 128 : descriptor == "patchnorm" ? 64 : 192;
}

}  // namespace

int DenseRootSiftExtractor::dimension() const {
  return block_dim(options_.descriptor) * static_cast<int>(options_.patch_scales.size());
}

DenseRootSiftExtractor::DenseRootSiftExtractor(const LocalFeatureOptions& options) : options_(options) {
  options_.check();
  CHANGEDET_CHECK(options_.type == "dense_rootsift",
                  "DenseRootSiftExtractor: options.type is '" << options_.type << "', not dense_rootsift");
}

LocalFeatures DenseRootSiftExtractor::extract(const cv::Mat& image) const {
  const cv::Mat gray8 = to_gray(image);
  cv::Mat gray = gray8;
  double s = 1.0;
  if (options_.image_width > 0 && gray8.cols != options_.image_width) {
    s = double(options_.image_width) / gray8.cols;
    // A strip far taller than wide would be blown up to image_width columns (a 1x2000 image to
    // 320x640000, gigabytes of gradients): refused instead.
    CHANGEDET_CHECK(gray8.rows <= 8.0 * gray8.cols,
                    "LocalFeatureExtractor::extract: image " << gray8.cols << "x" << gray8.rows
                                                             << " is more than 8 times taller than wide (resized to "
                                                             << options_.image_width << " columns it would have "
                                                             << std::lround(gray8.rows * s) << " rows)");
    const int h = std::max(1, static_cast<int>(std::lround(gray8.rows * s)));
    cv::resize(gray8, gray, cv::Size(options_.image_width, h), 0, 0, s < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
  }
  if (options_.equalize) {
    auto clahe = cv::createCLAHE(2.0, cv::Size(8, 8));
    cv::Mat eq;
    clahe->apply(gray, eq);
    gray = eq;
  }
  cv::Mat gf;
  gray.convertTo(gf, CV_32F, 1.0 / 255.0);
  const int cols = options_.grid_cols, rows = options_.grid_rows;
  const int n = cols * rows;
  const int blocks = static_cast<int>(options_.patch_scales.size());
  LocalFeatures out;
  out.image_size = image.size();
  const int bd = block_dim(options_.descriptor);
  const bool sift = options_.descriptor != "patchnorm", pnorm = options_.descriptor != "rootsift";
  out.descriptors.create(n, bd * blocks, CV_32F);
  cv::Mat integral;
  if (pnorm) cv::integral(gf, integral, CV_64F);
  out.positions.resize(n);
  const float sx = float(image.cols) / gf.cols, sy = float(image.rows) / gf.rows;
  for (int b = 0; b < blocks; ++b) {
    const float patch = static_cast<float>(options_.patch_scales[b] * gf.cols);
    // Smooth in proportion to the cell size (as dense SIFT does), then gradients.
    const double sigma = std::max(0.5, patch / 4.0 / 6.0);
    GradientBins bins;
    if (sift) {
      cv::Mat sm, gx, gy, mag, ori;
      cv::GaussianBlur(gf, sm, cv::Size(), sigma, sigma, cv::BORDER_REPLICATE);
      cv::Sobel(sm, gx, CV_32F, 1, 0, 1);
      cv::Sobel(sm, gy, CV_32F, 0, 1, 1);
      cv::cartToPolar(gx, gy, mag, ori, true);
      bins = gradient_bins(mag, ori);
    }
    cv::parallel_for_(cv::Range(0, n), [&](const cv::Range& r) {
      for (int i = r.start; i < r.end; ++i) {
        const int gxi = i % cols, gyi = i / cols;
        const float cx = (gxi + 0.5f) * gf.cols / cols, cy = (gyi + 0.5f) * gf.rows / rows;
        float* d = out.descriptors.ptr<float>(i) + bd * b;
        if (sift) sift_block(bins, cx, cy, patch, options_.root, d);
        if (pnorm) patchnorm_block(integral, cx, cy, patch, d + (sift ? 128 : 0));
      }
    });
  }
  for (int i = 0; i < n; ++i) {
    const int gxi = i % cols, gyi = i / cols;
    out.positions[i] = cv::Point2f((gxi + 0.5f) * gf.cols / cols * sx, (gyi + 0.5f) * gf.rows / rows * sy);
  }
  (void)s;
  return out;
}

// ---------------------------------------------------------------------------------------
// DNN
// ---------------------------------------------------------------------------------------

struct DnnFeatureExtractor::Impl {
  mutable std::mutex mutex;
  mutable cv::dnn::Net net;
  std::string layer;
};

DnnFeatureExtractor::DnnFeatureExtractor(const LocalFeatureOptions& options) : options_(options) {
  options_.check();
  CHANGEDET_CHECK(options_.type == "dnn", "DnnFeatureExtractor: options.type is '" << options_.type << "', not dnn");
  impl_ = std::make_unique<Impl>();
  try {
    impl_->net = cv::dnn::readNet(options_.model, options_.config, options_.framework);
  } catch (const cv::Exception& e) {
    CHANGEDET_IO_CHECK(false, options_.model << ": cannot read the network: " << e.what());
  }
  CHANGEDET_IO_CHECK(!impl_->net.empty(), options_.model << ": the network is empty");
  impl_->layer = options_.layer;
  if (!impl_->layer.empty()) {
    const auto names = impl_->net.getLayerNames();
    CHANGEDET_CHECK(std::find(names.begin(), names.end(), impl_->layer) != names.end(),
                    "LocalFeatureOptions.layer: '" << impl_->layer << "' is not a layer of " << options_.model);
  }
  const cv::Mat blank(options_.input_height, options_.input_width, CV_8UC3, cv::Scalar(128, 128, 128));
  dimension_ = extract(blank).dimension();
}

DnnFeatureExtractor::~DnnFeatureExtractor() = default;

cv::Mat DnnFeatureExtractor::forward_blob(const cv::Mat& blob) const {
  CHANGEDET_CHECK(!blob.empty() && blob.depth() == CV_32F, "forward_blob: non-empty CV_32F blob expected");
  std::lock_guard<std::mutex> lock(impl_->mutex);
  try {
    impl_->net.setInput(blob);
    cv::Mat out = impl_->layer.empty() ? impl_->net.forward() : impl_->net.forward(impl_->layer);
    return out.clone();
  } catch (const cv::Exception& e) {
    CHANGEDET_RUNTIME(false, options_.model << ": forward pass failed: " << e.what());
  }
  return {};
}

LocalFeatures DnnFeatureExtractor::features_from_blob(const cv::Mat& out, cv::Size image_size) const {
  CHANGEDET_CHECK(out.depth() == CV_32F, "features_from_blob: CV_32F blob expected");
  int c = 0, h = 1, w = 1;
  if (out.dims == 4) {
    CHANGEDET_CHECK(out.size[0] == 1, "features_from_blob: batch of " << out.size[0] << ", 1 expected");
    c = out.size[1], h = out.size[2], w = out.size[3];
  } else if (out.dims == 3) {
    c = out.size[0], h = out.size[1], w = out.size[2];
  } else if (out.dims == 2) {
    CHANGEDET_CHECK(out.rows == 1, "features_from_blob: 2-D output with " << out.rows << " rows");
    c = out.cols;
  } else {
    CHANGEDET_CHECK(false, "features_from_blob: output with " << out.dims << " dims");
  }
  const cv::Mat flat(c, h * w, CV_32F, const_cast<void*>(static_cast<const void*>(out.ptr<float>())));
  LocalFeatures f;
  f.image_size = image_size;
  cv::transpose(flat, f.descriptors);  // (h*w) x c
  f.positions.resize(static_cast<std::size_t>(h) * w);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      f.positions[y * w + x] = cv::Point2f((x + 0.5f) * image_size.width / w, (y + 0.5f) * image_size.height / h);
  if (options_.l2_normalize) {
    for (int i = 0; i < f.descriptors.rows; ++i) {
      cv::Mat row = f.descriptors.row(i);
      const double n = cv::norm(row);
      if (n > 1e-12) row *= 1.0 / n;
    }
  }
  CHANGEDET_RUNTIME(cv::checkRange(f.descriptors), options_.model << ": the network produced NaN/Inf");
  return f;
}

LocalFeatures DnnFeatureExtractor::extract(const cv::Mat& image) const {
  const cv::Mat bgr = to_bgr(image);
  const cv::Mat blob = cv::dnn::blobFromImage(bgr, options_.scale, cv::Size(options_.input_width, options_.input_height),
                                              options_.mean, options_.swap_rb, false, CV_32F);
  return features_from_blob(forward_blob(blob), image.size());
}

// ---------------------------------------------------------------------------------------
// ONNX TensorProto reader (protobuf wire format, the few fields a float tensor uses)
// ---------------------------------------------------------------------------------------

namespace {
struct Pb {
  const std::uint8_t* p;
  const std::uint8_t* end;
  const std::string& file;
  std::uint64_t varint() {
    std::uint64_t v = 0;
    for (int shift = 0; shift < 64; shift += 7) {
      CHANGEDET_IO_CHECK(p < end, file << ": truncated protobuf varint");
      const std::uint8_t b = *p++;
      v |= std::uint64_t(b & 0x7f) << shift;
      if (!(b & 0x80)) return v;
    }
    CHANGEDET_IO_CHECK(false, file << ": malformed protobuf varint");
    return 0;
  }
  std::pair<const std::uint8_t*, std::size_t> bytes() {
    const std::uint64_t n = varint();
    CHANGEDET_IO_CHECK(n <= static_cast<std::uint64_t>(end - p), file << ": protobuf field length " << n << " exceeds the file");
    const auto* q = p;
    p += n;
    return {q, static_cast<std::size_t>(n)};
  }
  void skip(int wire) {
    if (wire == 0) varint();
    else if (wire == 1) advance(8);
    else if (wire == 2) bytes();
    else if (wire == 5) advance(4);
    else CHANGEDET_IO_CHECK(false, file << ": unsupported protobuf wire type " << wire);
  }
  void advance(std::size_t n) {
    CHANGEDET_IO_CHECK(n <= static_cast<std::size_t>(end - p), file << ": truncated protobuf field");
    p += n;
  }
};
float le_float(const std::uint8_t* b) {
  std::uint8_t t[4] = {b[0], b[1], b[2], b[3]};
  if (!ByteWriter::host_is_little_endian()) std::reverse(t, t + 4);
  float f;
  std::memcpy(&f, t, 4);
  return f;
}
}  // namespace

cv::Mat read_onnx_tensor(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  CHANGEDET_IO_CHECK(in, path << ": cannot open");
  const std::vector<std::uint8_t> buf((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  Pb pb{buf.data(), buf.data() + buf.size(), path};
  std::vector<std::int64_t> dims;
  std::vector<float> values;
  int data_type = 0;
  bool have_raw = false;
  while (pb.p < pb.end) {
    const std::uint64_t key = pb.varint();
    const int field = static_cast<int>(key >> 3), wire = static_cast<int>(key & 7);
    if (field == 1 && wire == 0) {
      dims.push_back(static_cast<std::int64_t>(pb.varint()));
    } else if (field == 1 && wire == 2) {  // packed dims
      auto [q, n] = pb.bytes();
      Pb sub{q, q + n, path};
      while (sub.p < sub.end) dims.push_back(static_cast<std::int64_t>(sub.varint()));
    } else if (field == 2 && wire == 0) {
      data_type = static_cast<int>(pb.varint());
    } else if (field == 4 && wire == 2) {  // packed float_data
      auto [q, n] = pb.bytes();
      CHANGEDET_IO_CHECK(n % 4 == 0, path << ": float_data of " << n << " bytes");
      for (std::size_t i = 0; i < n; i += 4) values.push_back(le_float(q + i));
    } else if (field == 4 && wire == 5) {
      CHANGEDET_IO_CHECK(pb.end - pb.p >= 4, path << ": truncated float_data");
      values.push_back(le_float(pb.p));
      pb.p += 4;
    } else if (field == 9 && wire == 2) {
      auto [q, n] = pb.bytes();
      CHANGEDET_IO_CHECK(n % 4 == 0, path << ": raw_data of " << n << " bytes is not float32");
      values.clear();
      for (std::size_t i = 0; i < n; i += 4) values.push_back(le_float(q + i));
      have_raw = true;
    } else {
      pb.skip(wire);
    }
  }
  CHANGEDET_IO_CHECK(data_type == 1, path << ": tensor data_type " << data_type << " is not FLOAT (1)");
  std::int64_t count = 1;
  std::vector<int> sizes;
  for (auto d : dims) {
    CHANGEDET_IO_CHECK(d > 0 && d < (1 << 30), path << ": tensor dimension " << d);
    count *= d;
    CHANGEDET_IO_CHECK(count < (std::int64_t(1) << 31), path << ": tensor too large");
    sizes.push_back(static_cast<int>(d));
  }
  CHANGEDET_IO_CHECK(static_cast<std::int64_t>(values.size()) == count,
                     path << ": " << values.size() << " values for a tensor of " << count << " elements"
                          << (have_raw ? " (raw_data)" : ""));
  if (sizes.empty()) sizes = {1, 1};
  if (sizes.size() == 1) sizes.insert(sizes.begin(), 1);
  cv::Mat m(static_cast<int>(sizes.size()), sizes.data(), CV_32F);
  std::memcpy(m.ptr<float>(), values.data(), values.size() * sizeof(float));
  return m;
}

}  // namespace changedet
