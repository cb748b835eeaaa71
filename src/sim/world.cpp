// The simulated town: the road loop, buildings, walls, poles, signs, trees, the road and
// sidewalks as textured quads, and the object models (cars, pedestrians).
#include <algorithm>
#include <cmath>
#include <mutex>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "internal.hpp"

namespace changedet::sim::detail {

namespace {
constexpr double kPi = 3.14159265358979323846;

double wrap_angle(double a) {
  while (a > kPi) a -= 2 * kPi;
  while (a < -kPi) a += 2 * kPi;
  return a;
}
}  // namespace

const char* surface_kind_name(SurfaceKind k) {
  switch (k) {
    case SurfaceKind::Facade: return "facade";
    case SurfaceKind::BuildingSide: return "building_side";
    case SurfaceKind::Wall: return "wall";
    case SurfaceKind::Road: return "road";
    case SurfaceKind::Sidewalk: return "sidewalk";
    case SurfaceKind::Ground: return "ground";
    case SurfaceKind::Pole: return "pole";
    case SurfaceKind::Tree: return "tree";
    case SurfaceKind::Sign: return "sign";
    case SurfaceKind::Object: return "object";
  }
  return "unknown";
}

// ---------------------------------------------------------------------------------------
// Route

Route Route::Loop(const std::vector<std::array<double, 2>>& v, const std::vector<double>& radii, double start_offset) {
  const int n = static_cast<int>(v.size());
  CHANGEDET_CHECK(n >= 3 && static_cast<int>(radii.size()) == n, "Route::Loop: need >= 3 vertices and one radius each");
  auto heading_of = [](double dx, double dz) { return std::atan2(dx, dz); };
  std::vector<double> h(n), len(n);  // edge k: v[k] -> v[k+1]
  for (int k = 0; k < n; ++k) {
    const auto& a = v[k];
    const auto& b = v[(k + 1) % n];
    h[k] = heading_of(b[0] - a[0], b[1] - a[1]);
    len[k] = std::hypot(b[0] - a[0], b[1] - a[1]);
  }
  std::vector<double> turn(n), tlen(n);  // at vertex k: from edge k-1 to edge k
  for (int k = 0; k < n; ++k) {
    turn[k] = wrap_angle(h[k] - h[(k + n - 1) % n]);
    tlen[k] = radii[k] * std::tan(std::abs(turn[k]) / 2);
  }
  Route r;
  double s = 0;
  for (int k = 0; k < n; ++k) {
    const int k1 = (k + 1) % n;
    const double straight = len[k] - tlen[k] - tlen[k1];
    CHANGEDET_CHECK(straight > 0, "Route::Loop: corner radii too large for edge " << k);
    RouteSegment st;
    st.s0 = s;
    st.length = straight;
    st.heading0 = h[k];
    st.x0 = v[k][0] + std::sin(h[k]) * tlen[k];
    st.z0 = v[k][1] + std::cos(h[k]) * tlen[k];
    st.curvature = 0;
    r.segments.push_back(st);
    s += straight;
    if (std::abs(turn[k1]) > 1e-9) {
      RouteSegment arc;
      arc.s0 = s;
      arc.length = radii[k1] * std::abs(turn[k1]);
      arc.heading0 = h[k];
      arc.x0 = st.x0 + std::sin(h[k]) * straight;
      arc.z0 = st.z0 + std::cos(h[k]) * straight;
      arc.curvature = (turn[k1] > 0 ? 1.0 : -1.0) / radii[k1];
      r.segments.push_back(arc);
      s += arc.length;
    }
  }
  r.length = s;
  // Shift so that s = 0 lies start_offset metres from vertex 0 along its outgoing edge.
  // The first straight then starts at s0 = length - shift and wraps through s = 0
  // (segment_at and eval handle the wrap).
  const double shift = start_offset - tlen[0];
  CHANGEDET_CHECK(shift >= 0 && shift < r.segments[0].length, "Route::Loop: start offset outside the first straight");
  for (auto& seg : r.segments) {
    seg.s0 -= shift;
    if (seg.s0 < -1e-9) seg.s0 += r.length;
  }
  std::sort(r.segments.begin(), r.segments.end(), [](const RouteSegment& a, const RouteSegment& b) { return a.s0 < b.s0; });
  return r;
}

int Route::segment_at(double s) const {
  s = std::fmod(s, length);
  if (s < 0) s += length;
  // The segment whose [s0, s0 + length) contains s, with wrap for the one crossing 0.
  int best = static_cast<int>(segments.size()) - 1;
  for (int i = 0; i < static_cast<int>(segments.size()); ++i) {
    if (segments[i].s0 <= s) best = i;
  }
  return best;
}

void Route::eval(double s, double lateral, double& x, double& z, double& heading) const {
  s = std::fmod(s, length);
  if (s < 0) s += length;
  const RouteSegment& seg = segments[segment_at(s)];
  double d = s - seg.s0;
  if (d < 0) d += length;
  double px, pz, hh;
  if (seg.curvature == 0) {
    px = seg.x0 + std::sin(seg.heading0) * d;
    pz = seg.z0 + std::cos(seg.heading0) * d;
    hh = seg.heading0;
  } else {
    const double k = seg.curvature;
    const double cxr = seg.x0 + std::cos(seg.heading0) / k, czr = seg.z0 - std::sin(seg.heading0) / k;
    hh = seg.heading0 + k * d;
    px = cxr - std::cos(hh) / k;
    pz = czr + std::sin(hh) / k;
  }
  x = px + std::cos(hh) * lateral;
  z = pz - std::sin(hh) * lateral;
  heading = hh;
}

double Route::curvature(double s) const { return segments[segment_at(s)].curvature; }

// ---------------------------------------------------------------------------------------
// Geometry helpers

namespace {

const Eigen::Vector3d kDown(0, 1, 0);

/// A vertical wall quad over the ground segment A-B (y = ground y values), from y_top to
/// y_bottom (y down: y_top < y_bottom), facing `outward`.
Quad wall_quad(const Eigen::Vector3d& A, const Eigen::Vector3d& B, double y_top, double y_bottom,
               const Eigen::Vector3d& outward) {
  Quad q;
  Eigen::Vector3d a(A.x(), y_top, A.z()), b(B.x(), y_top, B.z());
  const Eigen::Vector3d V(0, y_bottom - y_top, 0);
  if ((b - a).cross(V).dot(outward) > 0) std::swap(a, b);
  q.O = a;
  q.U = b - a;
  q.V = V;
  return q;
}

/// The faces of a box in a local frame (x right, y down, z forward), outward-facing.
/// Order: front (+z), back (-z), right (+x), left (-x), top.
std::vector<Quad> box_quads(double x0, double x1, double y_top, double y_bottom, double z0, double z1, bool top) {
  std::vector<Quad> out;
  out.push_back(wall_quad({x0, 0, z1}, {x1, 0, z1}, y_top, y_bottom, {0, 0, 1}));
  out.push_back(wall_quad({x0, 0, z0}, {x1, 0, z0}, y_top, y_bottom, {0, 0, -1}));
  out.push_back(wall_quad({x1, 0, z0}, {x1, 0, z1}, y_top, y_bottom, {1, 0, 0}));
  out.push_back(wall_quad({x0, 0, z0}, {x0, 0, z1}, y_top, y_bottom, {-1, 0, 0}));
  if (top) {
    Quad q;
    q.O = Eigen::Vector3d(x0, y_top, z1);
    q.U = Eigen::Vector3d(x1 - x0, 0, 0);
    q.V = Eigen::Vector3d(0, 0, -(z1 - z0));
    out.push_back(q);
  }
  return out;
}

/// The same surface with the roles of U and V exchanged (flips the visible side).
Quad flip_uv(Quad q) {
  std::swap(q.U, q.V);
  std::swap(q.su, q.sv);
  std::swap(q.tu, q.tv);
  std::swap(q.du, q.dv);
  return q;
}

struct Footprint {
  std::vector<cv::Point2f> poly;  // (x, z)
};

bool overlaps(const std::vector<cv::Point2f>& a, const std::vector<cv::Point2f>& b) {
  std::vector<cv::Point2f> inter;
  return cv::intersectConvexConvex(a, b, inter, true) > 0.5f;
}

}  // namespace

// ---------------------------------------------------------------------------------------
// World generation

World World::Generate(const Options& o) {
  World w;
  w.ground_y = o.camera_height;
  const double lo = w.lane_offset;
  // Loop polygon (x, z): straights of 100-180 m, corners of 90, 60, 120, ~8 (a gentle bend)
  // and ~98 degrees. Shifted so that the ego lane's start lies at the origin.
  const std::vector<std::array<double, 2>> verts = {
      {-lo, -40.0}, {-lo, 130.0}, {100.0 - lo, 130.0}, {190.0 - lo, 130.0 - 155.88}, {95.0 - lo, 130.0 - 155.88}};
  const std::vector<double> radii = {13, 12, 22, 11, 60};
  w.route = Route::Loop(verts, radii, 40.0);

  Rng rng(hash_combine(o.seed, 0xC17Eull));
  TextureFactory tf(o.seed);
  const double res = std::clamp(o.width / 1024.0, 0.3, 1.5);
  const double facade_ppm = 40 * res;

  auto add_texture = [&w](const cv::Mat& m, bool wrap, bool alpha = false) {
    w.textures.push_back(Texture::Make(m, wrap, alpha));
    return static_cast<int>(w.textures.size()) - 1;
  };

  // Shared textures.
  w.detail_texture = add_texture(tf.detail(1), true);
  w.cloud_texture = add_texture(tf.clouds(2), true);
  const double road_w = 2 * w.road_half, road_tile = 45.0;
  std::vector<int> road_tex, walk_tex;
  for (int k = 0; k < 3; ++k) road_tex.push_back(add_texture(tf.road(road_w, road_tile, 40 * res, 100 + k, w.lane_offset, w.road_half), true));
  const double walk_w = w.sidewalk_outer - w.road_half, walk_tile = 12.0;
  for (int k = 0; k < 3; ++k) walk_tex.push_back(add_texture(tf.sidewalk(walk_w, walk_tile, 40 * res, 200 + k), true));
  const int ground_tex = add_texture(tf.ground(20.0, 16 * res, 300), true);
  const int kerb_tex = add_texture(tf.wall(6.0, 0.5, 40 * res, 301), true);
  std::vector<int> side_tex;
  for (int s = 0; s < tf.facade_styles(); ++s) side_tex.push_back(add_texture(tf.side_wall(s, 20 * res, 400 + s), true));
  std::vector<int> bark_tex, foliage_tex, metal_tex, sign_tex;
  for (int k = 0; k < 3; ++k) bark_tex.push_back(add_texture(tf.bark(500 + k), true));
  for (int k = 0; k < 4; ++k) foliage_tex.push_back(add_texture(tf.foliage(600 + k), false, true));
  for (int k = 0; k < 2; ++k) metal_tex.push_back(add_texture(tf.metal(700 + k), true));
  for (int k = 0; k < 12; ++k) sign_tex.push_back(add_texture(tf.sign(800 + k), false));

  auto add_caster = [&w](const Caster& c) {
    w.casters.push_back(c);
    return static_cast<int>(w.casters.size()) - 1;
  };
  auto push = [&w](Quad q, SurfaceKind kind, int owner = -1) {
    q.kind = kind;
    q.owner = owner;
    q.surface = static_cast<int>(w.quads.size());
    w.quads.push_back(q);
  };

  // ---- road, kerbs and sidewalks: strips along the route ----
  const double gy = w.ground_y, walk_y = gy - 0.12;
  auto cross = [&](double s, double lat, double y) {
    double x, z, h;
    w.route.eval(s, lat, x, z, h);
    return Eigen::Vector3d(x, y, z);
  };
  // Strip between lateral a..b (a < b) from s to s + ds as a parallelogram (straights) or
  // two triangles (arcs). Texture: s across [a, b] in `across_tiles`, t along in metres / tile.
  auto strip = [&](double s, double ds, double a, double b, double y, int tex, double tile, double du_m, SurfaceKind kind,
                   double s_offset, double across_tiles) {
    const Eigen::Vector3d pa0 = cross(s, a, y), pb0 = cross(s, b, y), pa1 = cross(s + ds, a, y), pb1 = cross(s + ds, b, y);
    const float ta = static_cast<float>((s - s_offset) / tile), tb = static_cast<float>((s + ds - s_offset) / tile);
    const float sbase = across_tiles < 0 ? 1.f : 0.f;  // mirrored strips (left sidewalk) keep the kerb at the road
    // Built with U across (towards +lateral = right) and V along the road; flip_uv() then
    // makes U forward and V right, so U x V points down (+y), away from a viewer above.
    const bool straight = w.route.curvature(s + ds / 2) == 0 && w.route.segment_at(s) == w.route.segment_at(s + ds - 1e-6);
    if (straight) {
      Quad q;
      q.O = pa0;
      q.U = pb0 - pa0;
      q.V = pa1 - pa0;
      q.texture = tex;
      q.s0 = sbase;
      q.su = static_cast<float>(across_tiles);
      q.t0 = ta;
      q.tv = tb - ta;
      q.du = static_cast<float>((b - a) / du_m);
      q.dv = static_cast<float>(ds / du_m);
      push(flip_uv(q), kind);
    } else {
      // triangles (pa0, pb0, pa1) and (pb1, pa1, pb0)
      Quad q1;
      q1.triangle = true;
      q1.O = pa0;
      q1.U = pb0 - pa0;
      q1.V = pa1 - pa0;
      q1.texture = tex;
      q1.s0 = sbase;
      q1.su = static_cast<float>(across_tiles);
      q1.sv = 0;
      q1.t0 = ta;
      q1.tu = 0;
      q1.tv = tb - ta;
      q1.du = static_cast<float>((b - a) / du_m);
      q1.dv = static_cast<float>(ds / du_m);
      push(flip_uv(q1), kind);
      Quad q2 = q1;
      q2.O = pb1;
      q2.U = pa1 - pb1;
      q2.V = pb0 - pb1;
      q2.s0 = sbase + static_cast<float>(across_tiles);
      q2.su = -static_cast<float>(across_tiles);
      q2.sv = 0;
      q2.t0 = tb;
      q2.tu = 0;
      q2.tv = ta - tb;
      push(flip_uv(q2), kind);
    }
  };
  {
    const double L = w.route.length;
    // break points: segment boundaries; straights in <= 30 m pieces, arcs in <= 1.5 m pieces
    std::vector<double> cuts;
    for (const auto& seg : w.route.segments) {
      const double piece = seg.curvature == 0 ? 30.0 : 1.5;
      const int n = std::max(1, static_cast<int>(std::ceil(seg.length / piece)));
      for (int i = 0; i < n; ++i) cuts.push_back(std::fmod(seg.s0 + seg.length * i / n + L, L));
    }
    std::sort(cuts.begin(), cuts.end());
    cuts.erase(std::unique(cuts.begin(), cuts.end(), [](double a, double b) { return std::abs(a - b) < 1e-6; }), cuts.end());
    for (std::size_t i = 0; i < cuts.size(); ++i) {
      const double s = cuts[i];
      const double e = i + 1 < cuts.size() ? cuts[i + 1] : cuts[0] + L;
      const double ds = e - s;
      const int seg = w.route.segment_at(s + ds / 2);
      const int rt = road_tex[seg % road_tex.size()];
      strip(s, ds, -w.road_half, w.road_half, gy, rt, road_tile, 2.0, SurfaceKind::Road, 0.0, 1.0);
      const int wt = walk_tex[seg % walk_tex.size()];
      strip(s, ds, w.road_half, w.sidewalk_outer, walk_y, wt, walk_tile, 2.0, SurfaceKind::Sidewalk, 0.0, 1.0);
      strip(s, ds, -w.sidewalk_outer, -w.road_half, walk_y, wt, walk_tile, 2.0, SurfaceKind::Sidewalk, 0.0, -1.0);
      // kerb faces (vertical, facing the road)
      for (double side : {-1.0, 1.0}) {
        const Eigen::Vector3d a = cross(s, side * w.road_half, gy), b = cross(s + ds, side * w.road_half, gy);
        Eigen::Vector3d mid = (a + b) / 2, inner = cross(s + ds / 2, 0, gy);
        Eigen::Vector3d outward = inner - mid;
        outward.y() = 0;
        Quad q = wall_quad(a, b, walk_y, gy, outward.normalized());
        q.texture = kerb_tex;
        q.su = static_cast<float>(ds / 6.0);
        q.tv = 0.24f;
        q.du = static_cast<float>(ds / 2.0);
        q.dv = 0.1f;
        // The raised sidewalk's edge shades the gutter. Lengthened by 5 cm at both ends so that
        // the pieces' shadows overlap (abutting soft edges would leave a faint seam).
        Caster kerb = Caster::FromQuad(q, false);
        const Eigen::Vector3d ext = 0.05 * q.U.normalized();
        kerb.centre -= ext;
        kerb.axis[0] += 2 * ext;
        q.caster = add_caster(kerb);
        push(q, SurfaceKind::Sidewalk);
      }
    }
  }
  // Ground: one large plane just below the road.
  {
    Quad q;
    q.O = Eigen::Vector3d(-400, gy + 0.03, 500);
    q.U = Eigen::Vector3d(1000, 0, 0);
    q.V = Eigen::Vector3d(0, 0, -1000);
    // visible from above: U x V = (0, 1000*1000, 0)... (1,0,0)x(0,0,-1) = (0,1,0): down, away from a viewer above
    q.texture = ground_tex;
    q.su = 1000 / 20.0f;
    q.tv = 1000 / 20.0f;
    q.du = 500;
    q.dv = 500;
    q.detail_strength = 0.2f;
    push(q, SurfaceKind::Ground);
  }

  // ---- buildings, walls, poles, trees along straights ----
  std::vector<Eigen::Vector2d> centre;
  for (double s = 0; s < w.route.length; s += 1.0) {
    double x, z, h;
    w.route.eval(s, 0, x, z, h);
    centre.emplace_back(x, z);
  }
  auto min_centre_dist = [&](const std::vector<cv::Point2f>& poly) {
    double best = 1e18;
    for (std::size_t i = 0; i < poly.size(); ++i) {
      const cv::Point2f a = poly[i], b = poly[(i + 1) % poly.size()];
      const int n = std::max(2, static_cast<int>(cv::norm(b - a)));
      for (int k = 0; k <= n; ++k) {
        const double px2 = a.x + (b.x - a.x) * k / n, pz2 = a.y + (b.y - a.y) * k / n;
        for (const auto& c : centre) best = std::min(best, (c - Eigen::Vector2d(px2, pz2)).squaredNorm());
      }
    }
    return std::sqrt(best);
  };
  std::vector<std::vector<cv::Point2f>> placed;
  struct PendingFacade {
    int building;
    int quad;
    int style;
    double wm, hm;
    std::uint64_t key;
  };
  std::vector<PendingFacade> pending;
  struct TemplateInfo {
    double w, h;
    int style;
    std::uint64_t key;
  };
  std::vector<TemplateInfo> templates;
  int building_counter = 0;
  std::vector<std::pair<double, double>> object_free;  // unused

  for (std::size_t si = 0; si < w.route.segments.size(); ++si) {
    const RouteSegment& seg = w.route.segments[si];
    if (seg.curvature != 0 && std::abs(seg.curvature) > 1.0 / 50) continue;  // corners: no buildings along the arc
    for (double side : {-1.0, 1.0}) {
      const bool trees_here = rng.chance(0.5);
      // Poles and signs
      for (double a = rng.uniform(3, 15); a < seg.length - 3; a += rng.uniform(22, 35)) {
        const double s = seg.s0 + a;
        const Eigen::Vector3d base = cross(s, side * (w.road_half + 0.45), walk_y);
        const int mt = metal_tex[rng.integer(0, 1)];
        const int pole_caster = add_caster(Caster::Box(-0.07, 0.07, -6.0, 0.0, -0.07, 0.07).transformed(Eigen::Matrix3d::Identity(), base));
        for (Quad q : box_quads(-0.07, 0.07, -6.0, 0.0, -0.07, 0.07, false)) {
          q.O += base;
          q.caster = pole_caster;
          q.texture = mt;
          q.du = 0.2f;
          q.dv = 3.0f;
          push(q, SurfaceKind::Pole);
        }
        if (rng.chance(0.55)) {
          double x, z, h;
          w.route.eval(s, 0, x, z, h);
          // sign facing the traffic of its side (right side: faces oncoming ego, i.e. -forward)
          const Eigen::Vector3d fwd(std::sin(h), 0, std::cos(h));
          const Eigen::Vector3d right(std::cos(h), 0, -std::sin(h));
          const double y0 = walk_y - rng.uniform(2.2, 2.8);
          Quad q;
          const Eigen::Vector3d c = base - fwd * side * 0.09;
          q.O = c + Eigen::Vector3d(0, y0 - 0.6, 0) - right * 0.35;
          q.U = right * 0.7;
          q.V = Eigen::Vector3d(0, 0.6, 0);
          if (side < 0) {  // seen by traffic driving -fwd: flip orientation
            q.O = c + Eigen::Vector3d(0, y0 - 0.6, 0) + right * 0.35;
            q.U = -right * 0.7;
          }
          q.texture = sign_tex[rng.integer(0, static_cast<int>(sign_tex.size()) - 1)];
          q.two_sided = true;
          q.du = 0.5f;
          q.dv = 0.5f;
          q.detail_strength = 0.1f;
          q.caster = add_caster(Caster::FromQuad(q, false));
          push(q, SurfaceKind::Sign);
        }
      }
      // Trees
      if (trees_here) {
        for (double a = rng.uniform(6, 12); a < seg.length - 4; a += rng.uniform(12, 20)) {
          const double s = seg.s0 + a;
          const Eigen::Vector3d base = cross(s, side * (w.road_half + 1.3), walk_y);
          const int bt = bark_tex[rng.integer(0, 2)];
          const double th = rng.uniform(2.4, 3.2);
          const int trunk_caster =
              add_caster(Caster::Box(-0.14, 0.14, -th - 0.5, 0.0, -0.14, 0.14).transformed(Eigen::Matrix3d::Identity(), base));
          for (Quad q : box_quads(-0.14, 0.14, -th - 0.5, 0.0, -0.14, 0.14, false)) {
            q.O += base;
            q.caster = trunk_caster;
            q.texture = bt;
            q.su = 1;
            q.tv = 1;
            q.du = 0.3f;
            q.dv = 2;
            push(q, SurfaceKind::Tree);
          }
          const double cr = rng.uniform(1.6, 2.4), cy = walk_y - th - cr * 0.8;
          const int ft = foliage_tex[rng.integer(0, 3)];
          const double a0 = rng.uniform(0, kPi);
          for (int k = 0; k < 3; ++k) {
            const double ang = a0 + k * kPi / 3;
            const Eigen::Vector3d d(std::cos(ang), 0, std::sin(ang));
            Quad q;
            q.O = base + Eigen::Vector3d(0, cy - base.y() - cr, 0) - d * cr;
            q.O.y() = cy - cr;
            q.U = d * (2 * cr);
            q.V = Eigen::Vector3d(0, 2 * cr, 0);
            q.texture = ft;
            q.two_sided = true;
            q.du = 3;
            q.dv = 3;
            q.detail_strength = 0.25f;
            q.caster = add_caster(Caster::FromQuad(q, true));  // dappled: the foliage's alpha
            push(q, SurfaceKind::Tree);
          }
        }
      }
      // Buildings
      double a = -2.0;
      while (a < seg.length + 2) {
        const bool reuse = !templates.empty() && rng.chance(0.15);
        TemplateInfo tinfo;
        if (reuse) {
          tinfo = templates[rng.integer(0, static_cast<int>(templates.size()) - 1)];
        } else {
          tinfo.style = rng.integer(0, tf.facade_styles() - 1);
          tinfo.w = rng.uniform(8, 24);
          tinfo.h = 3.2 * rng.integer(2, 6) + rng.uniform(0.5, 1.5);
          tinfo.key = 10000 + static_cast<std::uint64_t>(building_counter);
        }
        const double bw = tinfo.w;
        const double gap = rng.chance(0.3) ? rng.uniform(2.5, 9.0) : 0.0;
        if (gap > 0) {
          // a wall across part of the gap, or open
          if (gap > 3 && rng.chance(0.5)) {
            const double wa = a + 0.3, wb = a + gap - 0.3;
            const Eigen::Vector3d A = cross(seg.s0 + wa, side * (w.sidewalk_outer + 0.3), gy);
            const Eigen::Vector3d B = cross(seg.s0 + wb, side * (w.sidewalk_outer + 0.3), gy);
            const double hgt = rng.uniform(1.8, 3.0);
            std::vector<cv::Point2f> fp = {{static_cast<float>(A.x()), static_cast<float>(A.z())},
                                           {static_cast<float>(B.x()), static_cast<float>(B.z())}};
            const Eigen::Vector3d inner = cross(seg.s0 + (wa + wb) / 2, 0, gy);
            if (wb - wa > 1 && min_centre_dist(fp) > w.sidewalk_outer) {
              Quad q = wall_quad(A, B, gy - hgt, gy, (inner - (A + B) / 2).normalized());
              const double len = (B - A).norm();
              q.texture = add_texture(tf.wall(len, hgt, facade_ppm, 20000 + static_cast<std::uint64_t>(building_counter)), false);
              q.two_sided = true;
              q.du = static_cast<float>(len / 1.5);
              q.dv = static_cast<float>(hgt / 1.5);
              q.caster = add_caster(Caster::FromQuad(q, false));
              push(q, SurfaceKind::Wall);
            }
          }
          a += gap;
          ++building_counter;
          continue;
        }
        const double setback = rng.chance(0.2) ? rng.uniform(1.0, 4.0) : rng.uniform(0.0, 0.6);
        const double depth = rng.uniform(10, 16);
        const double d0 = w.sidewalk_outer + setback, d1 = d0 + depth;
        const Eigen::Vector3d f0 = cross(seg.s0 + a, side * d0, gy), f1 = cross(seg.s0 + a + bw, side * d0, gy);
        // back corners: straight back from the front (perpendicular to the front line)
        Eigen::Vector3d along = (f1 - f0).normalized();
        Eigen::Vector3d out_dir = Eigen::Vector3d(along.z(), 0, -along.x());  // right of "along"
        const Eigen::Vector3d c0 = cross(seg.s0 + a + bw / 2, side * d0, gy), cm = cross(seg.s0 + a + bw / 2, 0, gy);
        if (out_dir.dot(c0 - cm) < 0) out_dir = -out_dir;  // away from the road
        const Eigen::Vector3d b1 = f1 + out_dir * depth, b0 = f0 + out_dir * depth;
        (void)d1;
        std::vector<cv::Point2f> fp = {{static_cast<float>(f0.x()), static_cast<float>(f0.z())},
                                       {static_cast<float>(f1.x()), static_cast<float>(f1.z())},
                                       {static_cast<float>(b1.x()), static_cast<float>(b1.z())},
                                       {static_cast<float>(b0.x()), static_cast<float>(b0.z())}};
        bool ok = min_centre_dist(fp) > w.sidewalk_outer - 0.05;
        for (const auto& p : placed)
          if (ok && overlaps(fp, p)) ok = false;
        if (ok) {
          placed.push_back(fp);
          if (!reuse) templates.push_back(tinfo);
          const int bi = static_cast<int>(w.buildings.size());
          Building b;
          b.corner[0] = f0;
          b.corner[1] = f1;
          b.corner[2] = b1;
          b.corner[3] = b0;
          b.height = tinfo.h;
          b.style = tinfo.style;
          w.buildings.push_back(b);
          const double ytop = gy - tinfo.h;
          const Eigen::Vector3d centre3 = (f0 + f1 + b0 + b1) / 4;
          Caster solid;  // the building as one box (its four walls share it)
          solid.centre = centre3 + Eigen::Vector3d(0, -tinfo.h / 2, 0);
          solid.axis[0] = (f1 - f0) / 2;
          solid.axis[1] = (b0 - f0) / 2;
          solid.axis[2] = Eigen::Vector3d(0, -tinfo.h / 2, 0);
          const int building_caster = add_caster(solid);
          const Eigen::Vector3d corners[4] = {f0, f1, b1, b0};
          for (int e = 0; e < 4; ++e) {
            const Eigen::Vector3d A = corners[e], B = corners[(e + 1) % 4];
            Eigen::Vector3d outward = (A + B) / 2 - centre3;
            outward.y() = 0;
            Quad q = wall_quad(A, B, ytop, gy, outward.normalized());
            q.caster = building_caster;
            const double len = (B - A).norm();
            if (e == 0) {
              q.texture = -1;  // filled below
              q.du = static_cast<float>(len / 1.2);
              q.dv = static_cast<float>(tinfo.h / 1.2);
              pending.push_back({bi, static_cast<int>(w.quads.size()), tinfo.style, bw, tinfo.h, tinfo.key});
              push(q, SurfaceKind::Facade, bi);
            } else {
              q.texture = side_tex[tinfo.style];
              q.s0 = static_cast<float>(rng.uniform(0, 1));  // random offset: neighbours differ
              q.su = static_cast<float>(len / 16.0);
              q.tv = static_cast<float>(tinfo.h / 12.0);
              q.t0 = static_cast<float>(1.0 - tinfo.h / 12.0);
              q.du = static_cast<float>(len / 1.2);
              q.dv = static_cast<float>(tinfo.h / 1.2);
              push(q, SurfaceKind::BuildingSide, bi);
            }
          }
        }
        a += bw + (ok ? 0.0 : 0.0);
        ++building_counter;
      }
    }
  }
  // Facade textures: unique per template, generated in parallel, deterministic per key.
  {
    std::vector<std::uint64_t> keys;
    std::vector<int> key_style;
    std::vector<std::pair<double, double>> key_size;
    for (const auto& p : pending) {
      if (std::find(keys.begin(), keys.end(), p.key) == keys.end()) {
        keys.push_back(p.key);
        key_style.push_back(p.style);
        key_size.emplace_back(p.wm, p.hm);
      }
    }
    std::vector<cv::Mat> imgs(keys.size());
    cv::parallel_for_(cv::Range(0, static_cast<int>(keys.size())), [&](const cv::Range& r) {
      for (int i = r.start; i < r.end; ++i) {
        const double ppm = std::min(facade_ppm, 1400.0 / std::max(key_size[i].first, key_size[i].second));
        imgs[i] = tf.facade(key_style[i], key_size[i].first, key_size[i].second, ppm, keys[i]);
      }
    });
    std::vector<int> key_tex(keys.size());
    for (std::size_t i = 0; i < keys.size(); ++i) key_tex[i] = add_texture(imgs[i], false);
    for (const auto& p : pending) {
      const auto it = std::find(keys.begin(), keys.end(), p.key);
      w.quads[p.quad].texture = key_tex[it - keys.begin()];
    }
  }

  // ---- object models ----
  for (int s = 0; s < tf.car_styles(); ++s) {
    const std::vector<cv::Mat> t = tf.car(s);
    std::vector<int> ti;
    for (std::size_t k = 0; k < t.size(); ++k) ti.push_back(add_texture(t[k], false));
    ObjectModel m;
    const double hl = 2.1, hw = 0.875;
    m.half_length = hl;
    m.half_width = hw;
    m.height = 1.45;
    // lower body
    m.casters.push_back(Caster::Box(-hw, hw, -0.95, -0.25, -hl, hl));
    auto body = box_quads(-hw, hw, -0.95, -0.25, -hl, hl, true);
    for (auto& q : body) q.caster = 0;
    body[0].texture = ti[1];
    body[1].texture = ti[2];
    body[2].texture = ti[0];
    body[3].texture = ti[0];
    body[4].texture = ti[6];
    for (auto& q : body) m.quads.push_back(q);
    // cabin
    m.casters.push_back(Caster::Box(-hw + 0.1, hw - 0.1, -1.45, -0.95, -1.3, 0.9));
    auto cab = box_quads(-hw + 0.1, hw - 0.1, -1.45, -0.95, -1.3, 0.9, true);
    for (auto& q : cab) q.caster = 1;
    cab[0].texture = ti[4];
    cab[1].texture = ti[5];
    cab[2].texture = ti[3];
    cab[3].texture = ti[3];
    cab[4].texture = ti[6];
    for (auto& q : cab) m.quads.push_back(q);
    // wheels
    for (double zc : {-1.25, 1.25})
      for (double xc : {-hw + 0.12, hw - 0.12}) {
        m.casters.push_back(Caster::Box(xc - 0.11, xc + 0.11, -0.62, 0.0, zc - 0.31, zc + 0.31));
        auto wq = box_quads(xc - 0.11, xc + 0.11, -0.62, 0.0, zc - 0.31, zc + 0.31, false);
        for (auto& q : wq) {
          q.caster = static_cast<int>(m.casters.size()) - 1;
          q.texture = ti[7];
          m.quads.push_back(q);
        }
      }
    for (auto& q : m.quads) {
      q.du = static_cast<float>(q.U.norm() / 0.5);
      q.dv = static_cast<float>(q.V.norm() / 0.5);
      q.detail_strength = 0.15f;
      q.kind = SurfaceKind::Object;
      q.surface = -2;
    }
    w.models.push_back(m);
  }
  for (int s = 0; s < tf.pedestrian_styles(); ++s) {
    const std::vector<cv::Mat> t = tf.pedestrian(s);
    std::vector<int> ti;
    for (const auto& m : t) ti.push_back(add_texture(m, false));
    ObjectModel m;
    m.half_length = 0.15;
    m.half_width = 0.25;
    m.height = 1.75;
    m.casters.push_back(Caster::Box(-0.17, 0.17, -0.88, 0.0, -0.12, 0.12));
    m.casters.push_back(Caster::Box(-0.25, 0.25, -1.5, -0.86, -0.14, 0.14));
    m.casters.push_back(Caster::Box(-0.1, 0.1, -1.75, -1.5, -0.11, 0.11));
    for (Quad q : box_quads(-0.17, 0.17, -0.88, 0.0, -0.12, 0.12, false)) {
      q.caster = 0;
      q.texture = ti[0];
      m.quads.push_back(q);
    }
    for (Quad q : box_quads(-0.25, 0.25, -1.5, -0.86, -0.14, 0.14, true)) {
      q.caster = 1;
      q.texture = ti[1];
      m.quads.push_back(q);
    }
    for (Quad q : box_quads(-0.1, 0.1, -1.75, -1.5, -0.11, 0.11, true)) {
      q.caster = 2;
      q.texture = ti[2];
      m.quads.push_back(q);
    }
    for (auto& q : m.quads) {
      q.du = 1;
      q.dv = 1;
      q.detail_strength = 0.15f;
      q.kind = SurfaceKind::Object;
      q.surface = -2;
    }
    w.models.push_back(m);
  }

  // ---- objects ----
  int id = 0;
  {
    // parking slots on straights, 6 m apart, at least 12 m from the straight's ends
    std::vector<std::pair<double, double>> slots;  // (s, side)
    for (const auto& seg : w.route.segments) {
      if (seg.curvature != 0 || seg.length < 30) continue;
      for (double a = 12; a < seg.length - 12; a += 6.0)
        for (double side : {-1.0, 1.0}) slots.emplace_back(seg.s0 + a + 3.0, side);
    }
    // deterministic shuffle, take the first n
    for (std::size_t i = slots.size(); i > 1; --i) std::swap(slots[i - 1], slots[rng.next() % i]);
    const int n = std::min<int>(o.parked_cars, static_cast<int>(slots.size()));
    for (int k = 0; k < n; ++k) {
      Object ob;
      ob.id = id++;
      ob.cls = ObjectClass::ParkedCar;
      ob.model = rng.integer(0, tf.car_styles() - 1);
      ob.s0 = slots[k].first + rng.uniform(-0.4, 0.4);
      ob.lateral = slots[k].second * (w.parking_offset + rng.uniform(-0.15, 0.15));
      ob.reverse_heading = slots[k].second < 0;
      ob.presence = o.parked_presence;
      ob.key = rng.next();
      w.objects.push_back(ob);
    }
  }
  for (int k = 0; k < o.moving_cars; ++k) {
    Object ob;
    ob.id = id++;
    ob.cls = ObjectClass::MovingCar;
    ob.model = rng.integer(0, tf.car_styles() - 1);
    ob.s0 = rng.uniform(0, w.route.length);
    ob.lateral = -w.lane_offset;
    ob.velocity = -rng.uniform(6.0, 10.0);
    ob.reverse_heading = true;
    ob.key = rng.next();
    w.objects.push_back(ob);
  }
  for (int k = 0; k < o.pedestrians; ++k) {
    Object ob;
    ob.id = id++;
    ob.cls = ObjectClass::Pedestrian;
    ob.model = tf.car_styles() + rng.integer(0, tf.pedestrian_styles() - 1);
    ob.s0 = rng.uniform(0, w.route.length);
    const double side = rng.chance(0.5) ? 1.0 : -1.0;
    ob.lateral = side * rng.uniform(w.road_half + 1.9, w.sidewalk_outer - 0.5);
    ob.velocity = (rng.chance(0.5) ? 1 : -1) * rng.uniform(1.0, 1.6);
    ob.reverse_heading = ob.velocity < 0;
    ob.key = rng.next();
    w.objects.push_back(ob);
  }
  return w;
}

}  // namespace changedet::sim::detail
