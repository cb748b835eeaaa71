// Procedural textures of the simulator: facades (bricks, plaster, panels, windows, shop
// fronts with glyph signs), walls with posters and graffiti, asphalt with markings,
// paving, grass, bark, foliage, cars and clothes; mip-mapping and trilinear sampling.
#include <algorithm>
#include <cmath>
#include <string>

#include <opencv2/imgproc.hpp>

#include "internal.hpp"

namespace changedet::sim::detail {

// ---------------------------------------------------------------------------------------
// Texture storage and sampling

std::shared_ptr<Texture> Texture::Make(const cv::Mat& img, bool wrap, bool alpha_test) {
  CHANGEDET_CHECK(!img.empty() && img.depth() == CV_8U && (img.channels() == 3 || img.channels() == 4),
                  "Texture: expected a non-empty 8-bit BGR or BGRA image");
  auto t = std::make_shared<Texture>();
  t->wrap = wrap;
  t->alpha_test = alpha_test;
  cv::Mat l0;
  if (img.channels() == 3)
    cv::cvtColor(img, l0, cv::COLOR_BGR2BGRA);
  else
    l0 = img.clone();
  t->levels.push_back(l0);
  while (t->levels.back().cols > 1 || t->levels.back().rows > 1) {
    const cv::Mat& p = t->levels.back();
    cv::Mat n;
    cv::resize(p, n, cv::Size(std::max(1, (p.cols + 1) / 2), std::max(1, (p.rows + 1) / 2)), 0, 0, cv::INTER_AREA);
    t->levels.push_back(n);
  }
  return t;
}

std::size_t Texture::bytes() const {
  std::size_t b = 0;
  for (const auto& l : levels) b += l.total() * l.elemSize();
  return b;
}

namespace {

inline int wrap_index(int i, int n) {
  i %= n;
  return i < 0 ? i + n : i;
}

inline void sample_bilinear(const cv::Mat& m, bool wrap, float s, float t, float out[4]) {
  const int w = m.cols, h = m.rows;
  const float x = s * w - 0.5f, y = t * h - 0.5f;
  const float fx = std::floor(x), fy = std::floor(y);
  const float ax = x - fx, ay = y - fy;
  int x0 = static_cast<int>(fx), y0 = static_cast<int>(fy), x1 = x0 + 1, y1 = y0 + 1;
  if (wrap) {
    x0 = wrap_index(x0, w);
    x1 = wrap_index(x1, w);
    y0 = wrap_index(y0, h);
    y1 = wrap_index(y1, h);
  } else {
    x0 = std::clamp(x0, 0, w - 1);
    x1 = std::clamp(x1, 0, w - 1);
    y0 = std::clamp(y0, 0, h - 1);
    y1 = std::clamp(y1, 0, h - 1);
  }
  const std::uint8_t* r0 = m.ptr<std::uint8_t>(y0);
  const std::uint8_t* r1 = m.ptr<std::uint8_t>(y1);
  const std::uint8_t* p00 = r0 + 4 * x0;
  const std::uint8_t* p01 = r0 + 4 * x1;
  const std::uint8_t* p10 = r1 + 4 * x0;
  const std::uint8_t* p11 = r1 + 4 * x1;
  const float w00 = (1 - ax) * (1 - ay), w01 = ax * (1 - ay), w10 = (1 - ax) * ay, w11 = ax * ay;
  for (int c = 0; c < 4; ++c) out[c] = w00 * p00[c] + w01 * p01[c] + w10 * p10[c] + w11 * p11[c];
}

}  // namespace

void sample_trilinear(const Texture& tex, float s, float t, float rho, float out[4]) {
  const int nl = static_cast<int>(tex.levels.size());
  const float lod = rho > 1.f ? std::log2(rho) : 0.f;
  if (lod <= 0.f) {
    sample_bilinear(tex.levels[0], tex.wrap, s, t, out);
    return;
  }
  int l0 = static_cast<int>(lod);
  if (l0 >= nl - 1) {
    sample_bilinear(tex.levels[nl - 1], tex.wrap, s, t, out);
    return;
  }
  const float f = lod - static_cast<float>(l0);
  float a[4], b[4];
  sample_bilinear(tex.levels[l0], tex.wrap, s, t, a);
  sample_bilinear(tex.levels[l0 + 1], tex.wrap, s, t, b);
  for (int c = 0; c < 4; ++c) out[c] = a[c] + f * (b[c] - a[c]);
}

// ---------------------------------------------------------------------------------------
// Generators

namespace {

/// Smooth value noise in [0, 1] with cells of `cell` pixels (bicubic interpolation).
cv::Mat noise(int h, int w, double cell, Rng& rng) {
  const int gh = std::max(2, static_cast<int>(std::ceil(h / cell)) + 2);
  const int gw = std::max(2, static_cast<int>(std::ceil(w / cell)) + 2);
  cv::Mat g(gh, gw, CV_32F);
  for (int y = 0; y < gh; ++y)
    for (int x = 0; x < gw; ++x) g.at<float>(y, x) = static_cast<float>(rng.uniform());
  cv::Mat big;
  cv::resize(g, big, cv::Size(static_cast<int>(std::round(gw * cell)), static_cast<int>(std::round(gh * cell))), 0, 0,
             cv::INTER_CUBIC);
  const int ox = std::min(big.cols - w, static_cast<int>(cell / 2));
  const int oy = std::min(big.rows - h, static_cast<int>(cell / 2));
  return big(cv::Rect(std::max(0, ox), std::max(0, oy), w, h)).clone();
}

/// Fractal noise: octaves from `cell` down to ~2 px, amplitude halving; normalised to mean 0, range ~[-1, 1].
cv::Mat fbm(int h, int w, double cell, Rng& rng, double persistence = 0.55) {
  cv::Mat acc = cv::Mat::zeros(h, w, CV_32F);
  double amp = 1, total = 0;
  for (double c = cell; c >= 1.5; c /= 2) {
    acc += noise(h, w, c, rng) * amp;
    total += amp;
    amp *= persistence;
  }
  acc = acc / total;
  acc -= 0.5;
  return acc * 2.0;
}

/// Per-pixel white noise in [-1, 1].
cv::Mat white(int h, int w, Rng& rng) {
  cv::Mat m(h, w, CV_32F);
  for (int y = 0; y < h; ++y) {
    float* r = m.ptr<float>(y);
    for (int x = 0; x < w; ++x) r[x] = static_cast<float>(rng.uniform() * 2 - 1);
  }
  return m;
}

/// img (CV_8UC3) *= (1 + amount * n), n a CV_32F field.
void modulate(cv::Mat& img, const cv::Mat& n, double amount) {
  for (int y = 0; y < img.rows; ++y) {
    cv::Vec3b* r = img.ptr<cv::Vec3b>(y);
    const float* q = n.ptr<float>(y);
    for (int x = 0; x < img.cols; ++x) {
      const float f = static_cast<float>(1.0 + amount * q[x]);
      for (int c = 0; c < 3; ++c) r[x][c] = cv::saturate_cast<std::uint8_t>(r[x][c] * f);
    }
  }
}

cv::Scalar jitter(Rng& rng, const cv::Scalar& c, double s) { return rng.color(c, s); }

cv::Scalar shade(const cv::Scalar& c, double f) {
  return cv::Scalar(std::clamp(c[0] * f, 0.0, 255.0), std::clamp(c[1] * f, 0.0, 255.0),
                    std::clamp(c[2] * f, 0.0, 255.0), 255);
}

int px(double metres, double ppm) { return std::max(1, static_cast<int>(std::lround(metres * ppm))); }

/// Random "glyph" text: uppercase letters and digits drawn with Hershey strokes.
std::string random_word(Rng& rng, int n) {
  static const char* letters = "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789&";
  std::string s;
  for (int i = 0; i < n; ++i) s += (i > 2 && rng.chance(0.12)) ? ' ' : letters[rng.integer(0, 36)];
  return s;
}

/// Text fitted into a rectangle.
void draw_text(cv::Mat& img, const cv::Rect& r, const std::string& text, const cv::Scalar& color, Rng& rng) {
  if (r.width < 6 || r.height < 4 || text.empty()) return;
  const int font = rng.integer(0, 7) & 7;  // FONT_HERSHEY_* 0..7
  const int thick = std::max(1, r.height / 10);
  int base = 0;
  const cv::Size sz = cv::getTextSize(text, font, 1.0, thick, &base);
  const double scale = std::min(0.85 * r.width / std::max(1, sz.width), 0.7 * r.height / std::max(1, sz.height + base));
  if (scale <= 0.05) return;
  const cv::Size s2 = cv::getTextSize(text, font, scale, thick, &base);
  const cv::Point org(r.x + (r.width - s2.width) / 2, r.y + (r.height + s2.height) / 2);
  cv::putText(img, text, org, font, scale, color, thick, cv::LINE_AA);
}

struct FacadeStyle {
  int material;           // 0 brick, 1 plaster, 2 concrete panels, 3 stone blocks, 4 glass-and-steel
  cv::Scalar base;        // BGR
  double floor_h;         // metres
  double win_w, win_h;    // window size, metres
  double spacing;         // column spacing, metres
  double shop_chance;     // ground-floor shop front
  cv::Scalar frame;       // window frames
  bool shutters;
  bool balconies;
};

const FacadeStyle kStyles[] = {
    {0, {60, 80, 150}, 3.0, 1.2, 1.6, 3.0, 0.7, {230, 230, 230}, false, false},   // red brick
    {1, {170, 205, 225}, 3.2, 1.1, 1.7, 2.8, 0.6, {240, 240, 240}, true, false},  // cream plaster, shutters
    {2, {150, 150, 145}, 3.4, 1.8, 1.5, 3.2, 0.5, {60, 60, 60}, false, false},    // concrete panels
    {3, {140, 160, 175}, 3.3, 1.0, 1.9, 2.6, 0.8, {50, 70, 90}, false, true},     // stone blocks, balconies
    {4, {120, 110, 90}, 3.6, 2.8, 2.6, 3.0, 0.9, {90, 90, 90}, false, false},     // glass and steel
    {0, {70, 110, 140}, 2.9, 1.0, 1.4, 2.4, 0.5, {200, 220, 235}, true, false},   // yellow brick
    {1, {140, 170, 200}, 3.0, 1.2, 1.5, 3.1, 0.7, {60, 90, 120}, false, true},    // peach plaster, balconies
    {1, {200, 190, 180}, 3.1, 1.3, 1.6, 2.9, 0.4, {120, 80, 60}, true, false},    // light blue-grey plaster
    {2, {110, 120, 125}, 3.0, 1.4, 1.2, 2.5, 0.6, {200, 200, 200}, false, true},  // dark concrete
    {3, {100, 130, 160}, 3.5, 1.1, 2.0, 2.7, 0.9, {40, 40, 40}, false, false},    // sandstone
};
constexpr int kNumStyles = sizeof(kStyles) / sizeof(kStyles[0]);

void fill_material(cv::Mat& img, int material, const cv::Scalar& base, double ppm, Rng& rng) {
  const int H = img.rows, W = img.cols;
  img.setTo(base);
  switch (material) {
    case 0: {  // bricks: 0.25 x 0.085 m, staggered, per-brick colour
      const double bw = 0.25 * ppm, bh = 0.085 * ppm;
      const int rows = static_cast<int>(H / bh) + 1;
      const cv::Scalar mortar = shade(base, 1.5) * 0.6 + cv::Scalar(160, 160, 160, 255) * 0.4;
      img.setTo(mortar);
      for (int r = 0; r < rows; ++r) {
        const double off = (r % 2) * bw * 0.5;
        for (double x = -off; x < W; x += bw) {
          const cv::Scalar c = jitter(rng, shade(base, rng.uniform(0.8, 1.15)), 10);
          const cv::Point p0(static_cast<int>(x + 1), static_cast<int>(r * bh + 1));
          const cv::Point p1(static_cast<int>(x + bw - 1), static_cast<int>((r + 1) * bh - 1));
          cv::rectangle(img, p0, p1, c, cv::FILLED);
        }
      }
      modulate(img, white(H, W, rng), 0.06);
      break;
    }
    case 1: {  // plaster: fbm + fine grain
      modulate(img, fbm(H, W, 1.5 * ppm, rng), 0.12);
      modulate(img, white(H, W, rng), 0.05);
      break;
    }
    case 2: {  // concrete panels of varying width per column, random form-tie holes, per-panel stains
      double x = -rng.uniform(0, 0.8 * ppm);
      while (x < W) {
        const double pw = rng.uniform(1.1, 2.2) * ppm;
        double y = -rng.uniform(0, 0.5 * ppm);
        while (y < H) {
          const double ph = rng.uniform(0.8, 1.4) * ppm;
          const cv::Scalar c = jitter(rng, shade(base, rng.uniform(0.85, 1.15)), 8);
          const cv::Rect r(static_cast<int>(x), static_cast<int>(y), static_cast<int>(pw), static_cast<int>(ph));
          cv::rectangle(img, r, c, cv::FILLED);
          cv::rectangle(img, r, shade(base, rng.uniform(0.45, 0.65)), 1);
          const int holes = rng.integer(0, 5);
          for (int k = 0; k < holes; ++k)
            cv::circle(img, cv::Point(static_cast<int>(x + pw * rng.uniform(0.1, 0.9)), static_cast<int>(y + ph * rng.uniform(0.1, 0.9))),
                       std::max(1, static_cast<int>(rng.uniform(0.01, 0.03) * ppm)), shade(base, 0.5), cv::FILLED);
          if (rng.chance(0.3)) {  // a rust or water stain running down from a joint
            const int sx = static_cast<int>(x + pw * rng.uniform(0.1, 0.9));
            cv::line(img, cv::Point(sx, static_cast<int>(y)), cv::Point(sx + rng.integer(-2, 2), static_cast<int>(y + ph * rng.uniform(0.3, 1.0))),
                     shade(c, rng.uniform(0.6, 0.85)), std::max(1, static_cast<int>(0.03 * ppm)), cv::LINE_AA);
          }
          y += ph;
        }
        x += pw;
      }
      modulate(img, fbm(H, W, 2.0 * ppm, rng), 0.14);
      modulate(img, white(H, W, rng), 0.07);
      break;
    }
    case 3: {  // stone blocks 0.6 x 0.3 m, irregular
      const double bh = 0.32 * ppm;
      for (double y = 0; y < H; y += bh) {
        double x = -rng.uniform(0, 0.6 * ppm);
        while (x < W) {
          const double bw = rng.uniform(0.4, 0.9) * ppm;
          const cv::Scalar c = jitter(rng, shade(base, rng.uniform(0.82, 1.12)), 8);
          cv::rectangle(img, cv::Point(static_cast<int>(x + 1), static_cast<int>(y + 1)),
                        cv::Point(static_cast<int>(x + bw - 1), static_cast<int>(y + bh - 1)), c, cv::FILLED);
          x += bw;
        }
      }
      modulate(img, fbm(H, W, 0.5 * ppm, rng), 0.1);
      modulate(img, white(H, W, rng), 0.06);
      break;
    }
    default: {  // glass-and-steel: base is the steel colour, windows fill most of it
      modulate(img, fbm(H, W, 3.0 * ppm, rng), 0.06);
      modulate(img, white(H, W, rng), 0.03);
      break;
    }
  }
}

/// A window: frame, glass with sky reflection and interior, mullions, sill; curtains/blinds sometimes.
void draw_window(cv::Mat& img, const cv::Rect& r, const FacadeStyle& st, Rng& rng, double ppm) {
  const cv::Rect ri = r & cv::Rect(0, 0, img.cols, img.rows);
  if (ri.width < 3 || ri.height < 3) return;
  const int fw = std::max(1, px(0.06, ppm));
  cv::rectangle(img, ri, st.frame, cv::FILLED);
  const cv::Rect g(ri.x + fw, ri.y + fw, std::max(1, ri.width - 2 * fw), std::max(1, ri.height - 2 * fw));
  // glass: vertical gradient of reflected sky, darker interior, diagonal reflection streak
  const cv::Scalar top = jitter(rng, cv::Scalar(120, 100, 80), 20), bottom = jitter(rng, cv::Scalar(60, 50, 45), 15);
  for (int y = g.y; y < g.y + g.height; ++y) {
    const double a = static_cast<double>(y - g.y) / std::max(1, g.height);
    const cv::Scalar c = top * (1 - a) + bottom * a;
    cv::line(img, cv::Point(g.x, y), cv::Point(g.x + g.width - 1, y), c, 1);
  }
  if (rng.chance(0.6)) {
    const int x0 = g.x + rng.integer(0, std::max(0, g.width - 1));
    std::vector<cv::Point> streak{{x0, g.y}, {x0 + g.width / 3, g.y}, {x0 - g.width / 4, g.y + g.height}, {x0 - g.width / 2, g.y + g.height}};
    cv::Mat roi = img(g);
    for (auto& p : streak) p -= cv::Point(g.x, g.y);
    cv::Mat overlay = roi.clone();
    cv::fillConvexPoly(overlay, streak, cv::Scalar(200, 195, 190), cv::LINE_AA);
    cv::addWeighted(overlay, 0.35, roi, 0.65, 0, roi);
  }
  const int kind = rng.integer(0, 5);
  if (kind == 0) {  // curtains
    const cv::Scalar cc = jitter(rng, cv::Scalar(200, 210, 220), 35);
    cv::rectangle(img, cv::Rect(g.x, g.y, g.width / 3, g.height), cc, cv::FILLED);
    cv::rectangle(img, cv::Rect(g.x + g.width - g.width / 3, g.y, g.width / 3, g.height), cc, cv::FILLED);
  } else if (kind == 1) {  // blinds half down
    const int bh = static_cast<int>(g.height * rng.uniform(0.2, 0.7));
    const cv::Scalar bc = jitter(rng, cv::Scalar(190, 200, 205), 20);
    for (int y = g.y; y < g.y + bh; y += 3) cv::line(img, cv::Point(g.x, y), cv::Point(g.x + g.width - 1, y), bc, 2);
  } else if (kind == 2) {  // a plant or object silhouette
    cv::circle(img, cv::Point(g.x + rng.integer(0, g.width), g.y + g.height - g.height / 5), std::max(2, g.width / 5),
               jitter(rng, cv::Scalar(40, 90, 50), 20), cv::FILLED);
  }
  // mullions
  if (g.width > 2 * px(0.5, ppm)) cv::line(img, cv::Point(g.x + g.width / 2, g.y), cv::Point(g.x + g.width / 2, g.y + g.height), st.frame, fw);
  if (rng.chance(0.5)) cv::line(img, cv::Point(g.x, g.y + g.height / 3), cv::Point(g.x + g.width, g.y + g.height / 3), st.frame, fw);
  // sill
  const cv::Rect sill(ri.x - fw, ri.y + ri.height, ri.width + 2 * fw, std::max(1, px(0.08, ppm)));
  cv::rectangle(img, sill & cv::Rect(0, 0, img.cols, img.rows), shade(st.base, 1.25), cv::FILLED);
  if (st.shutters) {
    const int sw = ri.width / 2;
    const cv::Scalar sc = jitter(rng, rng.chance(0.5) ? cv::Scalar(60, 110, 60) : cv::Scalar(110, 80, 50), 15);
    for (int side = 0; side < 2; ++side) {
      const cv::Rect s(side == 0 ? ri.x - sw - fw : ri.x + ri.width + fw, ri.y, sw, ri.height);
      const cv::Rect sc_r = s & cv::Rect(0, 0, img.cols, img.rows);
      if (sc_r.area() <= 0) continue;
      cv::rectangle(img, sc_r, sc, cv::FILLED);
      for (int y = sc_r.y + 2; y < sc_r.y + sc_r.height; y += std::max(2, px(0.06, ppm)))
        cv::line(img, cv::Point(sc_r.x, y), cv::Point(sc_r.x + sc_r.width - 1, y), shade(sc, 0.6), 1);
    }
  }
}

void draw_shop(cv::Mat& img, const cv::Rect& r, const FacadeStyle& st, Rng& rng, double ppm) {
  const cv::Rect rr = r & cv::Rect(0, 0, img.cols, img.rows);
  if (rr.width < 8 || rr.height < 8) return;
  const int sign_h = std::max(3, static_cast<int>(rr.height * 0.22));
  const cv::Scalar sign_bg = jitter(rng, cv::Scalar(rng.uniform(0, 255), rng.uniform(0, 255), rng.uniform(0, 255)), 30);
  const cv::Scalar sign_fg = (sign_bg[0] + sign_bg[1] + sign_bg[2]) / 3 > 120 ? cv::Scalar(20, 20, 20) : cv::Scalar(240, 245, 250);
  const cv::Rect sign(rr.x, rr.y, rr.width, sign_h);
  cv::rectangle(img, sign, sign_bg, cv::FILLED);
  cv::rectangle(img, sign, shade(sign_bg, 0.5), std::max(1, px(0.04, ppm)));
  draw_text(img, cv::Rect(sign.x + sign.width / 10, sign.y, sign.width * 8 / 10, sign.height),
            random_word(rng, rng.integer(4, 10)), sign_fg, rng);
  // display window with mullions, a door
  const cv::Rect win(rr.x, rr.y + sign_h + px(0.1, ppm), rr.width, rr.height - sign_h - px(0.1, ppm));
  if (win.height < 4) return;
  FacadeStyle s2 = st;
  s2.frame = rng.chance(0.5) ? cv::Scalar(40, 40, 40) : st.frame;
  s2.shutters = false;
  const int panes = std::max(1, static_cast<int>(win.width / (1.6 * ppm)));
  const int door = rng.integer(0, panes - 1);
  for (int k = 0; k < panes; ++k) {
    const cv::Rect p(win.x + k * win.width / panes, win.y, win.width / panes, win.height - px(0.4, ppm));
    if (k == door) {
      const cv::Rect d(p.x + p.width / 6, p.y, p.width * 2 / 3, win.height);
      cv::rectangle(img, d & cv::Rect(0, 0, img.cols, img.rows), jitter(rng, cv::Scalar(50, 60, 70), 20), cv::FILLED);
      cv::rectangle(img, cv::Rect(d.x + d.width / 8, d.y + d.height / 10, d.width * 3 / 4, d.height / 2) & cv::Rect(0, 0, img.cols, img.rows),
                    cv::Scalar(90, 80, 70), cv::FILLED);
      cv::circle(img, cv::Point(d.x + d.width * 7 / 8, d.y + d.height / 2), std::max(1, px(0.04, ppm)), cv::Scalar(180, 200, 210), cv::FILLED);
      continue;
    }
    draw_window(img, p, s2, rng, ppm);
    // goods on display: coloured blobs and small text cards
    for (int j = 0; j < 4; ++j) {
      const cv::Point c(p.x + rng.integer(0, std::max(0, p.width - 1)), p.y + p.height / 2 + rng.integer(0, std::max(0, p.height / 2 - 1)));
      cv::rectangle(img, cv::Rect(c.x, c.y, std::max(2, p.width / 6), std::max(2, p.height / 8)) & cv::Rect(0, 0, img.cols, img.rows),
                    jitter(rng, cv::Scalar(rng.uniform(0, 255), rng.uniform(0, 255), rng.uniform(0, 255)), 20), cv::FILLED);
    }
    if (rng.chance(0.5))
      draw_text(img, cv::Rect(p.x + p.width / 5, p.y + p.height / 8, p.width * 3 / 5, p.height / 6), random_word(rng, rng.integer(3, 6)),
                jitter(rng, cv::Scalar(30, 30, 200), 40), rng);
  }
  // base plinth
  cv::rectangle(img, cv::Rect(rr.x, rr.y + rr.height - px(0.4, ppm), rr.width, px(0.4, ppm)) & cv::Rect(0, 0, img.cols, img.rows),
                shade(st.base, 0.6), cv::FILLED);
}

void graffiti(cv::Mat& img, const cv::Rect& area, Rng& rng, double ppm) {
  const cv::Rect a = area & cv::Rect(0, 0, img.cols, img.rows);
  if (a.width < 10 || a.height < 10) return;
  const int strokes = rng.integer(3, 9);
  const cv::Scalar c = jitter(rng, cv::Scalar(rng.uniform(0, 255), rng.uniform(0, 255), rng.uniform(0, 255)), 20);
  for (int k = 0; k < strokes; ++k) {
    std::vector<cv::Point> pts;
    cv::Point p(a.x + rng.integer(0, a.width - 1), a.y + rng.integer(0, a.height - 1));
    for (int j = 0; j < 6; ++j) {
      pts.push_back(p);
      p += cv::Point(rng.integer(-a.width / 6, a.width / 6), rng.integer(-a.height / 4, a.height / 4));
      p.x = std::clamp(p.x, a.x, a.x + a.width - 1);
      p.y = std::clamp(p.y, a.y, a.y + a.height - 1);
    }
    cv::polylines(img, pts, false, c, std::max(1, px(0.05, ppm)), cv::LINE_AA);
  }
  if (rng.chance(0.6)) draw_text(img, a, random_word(rng, rng.integer(3, 6)), shade(c, 0.6), rng);
}

void poster(cv::Mat& img, const cv::Rect& r, Rng& rng) {
  const cv::Rect rr = r & cv::Rect(0, 0, img.cols, img.rows);
  if (rr.width < 6 || rr.height < 6) return;
  const cv::Scalar bg = jitter(rng, cv::Scalar(rng.uniform(60, 255), rng.uniform(60, 255), rng.uniform(60, 255)), 10);
  cv::rectangle(img, rr, bg, cv::FILLED);
  const cv::Scalar fg = jitter(rng, cv::Scalar(rng.uniform(0, 120), rng.uniform(0, 120), rng.uniform(0, 120)), 10);
  cv::circle(img, cv::Point(rr.x + rr.width / 2, rr.y + rr.height / 3), rr.width / 4, fg, cv::FILLED);
  draw_text(img, cv::Rect(rr.x, rr.y + rr.height * 2 / 3, rr.width, rr.height / 5), random_word(rng, rng.integer(3, 7)), fg, rng);
  draw_text(img, cv::Rect(rr.x + rr.width / 8, rr.y + rr.height * 5 / 6, rr.width * 3 / 4, rr.height / 8), random_word(rng, rng.integer(6, 12)),
            shade(fg, 0.7), rng);
}

}  // namespace

cv::Mat TextureFactory::facade(int style, double wm, double hm, double ppm, std::uint64_t key) const {
  Rng rng(hash_combine(seed, key));
  FacadeStyle st = kStyles[((style % kNumStyles) + kNumStyles) % kNumStyles];
  st.base = jitter(rng, st.base, 12);
  const int W = px(wm, ppm), H = px(hm, ppm);
  cv::Mat img(H, W, CV_8UC3);
  fill_material(img, st.material, st.base, ppm, rng);
  const int floors = std::max(1, static_cast<int>(hm / st.floor_h));
  const int cols = std::max(1, static_cast<int>((wm - 0.6) / st.spacing));
  const double col_w = wm / cols;
  const double win_w = std::min(st.win_w * rng.uniform(0.9, 1.1), col_w * 0.8);
  const double top_margin = hm - floors * st.floor_h;
  // Floors above the ground floor.
  for (int f = 1; f < floors; ++f) {
    const double y_floor_bottom = hm - f * st.floor_h;  // metres from the top of the texture
    const double y_top = y_floor_bottom - st.floor_h + (st.floor_h - st.win_h) * 0.55;
    // cornice line
    if (st.material != 4)
      cv::rectangle(img, cv::Rect(0, px(y_floor_bottom - 0.12, ppm), W, std::max(1, px(0.12, ppm))), shade(st.base, rng.uniform(0.75, 1.25)),
                    cv::FILLED);
    for (int c = 0; c < cols; ++c) {
      if (rng.chance(0.04)) continue;  // a walled-up window
      const double cx = (c + 0.5) * col_w;
      const cv::Rect r(px(cx - win_w / 2, ppm), px(y_top, ppm), px(win_w, ppm), px(st.win_h, ppm));
      if (st.balconies && f % 2 == 1 && rng.chance(0.7)) {
        const cv::Rect b(r.x - px(0.3, ppm), r.y + r.height - px(0.9, ppm), r.width + px(0.6, ppm), px(0.9, ppm));
        draw_window(img, r, st, rng, ppm);
        const cv::Scalar rail = jitter(rng, cv::Scalar(40, 40, 40), 10);
        cv::rectangle(img, b & cv::Rect(0, 0, W, H), rail, std::max(1, px(0.05, ppm)));
        for (int x = b.x; x < b.x + b.width; x += std::max(2, px(0.15, ppm)))
          cv::line(img, cv::Point(x, b.y), cv::Point(x, b.y + b.height), rail, 1);
      } else {
        draw_window(img, r, st, rng, ppm);
      }
    }
  }
  if (top_margin > 0.3) {  // parapet / roof edge
    cv::rectangle(img, cv::Rect(0, 0, W, px(std::min(top_margin, 0.8), ppm)), shade(st.base, 0.8), cv::FILLED);
    cv::rectangle(img, cv::Rect(0, px(std::min(top_margin, 0.8), ppm), W, std::max(1, px(0.1, ppm))), shade(st.base, 1.3), cv::FILLED);
  }
  // Ground floor: shops or entrance.
  const double gf_top = hm - st.floor_h;
  if (rng.chance(st.shop_chance)) {
    double x = 0.2;
    while (x < wm - 1.5) {
      const double w = std::min(wm - 0.2 - x, rng.uniform(3.5, 9.0));
      if (w < 2.0) break;
      draw_shop(img, cv::Rect(px(x, ppm), px(gf_top + 0.25, ppm), px(w, ppm), px(st.floor_h - 0.25, ppm)), st, rng, ppm);
      x += w + rng.uniform(0.3, 1.2);
    }
  } else {
    const double dx = rng.uniform(0.5, std::max(0.6, wm - 2.0));
    const cv::Rect door(px(dx, ppm), px(hm - 2.3, ppm), px(1.3, ppm), px(2.3, ppm));
    cv::rectangle(img, door & cv::Rect(0, 0, W, H), jitter(rng, cv::Scalar(40, 60, 90), 25), cv::FILLED);
    cv::rectangle(img, door & cv::Rect(0, 0, W, H), shade(st.base, 0.5), std::max(1, px(0.06, ppm)));
    for (int c = 0; c < cols; ++c) {
      const double cx = (c + 0.5) * col_w;
      if (std::abs(cx - (dx + 0.65)) < win_w) continue;
      draw_window(img, cv::Rect(px(cx - win_w / 2, ppm), px(gf_top + 0.8, ppm), px(win_w, ppm), px(std::min(st.win_h, 1.5), ppm)), st, rng, ppm);
    }
    if (rng.chance(0.5)) graffiti(img, cv::Rect(0, px(hm - 1.8, ppm), W, px(1.5, ppm)), rng, ppm);
  }
  // Drain pipe, stains, an occasional poster or plaque.
  if (rng.chance(0.6)) {
    const int x = rng.chance(0.5) ? px(0.15, ppm) : W - px(0.25, ppm);
    cv::line(img, cv::Point(x, 0), cv::Point(x, H), jitter(rng, cv::Scalar(80, 85, 90), 15), std::max(1, px(0.1, ppm)));
  }
  cv::Mat stains = fbm(H, W, 4.0 * ppm, rng);
  modulate(img, stains, 0.12);
  // unique grime: dark drip streaks from sills and the roof line, light blotches
  const int streaks = static_cast<int>(wm * hm / 6);
  for (int k = 0; k < streaks; ++k) {
    const int x = rng.integer(0, W - 1), y = rng.integer(0, H - 1);
    const int len = px(rng.uniform(0.3, 2.5), ppm);
    cv::Mat roi = img(cv::Rect(x, y, std::min(std::max(1, px(rng.uniform(0.03, 0.12), ppm)), W - x), std::min(len, H - y)));
    roi *= rng.uniform(0.75, 0.92);
  }
  for (int k = 0; k < streaks / 2; ++k) {
    const cv::Point c(rng.integer(0, W - 1), rng.integer(0, H - 1));
    cv::circle(img, c, px(rng.uniform(0.05, 0.25), ppm), shade(st.base, rng.uniform(0.7, 1.3)), cv::FILLED, cv::LINE_AA);
  }
  if (rng.chance(0.3)) poster(img, cv::Rect(px(rng.uniform(0.2, std::max(0.3, wm - 1.2)), ppm), px(hm - 2.0, ppm), px(0.8, ppm), px(1.1, ppm)), rng);
  return img;
}

cv::Mat TextureFactory::side_wall(int style, double ppm, std::uint64_t key) const {
  Rng rng(hash_combine(seed, key * 31 + 7));
  FacadeStyle st = kStyles[((style % kNumStyles) + kNumStyles) % kNumStyles];
  const double wm = 16, hm = 12;
  const int W = px(wm, ppm), H = px(hm, ppm);
  cv::Mat img(H, W, CV_8UC3);
  fill_material(img, st.material == 4 ? 2 : st.material, shade(st.base, 0.92), ppm, rng);
  // a few small windows at irregular places, pipes, posters, grime
  for (int f = 0; f < 4; ++f)
    for (int c = 0; c < 4; ++c)
      if (rng.chance(0.35))
        draw_window(img, cv::Rect(px(1.0 + c * 3.8 + rng.uniform(-0.8, 0.8), ppm), px(0.6 + f * 3.0 + rng.uniform(-0.3, 0.3), ppm), px(rng.uniform(0.6, 1.2), ppm),
                                  px(rng.uniform(0.8, 1.4), ppm)), st, rng, ppm);
  for (int k = 0; k < 2; ++k) {
    const int x = px(rng.uniform(0, wm), ppm);
    cv::line(img, cv::Point(x, 0), cv::Point(x, H), jitter(rng, cv::Scalar(80, 85, 90), 15), std::max(1, px(0.08, ppm)));
  }
  if (rng.chance(0.5)) graffiti(img, cv::Rect(px(rng.uniform(0, wm - 4), ppm), H - px(2.0, ppm), px(4.0, ppm), px(1.8, ppm)), rng, ppm);
  modulate(img, fbm(H, W, 3.0 * ppm, rng), 0.14);
  for (int k = 0; k < 40; ++k) {
    const int x = rng.integer(0, W - 1), y = rng.integer(0, H - 1);
    cv::Mat roi = img(cv::Rect(x, y, std::min(std::max(1, px(rng.uniform(0.05, 0.2), ppm)), W - x), std::min(px(rng.uniform(0.4, 3.0), ppm), H - y)));
    roi *= rng.uniform(0.75, 0.92);
  }
  return img;
}

cv::Mat TextureFactory::wall(double wm, double hm, double ppm, std::uint64_t key) const {
  Rng rng(hash_combine(seed, key * 17 + 3));
  const int W = px(wm, ppm), H = px(hm, ppm);
  cv::Mat img(H, W, CV_8UC3);
  const int mat = rng.chance(0.5) ? 2 : (rng.chance(0.5) ? 0 : 3);
  fill_material(img, mat, jitter(rng, cv::Scalar(140, 145, 150), 25), ppm, rng);
  const int n = rng.integer(0, 3);
  for (int k = 0; k < n; ++k)
    poster(img, cv::Rect(px(rng.uniform(0, std::max(0.1, wm - 1.0)), ppm), px(rng.uniform(0.3, std::max(0.4, hm - 1.3)), ppm), px(0.7, ppm), px(1.0, ppm)), rng);
  for (int k = 0; k < 2; ++k)
    if (rng.chance(0.7)) graffiti(img, cv::Rect(px(rng.uniform(0, std::max(0.1, wm - 3)), ppm), px(0.2, ppm), px(3.0, ppm), px(hm - 0.4, ppm)), rng, ppm);
  modulate(img, fbm(H, W, 2.0 * ppm, rng), 0.1);
  return img;
}

cv::Mat TextureFactory::road(double wm, double lm, double ppm, std::uint64_t key, double lane_half, double parking_half) const {
  Rng rng(hash_combine(seed, key * 13 + 1));
  const int W = px(wm, ppm), H = px(lm, ppm);
  cv::Mat img(H, W, CV_8UC3, cv::Scalar(88, 90, 92));
  // asphalt: large-scale wear + aggregate speckle
  modulate(img, fbm(H, W, 6.0 * ppm, rng), 0.15);
  cv::Mat speck = white(H, W, rng);
  modulate(img, speck, 0.18);
  // tyre tracks: darker bands in each lane
  for (double lx : {-lane_half - 0.8, -lane_half + 0.8, lane_half - 0.8, lane_half + 0.8}) {
    const int x = px(wm / 2 + lx, ppm);
    cv::Mat band = img(cv::Rect(std::clamp(x - px(0.25, ppm), 0, W - 1), 0, std::min(px(0.5, ppm), W - std::clamp(x - px(0.25, ppm), 0, W - 1)), H));
    band *= 0.9;
  }
  // patches and cracks
  for (int k = 0; k < static_cast<int>(lm / 8); ++k) {
    const cv::Rect p(px(rng.uniform(0, wm - 2), ppm), px(rng.uniform(0, lm - 2), ppm), px(rng.uniform(0.6, 2.5), ppm), px(rng.uniform(0.6, 3.0), ppm));
    cv::Mat roi = img(p & cv::Rect(0, 0, W, H));
    roi *= rng.uniform(0.75, 1.15);
  }
  for (int k = 0; k < static_cast<int>(lm / 3); ++k) {
    std::vector<cv::Point> pts;
    cv::Point q(rng.integer(0, W - 1), rng.integer(0, H - 1));
    for (int j = 0; j < 8; ++j) {
      pts.push_back(q);
      q += cv::Point(rng.integer(-px(0.3, ppm), px(0.3, ppm)), rng.integer(-px(0.3, ppm), px(0.3, ppm)));
    }
    cv::polylines(img, pts, false, cv::Scalar(45, 45, 48), 1, cv::LINE_AA);
  }
  const cv::Scalar paint(225, 228, 230);
  const int lw = std::max(1, px(0.12, ppm));
  // centre line: dashes 3 m, gaps 6 m
  for (double y = 0; y < lm; y += 9.0)
    cv::rectangle(img, cv::Rect(px(wm / 2 - 0.06, ppm), px(y, ppm), lw, px(3.0, ppm)) & cv::Rect(0, 0, W, H), paint, cv::FILLED);
  // lane edge lines (solid) between lane and parking strip
  for (double sgn : {-1.0, 1.0}) {
    const int x = px(wm / 2 + sgn * (lane_half + 1.75) - 0.06, ppm);
    cv::rectangle(img, cv::Rect(x, 0, lw, H) & cv::Rect(0, 0, W, H), paint, cv::FILLED);
    // parking bay separators at irregular spacing (some worn away)
    for (double y = rng.uniform(0, 3); y < lm; y += rng.uniform(5.2, 7.5)) {
      if (rng.chance(0.2)) continue;
      const int x0 = px(wm / 2 + sgn * (lane_half + 1.75), ppm), x1 = px(wm / 2 + sgn * parking_half, ppm);
      cv::rectangle(img, cv::Rect(std::min(x0, x1), px(y, ppm), std::abs(x1 - x0), lw) & cv::Rect(0, 0, W, H), paint, cv::FILLED);
    }
  }
  // worn paint
  modulate(img, fbm(H, W, 1.0 * ppm, rng), 0.08);
  // arrows / text occasionally
  if (rng.chance(0.5))
    draw_text(img, cv::Rect(px(wm / 2 + 0.4, ppm), px(rng.uniform(1, lm - 4), ppm), px(2.6, ppm), px(2.5, ppm)), rng.chance(0.5) ? "BUS" : "STOP", paint, rng);
  return img;
}

cv::Mat TextureFactory::sidewalk(double wm, double lm, double ppm, std::uint64_t key) const {
  Rng rng(hash_combine(seed, key * 19 + 5));
  const int W = px(wm, ppm), H = px(lm, ppm);
  const cv::Scalar base = jitter(rng, cv::Scalar(150, 155, 160), 15);
  cv::Mat img(H, W, CV_8UC3, base);
  // irregular paving: rows of random depth, slabs of random width, strong per-slab
  // variation, some cracked or replaced slabs (avoids a periodic pattern that trackers lock onto)
  double y = 0;
  while (y < lm) {
    const double rh = rng.uniform(0.3, 0.7);
    double x = -rng.uniform(0, 0.5);
    while (x < wm) {
      const double sw = rng.uniform(0.3, 0.9);
      const cv::Rect r(px(x, ppm), px(y, ppm), std::max(1, px(sw, ppm) - 1), std::max(1, px(rh, ppm) - 1));
      const bool replaced = rng.chance(0.08);
      const cv::Scalar c = replaced ? jitter(rng, cv::Scalar(110, 115, 120), 10) : jitter(rng, shade(base, rng.uniform(0.8, 1.12)), 8);
      cv::rectangle(img, r & cv::Rect(0, 0, W, H), c, cv::FILLED);
      if (rng.chance(0.12)) {
        const cv::Point p0(r.x + rng.integer(0, std::max(0, r.width - 1)), r.y);
        const cv::Point p1(r.x + rng.integer(0, std::max(0, r.width - 1)), r.y + r.height);
        cv::line(img, p0, (p0 + p1) / 2 + cv::Point(rng.integer(-3, 3), 0), shade(c, 0.5), 1, cv::LINE_AA);
        cv::line(img, (p0 + p1) / 2 + cv::Point(rng.integer(-3, 3), 0), p1, shade(c, 0.5), 1, cv::LINE_AA);
      }
      x += sw;
    }
    y += rh;
  }
  // kerb stones along the road side (x = 0), of random length
  cv::rectangle(img, cv::Rect(0, 0, px(0.25, ppm), H), cv::Scalar(185, 188, 190), cv::FILLED);
  for (double yy = 0; yy < lm; yy += rng.uniform(0.6, 1.4))
    cv::line(img, cv::Point(0, px(yy, ppm)), cv::Point(px(0.25, ppm), px(yy, ppm)), cv::Scalar(110, 110, 110), 1);
  modulate(img, fbm(H, W, 2.0 * ppm, rng), 0.16);
  modulate(img, white(H, W, rng), 0.06);
  // gum, leaves and stains
  for (int k = 0; k < static_cast<int>(lm * wm / 2); ++k)
    cv::circle(img, cv::Point(rng.integer(0, W - 1), rng.integer(0, H - 1)), std::max(1, px(rng.uniform(0.02, 0.08), ppm)),
               rng.chance(0.3) ? jitter(rng, cv::Scalar(40, 90, 130), 20) : shade(base, rng.uniform(0.45, 0.8)), cv::FILLED);
  return img;
}

cv::Mat TextureFactory::ground(double size_m, double ppm, std::uint64_t key) const {
  Rng rng(hash_combine(seed, key * 23 + 9));
  const int W = px(size_m, ppm);
  cv::Mat img(W, W, CV_8UC3, cv::Scalar(60, 110, 90));
  cv::Mat n = fbm(W, W, 8.0 * ppm, rng);
  // grass (green) vs dirt (brown) mixture
  for (int y = 0; y < W; ++y) {
    cv::Vec3b* r = img.ptr<cv::Vec3b>(y);
    const float* q = n.ptr<float>(y);
    for (int x = 0; x < W; ++x) {
      const float a = std::clamp(0.5f + q[x], 0.f, 1.f);
      r[x] = cv::Vec3b(static_cast<std::uint8_t>(50 * a + 70 * (1 - a)), static_cast<std::uint8_t>(120 * a + 95 * (1 - a)),
                       static_cast<std::uint8_t>(80 * a + 120 * (1 - a)));
    }
  }
  modulate(img, white(W, W, rng), 0.2);
  modulate(img, fbm(W, W, 1.0 * ppm, rng), 0.15);
  return img;
}

cv::Mat TextureFactory::bark(std::uint64_t key) const {
  Rng rng(hash_combine(seed, key * 29 + 11));
  cv::Mat img(256, 64, CV_8UC3, cv::Scalar(40, 60, 80));
  cv::Mat n = noise(256, 64, 4, rng);
  cv::Mat stretched;
  cv::resize(noise(32, 64, 2, rng), stretched, cv::Size(64, 256), 0, 0, cv::INTER_CUBIC);
  modulate(img, stretched - 0.5, 0.8);
  modulate(img, n - 0.5, 0.4);
  return img;
}

cv::Mat TextureFactory::foliage(std::uint64_t key) const {
  Rng rng(hash_combine(seed, key * 37 + 13));
  const int S = 256;
  cv::Mat img(S, S, CV_8UC4, cv::Scalar(0, 0, 0, 0));
  // leaf clusters inside an ellipse; holes between clusters
  const cv::Scalar base = jitter(rng, cv::Scalar(40, 100, 55), 15);
  for (int k = 0; k < 900; ++k) {
    const double a = rng.uniform(0, 6.283), r = std::sqrt(rng.uniform()) * 0.46;
    const cv::Point c(static_cast<int>(S / 2 + r * S * std::cos(a)), static_cast<int>(S / 2 + r * S * std::sin(a) * 0.95));
    cv::Scalar col = shade(base, rng.uniform(0.55, 1.4));
    col[3] = 255;
    cv::circle(img, c, rng.integer(3, 9), col, cv::FILLED, cv::LINE_8);
  }
  return img;
}

cv::Mat TextureFactory::metal(std::uint64_t key) const {
  Rng rng(hash_combine(seed, key * 41 + 17));
  cv::Mat img(128, 16, CV_8UC3, jitter(rng, cv::Scalar(90, 95, 100), 20));
  modulate(img, noise(128, 16, 8, rng) - 0.5, 0.3);
  for (int y = 10; y < 128; y += rng.integer(10, 30)) cv::line(img, cv::Point(0, y), cv::Point(15, y), cv::Scalar(60, 60, 60), 1);
  return img;
}

cv::Mat TextureFactory::sign(std::uint64_t key) const {
  Rng rng(hash_combine(seed, key * 43 + 19));
  cv::Mat img(96, 128, CV_8UC3, cv::Scalar(200, 200, 200));
  const int kind = rng.integer(0, 3);
  if (kind == 0) {  // blue info sign
    img.setTo(cv::Scalar(160, 80, 20));
    cv::rectangle(img, cv::Rect(3, 3, 122, 90), cv::Scalar(240, 240, 240), 2);
    draw_text(img, cv::Rect(8, 10, 112, 36), random_word(rng, 5), cv::Scalar(250, 250, 250), rng);
    draw_text(img, cv::Rect(8, 50, 112, 36), random_word(rng, 7), cv::Scalar(250, 250, 250), rng);
  } else if (kind == 1) {  // red ring prohibitory
    img.setTo(cv::Scalar(235, 235, 235));
    cv::circle(img, cv::Point(64, 48), 42, cv::Scalar(30, 30, 200), 10, cv::LINE_AA);
    draw_text(img, cv::Rect(34, 28, 60, 40), std::to_string(rng.integer(2, 7) * 10), cv::Scalar(20, 20, 20), rng);
  } else if (kind == 2) {  // yellow warning
    img.setTo(cv::Scalar(40, 200, 240));
    std::vector<cv::Point> tri{{64, 8}, {120, 88}, {8, 88}};
    cv::polylines(img, tri, true, cv::Scalar(20, 20, 20), 6, cv::LINE_AA);
    cv::line(img, cv::Point(64, 35), cv::Point(64, 65), cv::Scalar(20, 20, 20), 6);
  } else {  // green street name
    img.setTo(cv::Scalar(60, 120, 20));
    draw_text(img, cv::Rect(6, 20, 116, 56), random_word(rng, rng.integer(5, 9)), cv::Scalar(250, 250, 250), rng);
  }
  return img;
}

cv::Mat TextureFactory::detail(std::uint64_t key) const {
  Rng rng(hash_combine(seed, key * 47 + 23));
  const int S = 256;
  cv::Mat n = fbm(S, S, 32, rng, 0.8);  // wraps badly at the seams; blend with a shifted copy
  cv::Mat shifted;
  cv::Mat tmp = n.clone();
  // make it tileable: cross-fade with a half-shifted copy near the borders
  cv::Mat a = n(cv::Rect(0, 0, S / 2, S)), b = n(cv::Rect(S / 2, 0, S / 2, S));
  cv::hconcat(b, a, shifted);
  cv::Mat sv;
  cv::Mat c = shifted(cv::Rect(0, 0, S, S / 2)), d = shifted(cv::Rect(0, S / 2, S, S / 2));
  cv::vconcat(d, c, sv);
  cv::Mat out(S, S, CV_32F);
  for (int y = 0; y < S; ++y)
    for (int x = 0; x < S; ++x) {
      const float wx = std::abs(static_cast<float>(x) / S - 0.5f) * 2, wy = std::abs(static_cast<float>(y) / S - 0.5f) * 2;
      const float w = std::max(wx, wy);  // near the border take the shifted copy (continuous there)
      out.at<float>(y, x) = (1 - w) * tmp.at<float>(y, x) + w * sv.at<float>(y, x);
    }
  cv::Mat img;
  out.convertTo(img, CV_8U, 100, 128);
  cv::Mat bgr;
  cv::cvtColor(img, bgr, cv::COLOR_GRAY2BGR);
  return bgr;
}

cv::Mat TextureFactory::clouds(std::uint64_t key) const {
  Rng rng(hash_combine(seed, key * 53 + 29));
  const int W = 1024, H = 192;
  cv::Mat n = fbm(H, W, 96, rng, 0.6);
  cv::Mat img;
  n.convertTo(img, CV_8U, 127, 128);
  cv::Mat bgr;
  cv::cvtColor(img, bgr, cv::COLOR_GRAY2BGR);
  // seam: blend the last columns into the first
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < 64; ++x) {
      const float w = x / 64.f;
      cv::Vec3b& dst = bgr.at<cv::Vec3b>(y, W - 64 + x);
      const cv::Vec3b& src = bgr.at<cv::Vec3b>(y, x);
      for (int c = 0; c < 3; ++c) dst[c] = static_cast<std::uint8_t>((1 - w) * dst[c] + w * src[c]);
    }
  return bgr;
}

