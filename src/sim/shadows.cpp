// Sun shadows: every caster (building box, pole, trunk, wall, sign, kerb, foliage quad,
// car and pedestrian boxes) is a zonotope, so its projection along the sun onto the light
// plane is a centrally symmetric polygon = the intersection of <= 3 slabs. Casters are
// binned by the light-plane cells their projections overlap (a static scene per sun
// direction, built once; the objects' scene per frame). A receiving point looks up its cell
// and tests the few casters there: the exact line test towards the sun decides whether the
// caster lies sunward of the point and how far (for the penumbra), the slabs give the share
// of the filter footprint the projection covers (anti-aliased, soft edges). Foliage lets the
// sun through where its texture's alpha is low.
#include <algorithm>
#include <cmath>
#include <limits>

#include "internal.hpp"

namespace changedet::sim::detail {

namespace {
constexpr double kEps = 1e-3;      // metres along the sun ray: a caster must lie beyond this
constexpr double kCell = 1.0;      // light-plane cell size, metres
constexpr std::size_t kMaxCells = 1u << 22;

/// Generators (edge vectors) and centre of a caster as a zonotope.
int generators(const Caster& c, Eigen::Vector3d g[3], Eigen::Vector3d& centre) {
  if (c.box) {
    for (int i = 0; i < 3; ++i) g[i] = 2.0 * c.axis[i];
    centre = c.centre;
    return 3;
  }
  g[0] = c.axis[0];
  g[1] = c.axis[1];
  centre = c.centre + 0.5 * (c.axis[0] + c.axis[1]);
  return 2;
}

/// Share of the interval [x - w/2, x + w/2] inside [-H, H].
inline float cover1d(float x, float H, float w) {
  const float lo = std::max(-H, x - 0.5f * w), hi = std::min(H, x + 0.5f * w);
  return hi > lo ? (hi - lo) / w : 0.f;
}
}  // namespace

Caster Caster::Box(double x0, double x1, double y_top, double y_bottom, double z0, double z1) {
  Caster c;
  c.box = true;
  c.centre = Eigen::Vector3d((x0 + x1) / 2, (y_top + y_bottom) / 2, (z0 + z1) / 2);
  c.axis[0] = Eigen::Vector3d((x1 - x0) / 2, 0, 0);
  c.axis[1] = Eigen::Vector3d(0, (y_bottom - y_top) / 2, 0);
  c.axis[2] = Eigen::Vector3d(0, 0, (z1 - z0) / 2);
  return c;
}

Caster Caster::FromQuad(const Quad& q, bool alpha_tested) {
  Caster c;
  c.box = false;
  c.centre = q.O;
  c.axis[0] = q.U;
  c.axis[1] = q.V;
  c.alpha_texture = alpha_tested ? q.texture : -1;
  c.s0 = q.s0;
  c.su = q.su;
  c.sv = q.sv;
  c.t0 = q.t0;
  c.tu = q.tu;
  c.tv = q.tv;
  return c;
}

Caster Caster::transformed(const Eigen::Matrix3d& R, const Eigen::Vector3d& t) const {
  Caster c = *this;
  c.centre = R * centre + t;
  for (auto& a : c.axis) a = R * a;
  return c;
}

void ShadowScene::basis(const Eigen::Vector3d& L, Eigen::Vector3d& e1, Eigen::Vector3d& e2) {
  // e1: horizontal, perpendicular to the sun's azimuth (any horizontal axis at the zenith)
  Eigen::Vector3d h(L.x(), 0, L.z());
  if (h.norm() < 1e-9) h = Eigen::Vector3d(0, 0, 1);
  h.normalize();
  e1 = Eigen::Vector3d(h.z(), 0, -h.x());
  e2 = L.cross(e1).normalized();
}

void ShadowGrid::build(const std::vector<ShadowPrim>& prims, double margin, double cell_size) {
  cell = cell_size;
  nx = ny = 0;
  start.assign(1, 0);
  items.clear();
  if (prims.empty()) return;
  // bounding box of every widened projection, and of all of them
  double amin = 1e300, amax = -1e300, bmin = 1e300, bmax = -1e300;
  std::vector<std::array<double, 4>> bounds(prims.size());
  for (std::size_t i = 0; i < prims.size(); ++i) {
    const ShadowPrim& p = prims[i];
    const double ea = p.ex + margin, eb = p.ey + margin;
    bounds[i] = {p.cx - ea, p.cx + ea, p.cy - eb, p.cy + eb};
    amin = std::min(amin, bounds[i][0]);
    amax = std::max(amax, bounds[i][1]);
    bmin = std::min(bmin, bounds[i][2]);
    bmax = std::max(bmax, bounds[i][3]);
  }
  // coarser cells when the region is huge (keeps the table bounded)
  while ((amax - amin) / cell * (bmax - bmin) / cell > static_cast<double>(kMaxCells)) cell *= 2;
  a0 = amin - cell;
  b0 = bmin - cell;
  nx = static_cast<int>(std::ceil((amax - a0) / cell)) + 1;
  ny = static_cast<int>(std::ceil((bmax - b0) / cell)) + 1;
  std::vector<int> count(static_cast<std::size_t>(nx) * ny + 1, 0);
  auto for_cells = [&](std::size_t i, auto&& fn) {
    const ShadowPrim& p = prims[i];
    const int ia0 = std::max(0, static_cast<int>(std::floor((bounds[i][0] - a0) / cell)));
    const int ia1 = std::min(nx - 1, static_cast<int>(std::floor((bounds[i][1] - a0) / cell)));
    const int ib0 = std::max(0, static_cast<int>(std::floor((bounds[i][2] - b0) / cell)));
    const int ib1 = std::min(ny - 1, static_cast<int>(std::floor((bounds[i][3] - b0) / cell)));
    for (int ib = ib0; ib <= ib1; ++ib)
      for (int ia = ia0; ia <= ia1; ++ia) {
        // conservative overlap of the cell with the widened projection (separating axes =
        // the slab normals)
        const double ca = a0 + (ia + 0.5) * cell - p.cx, cb = b0 + (ib + 0.5) * cell - p.cy;
        bool overlap = true;
        for (int j = 0; j < p.m && overlap; ++j) {
          const double x = p.nx[j] * ca + p.ny[j] * cb;
          const double reach = p.H[j] + margin + 0.5 * cell * (std::abs(p.nx[j]) + std::abs(p.ny[j]));
          overlap = std::abs(x) <= reach;
        }
        if (overlap) fn(static_cast<std::size_t>(ib) * nx + ia);
      }
  };
  for (std::size_t i = 0; i < prims.size(); ++i) for_cells(i, [&](std::size_t c) { ++count[c + 1]; });
  for (std::size_t c = 1; c < count.size(); ++c) count[c] += count[c - 1];
  start = count;
  items.assign(static_cast<std::size_t>(start.back()), 0);
  std::vector<int> fill(start.begin(), start.end() - 1);
  for (std::size_t i = 0; i < prims.size(); ++i) for_cells(i, [&](std::size_t c) { items[fill[c]++] = static_cast<int>(i); });
}

std::shared_ptr<ShadowScene> ShadowScene::Make(const World& world, const std::vector<Caster>& casters,
                                               const Eigen::Vector3d& towards_sun) {
  auto s = std::make_shared<ShadowScene>();
  s->L = towards_sun.normalized();
  basis(s->L, s->e1, s->e2);
  s->casters = &casters;
  s->world = &world;
  s->prims.reserve(casters.size());
  for (std::size_t i = 0; i < casters.size(); ++i) {
    Eigen::Vector3d g[3], c;
    const int n = generators(casters[i], g, c);
    ShadowPrim p;
    p.caster = static_cast<int>(i);
    p.cx = static_cast<float>(s->e1.dot(c));
    p.cy = static_cast<float>(s->e2.dot(c));
    double g2[3][2], depth = 0, ea = 0, eb = 0, scale = 0;
    for (int k = 0; k < n; ++k) {
      g2[k][0] = s->e1.dot(g[k]);
      g2[k][1] = s->e2.dot(g[k]);
      depth += 0.5 * std::abs(s->L.dot(g[k]));
      ea += 0.5 * std::abs(g2[k][0]);
      eb += 0.5 * std::abs(g2[k][1]);
      scale = std::max(scale, g[k].norm());
    }
    const double dc = s->L.dot(c);
    p.dmin = dc - depth;
    p.dmax = dc + depth;
    p.ex = static_cast<float>(ea);
    p.ey = static_cast<float>(eb);
    bool degenerate = false;
    for (int k = 0; k < n; ++k) {
      const double len = std::hypot(g2[k][0], g2[k][1]);
      if (len < 1e-9 * std::max(1.0, scale)) continue;  // an edge along the sun projects to a point
      const double nx = -g2[k][1] / len, ny = g2[k][0] / len;
      double H = 0;
      for (int j = 0; j < n; ++j) H += 0.5 * std::abs(nx * g2[j][0] + ny * g2[j][1]);
      if (H < 1e-7) {  // seen edge-on: no area, no shadow
        degenerate = true;
        break;
      }
      p.nx[p.m] = static_cast<float>(nx);
      p.ny[p.m] = static_cast<float>(ny);
      p.H[p.m] = static_cast<float>(H);
      ++p.m;
    }
    if (degenerate || p.m < 2) continue;
    s->prims.push_back(p);
  }
  s->grid.build(s->prims, kShadowFilterHalfCap, kCell);
  return s;
}

void ShadowScene::visibility(int cell, const Eigen::Vector3d& P, double a, double b, double d, double footprint, int own,
                             float& vis) const {
  if (cell < 0 || vis <= 0.f) return;
  const float cap = static_cast<float>(kShadowFilterHalfCap);
  const double pen_per_m = 2.0 * std::tan(kSunAngularRadius);
  for (int it = grid.start[cell]; it < grid.start[cell + 1]; ++it) {
    const ShadowPrim& p = prims[grid.items[it]];
    if (p.caster == own || p.dmax <= d + kEps) continue;  // the receiving solid; or all of it behind P
    const float xa = static_cast<float>(a - p.cx), xb = static_cast<float>(b - p.cy);
    float x[3];
    bool near = true, inside = true;
    for (int j = 0; j < p.m; ++j) {
      x[j] = p.nx[j] * xa + p.ny[j] * xb;
      const float ax = std::abs(x[j]);
      if (ax > p.H[j] + cap) {
        near = false;
        break;
      }
      inside = inside && ax <= p.H[j];
    }
    if (!near) continue;
    // Distance t from P towards the sun to the caster: exact when the sun line hits it; the
    // line's closest approach otherwise (for the penumbra width of the soft edge).
    const Caster& c = (*casters)[p.caster];
    double t;
    bool hit;
    double hu = 0, hv = 0;
    if (c.box) {
      double tin = -std::numeric_limits<double>::infinity(), tout = std::numeric_limits<double>::infinity();
      bool parallel_miss = false;
      const Eigen::Vector3d rel = P - c.centre;
      for (const Eigen::Vector3d& ax : c.axis) {
        const double aa = ax.squaredNorm(), pc = rel.dot(ax), lc = L.dot(ax);
        if (std::abs(lc) < 1e-12 * aa) {
          parallel_miss = parallel_miss || std::abs(pc) > aa;
          continue;
        }
        double t1 = (-aa - pc) / lc, t2 = (aa - pc) / lc;
        if (t1 > t2) std::swap(t1, t2);
        tin = std::max(tin, t1);
        tout = std::min(tout, t2);
      }
      hit = !parallel_miss && tin <= tout;
      if (hit && tout <= kEps) continue;  // the caster lies behind P (or P on its sunward face)
      t = hit ? std::max(tin, 0.0) : 0.5 * (tin + tout);
    } else {
      const Eigen::Vector3d N = c.axis[0].cross(c.axis[1]);
      const double den = L.dot(N);
      if (std::abs(den) < 1e-12 * N.norm()) continue;
      t = (c.centre - P).dot(N) / den;
      const Eigen::Vector3d X = P + t * L - c.centre;
      const double nn = N.squaredNorm();
      hu = X.cross(c.axis[1]).dot(N) / nn;
      hv = c.axis[0].cross(X).dot(N) / nn;
      hit = hu >= 0 && hu <= 1 && hv >= 0 && hv <= 1;
    }
    // Outside the hard shadow, a caster within one footprint of P along the ray touches the
    // receiver (a pole on the pavement, a kerb on the road): it darkens nothing sunward of it.
    if (t <= (hit || inside ? kEps : std::max(kEps, footprint))) continue;
    const double pen = pen_per_m * t;
    const float w = static_cast<float>(std::clamp(std::sqrt(footprint * footprint + pen * pen), 1e-4, 2.0 * kShadowFilterHalfCap));
    float cov = 1.f;
    for (int j = 0; j < p.m; ++j) cov = std::min(cov, cover1d(x[j], p.H[j], w));
    if (cov <= 0.f) continue;
    if (c.alpha_texture >= 0) {
      // foliage: the share of opaque texels over the filter footprint on the quad
      const Texture& tex = *world->textures[c.alpha_texture];
      const double u = std::clamp(hu, 0.0, 1.0), v = std::clamp(hv, 0.0, 1.0);
      const float s = static_cast<float>(c.s0 + u * c.su + v * c.sv), tt = static_cast<float>(c.t0 + u * c.tu + v * c.tv);
      const Eigen::Vector3d N = c.axis[0].cross(c.axis[1]).normalized();
      const double stretch = 1.0 / std::max(0.05, std::abs(L.dot(N)));  // light-plane metres -> metres on the quad
      const double texel_per_m = std::max(std::abs(c.su) * tex.width() / c.axis[0].norm(), std::abs(c.tv) * tex.height() / c.axis[1].norm());
      float rgba[4];
      sample_trilinear(tex, s, tt, static_cast<float>(w * stretch * texel_per_m), rgba);
      cov *= std::clamp(rgba[3] / 255.f, 0.f, 1.f);
    }
    vis = std::min(vis, 1.f - cov);
    if (vis <= 0.f) {
      vis = 0.f;
      return;
    }
  }
}

}  // namespace changedet::sim::detail
