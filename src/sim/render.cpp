// The software rasterizer: textured planar quads and triangles, near-plane clipping,
// per-pixel perspective-correct texture coordinates from the ray-plane intersection,
// trilinear mip-mapped sampling with a detail layer, a z-buffer, per-pixel object and
// surface ids, a procedural sky; rows are rendered in parallel bands (cv::parallel_for_),
// every pixel's value independent of the band split.
#include <algorithm>
#include <cmath>
#include <limits>

#include <opencv2/core.hpp>

#include "internal.hpp"

namespace changedet::sim::detail {

namespace {

constexpr double kNear = 0.05;
constexpr int kBand = 16;

struct Prepared {
  const Quad* q = nullptr;
  const Texture* tex = nullptr;
  // den = Ad x + Bd y + Cd; un, vn likewise; z = zn / den; u = un / den; v = vn / den
  double Ad, Bd, Cd, Au, Bu, Cu, Av, Bv, Cv, zn;
  std::array<cv::Point2d, 8> poly;
  int npoly = 0;
  int y0 = 0, y1 = -1;  // rows covered (inclusive)
  float shade = 1;      // Lambert shading in full sun
  float shade_ambient = 1, shade_sun = 0;  // shade = shade_ambient + shade_sun (x the visible share of the sun)
  int caster_static = -1, caster_object = -1;  // the solid this face belongs to (skipped by its own shadow test)
  int object = -1;      // object id
  int object_slot = -1; // index into the frame's object list
  int surface = -1;
};

inline cv::Point2d project(const CameraIntrinsics& K, const Eigen::Vector3d& p) {
  return {K.fx * p.x() / p.z() + K.cx, K.fy * p.y() / p.z() + K.cy};
}

/// Horizontal extent [xl, xr] of a convex polygon at row y; false when the row misses it.
inline bool span_at(const Prepared& p, double y, double& xl, double& xr) {
  xl = std::numeric_limits<double>::infinity();
  xr = -xl;
  for (int i = 0; i < p.npoly; ++i) {
    const cv::Point2d& a = p.poly[i];
    const cv::Point2d& b = p.poly[(i + 1) % p.npoly];
    const double ylo = std::min(a.y, b.y), yhi = std::max(a.y, b.y);
    if (y < ylo || y > yhi) continue;
    double x;
    if (yhi - ylo < 1e-12) {
      xl = std::min(xl, std::min(a.x, b.x));
      xr = std::max(xr, std::max(a.x, b.x));
      continue;
    }
    x = a.x + (y - a.y) * (b.x - a.x) / (b.y - a.y);
    xl = std::min(xl, x);
    xr = std::max(xr, x);
  }
  return xl <= xr;
}

/// Gaussian noise table for deterministic per-pixel sensor noise.
const std::vector<float>& gauss_table() {
  static const std::vector<float> t = [] {
    std::vector<float> v(1 << 16);
    Rng rng(0x5EED);
    for (auto& x : v) x = static_cast<float>(rng.normal());
    return v;
  }();
  return t;
}

/// Anisotropic filtering: up to kMaxAniso trilinear probes along the major axis of the
/// pixel's footprint, each at the level of detail of footprint / probes.
constexpr int kMaxAniso = 4;
inline void sample_aniso(const Texture& tex, float s, float t, double lx, double ly, double Sx, double Tx, double Sy,
                         double Ty, float out[4]) {
  const double major = std::max(lx, ly), minor = std::max(std::min(lx, ly), 1e-9);
  int n = 1;
  if (major > 1.0) n = std::min(kMaxAniso, static_cast<int>(std::ceil(major / minor)));
  if (n <= 1) {
    sample_trilinear(tex, s, t, static_cast<float>(major), out);
    return;
  }
  const double as = lx >= ly ? Sx : Sy, at = lx >= ly ? Tx : Ty;
  const float rho = static_cast<float>(major / n);
  out[0] = out[1] = out[2] = out[3] = 0;
  for (int i = 0; i < n; ++i) {
    const double off = (i + 0.5) / n - 0.5;
    float c[4];
    sample_trilinear(tex, static_cast<float>(s + off * as), static_cast<float>(t + off * at), rho, c);
    for (int k = 0; k < 4; ++k) out[k] += c[k];
  }
  const float inv = 1.f / n;
  for (int k = 0; k < 4; ++k) out[k] *= inv;
}

}  // namespace

RenderedFrame render(const RenderInput& in) {
  const World& world = *in.world;
  const CameraIntrinsics& K = in.K;
  const int W = K.width, H = K.height;
  CHANGEDET_CHECK(W > 0 && H > 0, "render: image size must be positive, got " << W << "x" << H);
  const Eigen::Matrix3d Rwc = in.pose.R.transpose();
  const Eigen::Vector3d C = in.pose.t;

  // Object quads and shadow casters in world coordinates.
  std::vector<Quad> object_quads;
  std::vector<int> object_quad_owner;  // slot into in.objects
  std::vector<Caster> object_casters;
  for (std::size_t k = 0; k < in.objects.size(); ++k) {
    const ObjectInstance& oi = in.objects[k];
    const ObjectModel& model = world.models[oi.model];
    const int base = static_cast<int>(object_casters.size());
    for (const Caster& c : model.casters) object_casters.push_back(c.transformed(oi.R, oi.t));
    for (const Quad& mq : model.quads) {
      Quad q = mq;
      q.O = oi.R * mq.O + oi.t;
      q.U = oi.R * mq.U;
      q.V = oi.R * mq.V;
      q.owner = oi.id;
      q.caster = mq.caster >= 0 ? base + mq.caster : -1;
      object_quads.push_back(q);
      object_quad_owner.push_back(static_cast<int>(k));
    }
  }
  // Shadows of this frame: the static casters' scene (built once per sun) and the objects'
  // scene (built here, they move); the light-plane basis in camera coordinates.
  const bool shadows = in.light.shadows && in.light.shadow_weight > 0;
  const ShadowScene* statics = shadows ? in.light.shadows.get() : nullptr;
  std::shared_ptr<ShadowScene> movers;
  const float shadow_weight = static_cast<float>(std::min(1.0, in.light.shadow_weight));
  Eigen::Vector3d e1c, e2c, Lc;  // light-plane basis and sun direction in camera coordinates
  double aC = 0, bC = 0, dC = 0;  // the camera centre's light-plane coordinates and depth
  if (shadows) {
    movers = ShadowScene::Make(world, object_casters, statics->L);
    e1c = Rwc * statics->e1;
    e2c = Rwc * statics->e2;
    Lc = Rwc * statics->L;
    aC = statics->e1.dot(C);
    bC = statics->e2.dot(C);
    dC = statics->L.dot(C);
  }

  const double norm_shade = in.light.ambient + (1 - in.light.ambient) * 0.7;
  std::vector<Prepared> prep;
  prep.reserve(world.quads.size() + object_quads.size());
  auto prepare = [&](const Quad& q, int slot) {
    const Eigen::Vector3d O = Rwc * (q.O - C), U = Rwc * q.U, V = Rwc * q.V;
    const Eigen::Vector3d N = U.cross(V);
    const double facing = N.dot(O);
    if (!q.two_sided && facing <= 0) return;
    if (std::abs(facing) < 1e-12) return;
    // Polygon and near clipping.
    std::array<Eigen::Vector3d, 4> v;
    int nv;
    if (q.triangle) {
      v = {O, O + U, O + V, O};
      nv = 3;
    } else {
      v = {O, O + U, O + U + V, O + V};
      nv = 4;
    }
    std::array<Eigen::Vector3d, 8> clip;
    int nc = 0;
    for (int i = 0; i < nv; ++i) {
      const Eigen::Vector3d& a = v[i];
      const Eigen::Vector3d& b = v[(i + 1) % nv];
      const bool ina = a.z() >= kNear, inb = b.z() >= kNear;
      if (ina) clip[nc++] = a;
      if (ina != inb) {
        const double t = (kNear - a.z()) / (b.z() - a.z());
        clip[nc++] = a + t * (b - a);
      }
    }
    if (nc < 3) return;
    Prepared p;
    double xmin = 1e300, xmax = -1e300, ymin = 1e300, ymax = -1e300;
    for (int i = 0; i < nc; ++i) {
      p.poly[i] = project(K, clip[i]);
      xmin = std::min(xmin, p.poly[i].x);
      xmax = std::max(xmax, p.poly[i].x);
      ymin = std::min(ymin, p.poly[i].y);
      ymax = std::max(ymax, p.poly[i].y);
    }
    p.npoly = nc;
    if (xmax < -0.5 || xmin > W - 0.5 || ymax < -0.5 || ymin > H - 0.5) return;
    p.y0 = std::max(0, static_cast<int>(std::ceil(ymin)));
    p.y1 = std::min(H - 1, static_cast<int>(std::floor(ymax)));
    if (p.y1 < p.y0) return;
    // r(x, y) = ((x - cx) / fx, (y - cy) / fy, 1); dot with a vector w is linear in x, y.
    auto lin = [&](const Eigen::Vector3d& w3, double& A, double& B, double& Cc) {
      A = w3.x() / K.fx;
      B = w3.y() / K.fy;
      Cc = w3.z() - w3.x() * K.cx / K.fx - w3.y() * K.cy / K.fy;
    };
    lin(N, p.Ad, p.Bd, p.Cd);
    lin(V.cross(O), p.Au, p.Bu, p.Cu);
    lin(O.cross(U), p.Av, p.Bv, p.Cv);
    p.zn = O.dot(N);
    p.q = &q;
    p.tex = world.textures[q.texture].get();
    // Lambert shading with the outward normal facing the viewer.
    Eigen::Vector3d n_world = q.U.cross(q.V).normalized();
    if (facing > 0) n_world = -n_world;  // U x V points away from the viewer: outward is the opposite
    else n_world = n_world;
    const double lam = std::max(0.0, n_world.dot(in.light.sun_dir));
    p.shade = static_cast<float>((in.light.ambient + (1 - in.light.ambient) * lam) / norm_shade);
    p.shade_ambient = static_cast<float>(in.light.ambient / norm_shade);
    p.shade_sun = static_cast<float>((1 - in.light.ambient) * lam / norm_shade);
    (slot >= 0 ? p.caster_object : p.caster_static) = q.caster;
    p.object = slot >= 0 ? in.objects[slot].id : -1;
    p.object_slot = slot;
    p.surface = q.surface;
    prep.push_back(p);
  };
  for (const Quad& q : world.quads) prepare(q, -1);
  for (std::size_t i = 0; i < object_quads.size(); ++i) prepare(object_quads[i], object_quad_owner[i]);

  RenderedFrame out;
  out.pose = in.pose;
  cv::Mat color(H, W, CV_32FC3);
  out.depth.create(H, W, CV_32F);
  out.object_ids.create(H, W, CV_32S);
  out.surface_ids.create(H, W, CV_32S);
  const Texture& detail = *world.textures[world.detail_texture];
  const Texture& clouds = *world.textures[world.cloud_texture];
  const int nobj = static_cast<int>(in.objects.size());
  const int nbands = (H + kBand - 1) / kBand;
  // Per band, per object: visible pixel count, visible box; full-projection count and box.
  struct ObjStat {
    long long vis = 0, full = 0;
    int vx0 = INT32_MAX, vy0 = INT32_MAX, vx1 = -1, vy1 = -1;
    int fx0 = INT32_MAX, fy0 = INT32_MAX, fx1 = -1, fy1 = -1;
  };
  std::vector<std::vector<ObjStat>> band_stats(nbands, std::vector<ObjStat>(nobj));
  // Object quads per object slot (for the occluder-free projection).
  std::vector<std::vector<int>> obj_prep(nobj);
  for (int i = 0; i < static_cast<int>(prep.size()); ++i)
    if (prep[i].object_slot >= 0) obj_prep[prep[i].object_slot].push_back(i);

  const float inv_gamma = static_cast<float>(1.0 / in.light.gamma);
  std::vector<float> lut(2048);
  for (int i = 0; i < 2048; ++i) {
    const double v = std::clamp(in.light.gain * (i / 4.0) / 255.0, 0.0, 1.0);
    lut[i] = static_cast<float>(255.0 * std::pow(v, inv_gamma));
  }
  const std::vector<float>& gt = gauss_table();
  const Eigen::Matrix3d Rcw = in.pose.R;

  cv::parallel_for_(cv::Range(0, nbands), [&](const cv::Range& range) {
    std::vector<std::pair<int, int>> spans;
    // Deferred shading: per pixel of the band, the prepared face drawn there and its detail factor.
    std::vector<int> pix_face(static_cast<std::size_t>(W) * kBand);
    std::vector<float> pix_detail(static_cast<std::size_t>(W) * kBand);
    for (int band = range.start; band < range.end; ++band) {
      const int r0 = band * kBand, r1 = std::min(H, r0 + kBand);
      for (int y = r0; y < r1; ++y) {
        float* z = out.depth.ptr<float>(y);
        int* oid = out.object_ids.ptr<int>(y);
        int* sid = out.surface_ids.ptr<int>(y);
        for (int x = 0; x < W; ++x) {
          z[x] = std::numeric_limits<float>::infinity();
          oid[x] = -1;
          sid[x] = -1;
        }
      }
      for (std::size_t pi = 0; pi < prep.size(); ++pi) {
        const Prepared& p = prep[pi];
        if (p.y1 < r0 || p.y0 >= r1) continue;
        const Quad& q = *p.q;
        const Texture& tex = *p.tex;
        const float tw = static_cast<float>(tex.width()), th = static_cast<float>(tex.height());
        const float dw = static_cast<float>(detail.width()), dh = static_cast<float>(detail.height());
        const int ya = std::max(r0, p.y0), yb = std::min(r1 - 1, p.y1);
        for (int y = ya; y <= yb; ++y) {
          double xl, xr;
          if (!span_at(p, y, xl, xr)) continue;
          const int xa = std::max(0, static_cast<int>(std::ceil(xl - 1e-7)));
          const int xb = std::min(W - 1, static_cast<int>(std::floor(xr + 1e-7)));
          if (xb < xa) continue;
          float* zr = out.depth.ptr<float>(y);
          int* oid = out.object_ids.ptr<int>(y);
          int* sid = out.surface_ids.ptr<int>(y);
          cv::Vec3f* cr = color.ptr<cv::Vec3f>(y);
          int* face = pix_face.data() + static_cast<std::size_t>(y - r0) * W;
          float* det = pix_detail.data() + static_cast<std::size_t>(y - r0) * W;
          for (int x = xa; x <= xb; ++x) {
            const double den = p.Ad * x + p.Bd * y + p.Cd;
            if (std::abs(den) < 1e-15) continue;
            const double inv = 1.0 / den;
            const double zz = p.zn * inv;
            if (!(zz > kNear * 0.5) || zz >= zr[x]) continue;
            const double un = p.Au * x + p.Bu * y + p.Cu, vn = p.Av * x + p.Bv * y + p.Cv;
            double u = un * inv, v = vn * inv;
            u = std::clamp(u, 0.0, 1.0);
            v = std::clamp(v, 0.0, 1.0);
            // derivatives of u, v with respect to x and y (quotient rule)
            const double inv2 = inv * inv;
            const double dudx = (p.Au * den - un * p.Ad) * inv2, dudy = (p.Bu * den - un * p.Bd) * inv2;
            const double dvdx = (p.Av * den - vn * p.Ad) * inv2, dvdy = (p.Bv * den - vn * p.Bd) * inv2;
            const float s = static_cast<float>(q.s0 + u * q.su + v * q.sv);
            const float t = static_cast<float>(q.t0 + u * q.tu + v * q.tv);
            // texture-space footprint of the pixel (repeats per pixel along x and y)
            const double Sx = q.su * dudx + q.sv * dvdx, Tx = q.tu * dudx + q.tv * dvdx;
            const double Sy = q.su * dudy + q.sv * dvdy, Ty = q.tu * dudy + q.tv * dvdy;
            const double lx = std::hypot(Sx * tw, Tx * th), ly = std::hypot(Sy * tw, Ty * th);
            float c[4];
            sample_aniso(tex, s, t, lx, ly, Sx, Tx, Sy, Ty, c);
            if (tex.alpha_test && c[3] < 128.f) continue;
            float f = 1.f;
            if (q.du > 0 && q.detail_strength > 0) {
              const double ddx = std::hypot(q.du * dudx * dw, q.dv * dvdx * dh), ddy = std::hypot(q.du * dudy * dw, q.dv * dvdy * dh);
              float d[4];
              sample_trilinear(detail, static_cast<float>(u * q.du), static_cast<float>(v * q.dv), static_cast<float>(std::max(ddx, ddy)), d);
              f = 1.f + q.detail_strength * (d[0] - 128.f) / 100.f;
            }
            zr[x] = static_cast<float>(zz);
            oid[x] = p.object;
            sid[x] = p.surface;
            face[x] = static_cast<int>(pi);
            det[x] = f;
            cr[x] = cv::Vec3f(c[0], c[1], c[2]);
          }
        }
      }
      // Shading (sun, shadows, detail), sky, tone curve, noise.
      for (int y = r0; y < r1; ++y) {
        const float* zr = out.depth.ptr<float>(y);
        cv::Vec3f* cr = color.ptr<cv::Vec3f>(y);
        const int* face = pix_face.data() + static_cast<std::size_t>(y - r0) * W;
        const float* det = pix_detail.data() + static_cast<std::size_t>(y - r0) * W;
        for (int x = 0; x < W; ++x) {
          if (!std::isinf(zr[x])) {
            const Prepared& p = prep[face[x]];
            float shade = p.shade;
            if (shadows && p.shade_sun > 0) {
              // The surface point at the pixel centre (camera ray r times depth z, from the
              // face's plane) in light-plane coordinates.
              const double den = p.Ad * x + p.Bd * y + p.Cd, z = p.zn / den;
              const double rx = (x - K.cx) / K.fx, ry = (y - K.cy) / K.fy;
              const double r1 = e1c.x() * rx + e1c.y() * ry + e1c.z(), r2 = e2c.x() * rx + e2c.y() * ry + e2c.z();
              const double a = aC + z * r1, b = bC + z * r2;
              const int cs = statics->cell_at(a, b), co = movers->cell_at(a, b);
              if (cs >= 0 || co >= 0) {  // some caster projects near this point
                const double d = dC + z * (Lc.x() * rx + Lc.y() * ry + Lc.z());
                // the pixel's footprint in the light plane: derivatives of (a, b) along the image axes
                const double zx = -z * p.Ad / den, zy = -z * p.Bd / den;  // dz/dx, dz/dy
                const double ax = zx * r1 + z * e1c.x() / K.fx, bx = zx * r2 + z * e2c.x() / K.fx;
                const double ay = zy * r1 + z * e1c.y() / K.fy, by = zy * r2 + z * e2c.y() / K.fy;
                const double footprint = std::sqrt(std::max(ax * ax + bx * bx, ay * ay + by * by));
                const Eigen::Vector3d P = C + Rcw * Eigen::Vector3d(z * rx, z * ry, z);
                float vis = 1.f;
                statics->visibility(cs, P, a, b, d, footprint, p.caster_static, vis);
                movers->visibility(co, P, a, b, d, footprint, p.caster_object, vis);
                if (vis < 1.f) shade = p.shade_ambient + p.shade_sun * (1.f - shadow_weight * (1.f - vis));
              }
            }
            const float f = shade * det[x];
            cr[x] = cv::Vec3f(cr[x][0] * f, cr[x][1] * f, cr[x][2] * f);
          } else {
            Eigen::Vector3d d = Rcw * Eigen::Vector3d((x - K.cx) / K.fx, (y - K.cy) / K.fy, 1.0);
            d.normalize();
            const double elev = std::asin(std::clamp(-d.y(), -1.0, 1.0));
            const double az = std::atan2(d.x(), d.z());
            const double e = std::clamp(elev / 1.2, 0.0, 1.0);
            const cv::Vec3f horizon(230, 222, 210), zenith(205, 150, 95);
            cv::Vec3f sky = horizon * static_cast<float>(1 - e) + zenith * static_cast<float>(e);
            float cl[4];
            const double ts = 1.0 - std::clamp(elev / 1.05, 0.0, 1.0);
            sample_trilinear(clouds, static_cast<float>(az / 6.283185307179586 + 0.5), static_cast<float>(ts), 1.0f, cl);
            const float a = std::clamp((cl[0] - 135.f) / 70.f, 0.f, 1.f) * 0.85f;
            const cv::Vec3f cloud(238, 238, 240);
            cr[x] = sky * (1 - a) + cloud * a;
          }
        }
        for (int x = 0; x < W; ++x) {
          cv::Vec3f& c = cr[x];
          for (int k = 0; k < 3; ++k) {
            const int idx = std::clamp(static_cast<int>(c[k] * 4.f), 0, 2047);
            float v = lut[idx];
            if (in.noise_sigma > 0) {
              const std::uint64_t h = mix64(in.noise_key ^ (static_cast<std::uint64_t>(y) * 0x100000001B3ull + static_cast<std::uint64_t>(x) * 3 + k));
              v += static_cast<float>(in.noise_sigma) * gt[h & 0xFFFF];
            }
            c[k] = v;
          }
        }
      }
      // Object statistics for this band.
      std::vector<ObjStat>& st = band_stats[band];
      for (int y = r0; y < r1; ++y) {
        const int* oid = out.object_ids.ptr<int>(y);
        for (int x = 0; x < W; ++x) {
          if (oid[x] < 0) continue;
          // object ids map to slots through a small search (few objects per frame)
          for (int k = 0; k < nobj; ++k)
            if (in.objects[k].id == oid[x]) {
              ObjStat& s = st[k];
              ++s.vis;
              s.vx0 = std::min(s.vx0, x);
              s.vx1 = std::max(s.vx1, x);
              s.vy0 = std::min(s.vy0, y);
              s.vy1 = std::max(s.vy1, y);
              break;
            }
        }
      }
      for (int k = 0; k < nobj; ++k) {
        if (obj_prep[k].empty()) continue;
        ObjStat& s = st[k];
        for (int y = r0; y < r1; ++y) {
          spans.clear();
          for (int pi : obj_prep[k]) {
            const Prepared& p = prep[pi];
            if (y < p.y0 || y > p.y1) continue;
            double xl, xr;
            if (!span_at(p, y, xl, xr)) continue;
            const int xa = std::max(0, static_cast<int>(std::ceil(xl - 1e-7)));
            const int xb = std::min(W - 1, static_cast<int>(std::floor(xr + 1e-7)));
            if (xb >= xa) spans.emplace_back(xa, xb);
          }
          if (spans.empty()) continue;
          std::sort(spans.begin(), spans.end());
          int ca = spans[0].first, cb = spans[0].second;
          auto flush = [&] {
            s.full += cb - ca + 1;
            s.fx0 = std::min(s.fx0, ca);
            s.fx1 = std::max(s.fx1, cb);
            s.fy0 = std::min(s.fy0, y);
            s.fy1 = std::max(s.fy1, y);
          };
          for (std::size_t i = 1; i < spans.size(); ++i) {
            if (spans[i].first <= cb + 1) {
              cb = std::max(cb, spans[i].second);
            } else {
              flush();
              ca = spans[i].first;
              cb = spans[i].second;
            }
          }
          flush();
        }
      }
    }
  });
  color.convertTo(out.image, CV_8UC3);

  // Reduce object statistics.
  for (int k = 0; k < nobj; ++k) {
    ObjStat s;
    for (const auto& b : band_stats) {
      const ObjStat& t = b[k];
      s.vis += t.vis;
      s.full += t.full;
      s.vx0 = std::min(s.vx0, t.vx0);
      s.vy0 = std::min(s.vy0, t.vy0);
      s.vx1 = std::max(s.vx1, t.vx1);
      s.vy1 = std::max(s.vy1, t.vy1);
      s.fx0 = std::min(s.fx0, t.fx0);
      s.fy0 = std::min(s.fy0, t.fy0);
      s.fx1 = std::max(s.fx1, t.fx1);
      s.fy1 = std::max(s.fy1, t.fy1);
    }
    if (s.vis <= 0) continue;
    ObjectView v;
    v.id = in.objects[k].id;
    v.box = Box(s.vx0, s.vy0, s.vx1 + 1, s.vy1 + 1);
    v.full_box = s.full > 0 ? Box(s.fx0, s.fy0, s.fx1 + 1, s.fy1 + 1) : v.box;
    v.pixels = static_cast<int>(s.vis);
    v.occlusion = s.full > 0 ? std::clamp(1.0 - static_cast<double>(s.vis) / static_cast<double>(s.full), 0.0, 1.0) : 0.0;
    v.distance = (in.objects[k].t - C).norm();
    out.objects.push_back(v);
  }
  return out;
}

}  // namespace changedet::sim::detail