std::vector<cv::Mat> TextureFactory::car(int style) const {
  Rng rng(hash_combine(seed, 1000003ull + static_cast<std::uint64_t>(style)));
  static const cv::Scalar paints[] = {{200, 200, 200}, {30, 30, 30}, {40, 40, 170}, {150, 90, 30}, {230, 230, 230},
                                      {120, 120, 120}, {50, 110, 50}, {30, 160, 200}, {90, 60, 40}, {170, 170, 150},
                                      {60, 40, 120}, {20, 60, 110}};
  const cv::Scalar paint = jitter(rng, paints[style % 12], 10);
  const double ppm = 60;
  auto body = [&](double wm, double hm) {
    cv::Mat m(px(hm, ppm), px(wm, ppm), CV_8UC3, paint);
    modulate(m, noise(m.rows, m.cols, 8, rng) - 0.5, 0.12);
    return m;
  };
  std::vector<cv::Mat> t;
  // 0 body side (4.2 x 0.7 m): wheel arches, door seams, handles, a stripe
  cv::Mat side = body(4.2, 0.7);
  cv::line(side, cv::Point(px(1.6, ppm), 0), cv::Point(px(1.6, ppm), side.rows), shade(paint, 0.5), 1);
  cv::line(side, cv::Point(px(2.7, ppm), 0), cv::Point(px(2.7, ppm), side.rows), shade(paint, 0.5), 1);
  cv::rectangle(side, cv::Rect(px(1.8, ppm), px(0.12, ppm), px(0.18, ppm), px(0.04, ppm)), shade(paint, 0.6), cv::FILLED);
  cv::rectangle(side, cv::Rect(px(2.9, ppm), px(0.12, ppm), px(0.18, ppm), px(0.04, ppm)), shade(paint, 0.6), cv::FILLED);
  for (double wx : {0.85, 3.35}) cv::ellipse(side, cv::Point(px(wx, ppm), side.rows), cv::Size(px(0.42, ppm), px(0.42, ppm)), 0, 180, 360, cv::Scalar(25, 25, 25), cv::FILLED);
  if (rng.chance(0.3)) cv::line(side, cv::Point(0, px(0.3, ppm)), cv::Point(side.cols, px(0.3, ppm)), shade(paint, 1.5), 2);
  cv::rectangle(side, cv::Rect(0, side.rows - px(0.08, ppm), side.cols, px(0.08, ppm)), cv::Scalar(40, 40, 40), cv::FILLED);
  t.push_back(side);
  // 1 front (1.75 x 0.7): grille, headlights, plate
  cv::Mat front = body(1.75, 0.7);
  cv::rectangle(front, cv::Rect(px(0.5, ppm), px(0.3, ppm), px(0.75, ppm), px(0.2, ppm)), cv::Scalar(30, 30, 30), cv::FILLED);
  for (double x : {0.1, 1.35}) cv::rectangle(front, cv::Rect(px(x, ppm), px(0.1, ppm), px(0.3, ppm), px(0.15, ppm)), cv::Scalar(230, 235, 240), cv::FILLED);
  cv::rectangle(front, cv::Rect(px(0.6, ppm), px(0.52, ppm), px(0.52, ppm), px(0.11, ppm)), cv::Scalar(240, 240, 240), cv::FILLED);
  draw_text(front, cv::Rect(px(0.6, ppm), px(0.52, ppm), px(0.52, ppm), px(0.11, ppm)), random_word(rng, 6), cv::Scalar(20, 20, 20), rng);
  t.push_back(front);
  // 2 back: tail lights, plate
  cv::Mat back = body(1.75, 0.7);
  for (double x : {0.05, 1.35}) cv::rectangle(back, cv::Rect(px(x, ppm), px(0.1, ppm), px(0.35, ppm), px(0.18, ppm)), cv::Scalar(30, 30, 200), cv::FILLED);
  cv::rectangle(back, cv::Rect(px(0.6, ppm), px(0.35, ppm), px(0.52, ppm), px(0.11, ppm)), cv::Scalar(240, 240, 240), cv::FILLED);
  draw_text(back, cv::Rect(px(0.6, ppm), px(0.35, ppm), px(0.52, ppm), px(0.11, ppm)), random_word(rng, 6), cv::Scalar(20, 20, 20), rng);
  t.push_back(back);
  // 3 cabin side (2.4 x 0.5): two windows with pillar
  cv::Mat cab = body(2.4, 0.5);
  for (int k = 0; k < 2; ++k) {
    const cv::Rect w(px(0.15 + k * 1.1, ppm), px(0.06, ppm), px(1.0, ppm), px(0.4, ppm));
    cv::rectangle(cab, w, cv::Scalar(70, 55, 45), cv::FILLED);
    cv::line(cab, cv::Point(w.x + w.width / 3, w.y), cv::Point(w.x, w.y + w.height), cv::Scalar(140, 130, 120), 2, cv::LINE_AA);
  }
  t.push_back(cab);
  // 4 windscreen, 5 rear window (1.55 x 0.5)
  for (int k = 0; k < 2; ++k) {
    cv::Mat g = body(1.55, 0.5);
    cv::rectangle(g, cv::Rect(px(0.08, ppm), px(0.05, ppm), px(1.39, ppm), px(0.42, ppm)), cv::Scalar(80, 65, 55), cv::FILLED);
    cv::line(g, cv::Point(px(0.3, ppm), px(0.05, ppm)), cv::Point(px(0.6, ppm), px(0.47, ppm)), cv::Scalar(150, 140, 130), 3, cv::LINE_AA);
    t.push_back(g);
  }
  // 6 roof / bonnet
  t.push_back(body(1.0, 1.0));
  // 7 tyre
  cv::Mat tyre(32, 32, CV_8UC3, cv::Scalar(25, 25, 25));
  cv::circle(tyre, cv::Point(16, 16), 8, cv::Scalar(150, 150, 150), cv::FILLED);
  t.push_back(tyre);
  return t;
}

std::vector<cv::Mat> TextureFactory::pedestrian(int style) const {
  Rng rng(hash_combine(seed, 2000003ull + static_cast<std::uint64_t>(style)));
  const cv::Scalar trousers = jitter(rng, rng.chance(0.5) ? cv::Scalar(90, 50, 30) : cv::Scalar(40, 40, 40), 25);
  const cv::Scalar shirt = jitter(rng, cv::Scalar(rng.uniform(0, 255), rng.uniform(0, 255), rng.uniform(0, 255)), 10);
  const cv::Scalar skin = jitter(rng, cv::Scalar(120, 150, 200), 35);
  std::vector<cv::Mat> t;
  cv::Mat legs(64, 32, CV_8UC3, trousers);
  cv::line(legs, cv::Point(16, 6), cv::Point(16, 64), shade(trousers, 0.5), 2);
  cv::rectangle(legs, cv::Rect(0, 58, 32, 6), cv::Scalar(20, 20, 20), cv::FILLED);  // shoes
  modulate(legs, noise(64, 32, 4, rng) - 0.5, 0.25);
  t.push_back(legs);
  cv::Mat torso(48, 36, CV_8UC3, shirt);
  if (rng.chance(0.5)) for (int y = 4; y < 48; y += 6) cv::line(torso, cv::Point(0, y), cv::Point(35, y), shade(shirt, 0.6), 2);
  if (rng.chance(0.5)) draw_text(torso, cv::Rect(6, 12, 24, 14), random_word(rng, 3), shade(shirt, 0.3), rng);
  cv::rectangle(torso, cv::Rect(0, 0, 5, 40), skin, cv::FILLED);
  cv::rectangle(torso, cv::Rect(31, 0, 5, 40), skin, cv::FILLED);
  modulate(torso, noise(48, 36, 4, rng) - 0.5, 0.2);
  t.push_back(torso);
  cv::Mat head(24, 20, CV_8UC3, skin);
  cv::rectangle(head, cv::Rect(0, 0, 20, 8), jitter(rng, cv::Scalar(30, 40, 60), 20), cv::FILLED);  // hair
  cv::circle(head, cv::Point(6, 12), 1, cv::Scalar(20, 20, 20), cv::FILLED);
  cv::circle(head, cv::Point(14, 12), 1, cv::Scalar(20, 20, 20), cv::FILLED);
  t.push_back(head);
  return t;
}

}  // namespace changedet::sim::detail
