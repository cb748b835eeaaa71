// Internals of the simulator: textures, the route, the world's quads and objects, the
// rasterizer. Not installed; only src/sim/*.cpp include this.
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "changedet/sim.hpp"

namespace changedet::sim::detail {

// ---- deterministic randomness --------------------------------------------------------
inline std::uint64_t mix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}
inline std::uint64_t hash_combine(std::uint64_t a, std::uint64_t b) { return mix64(a ^ mix64(b)); }
/// Uniform in [0, 1) from a hash.
inline double hash01(std::uint64_t h) { return static_cast<double>(mix64(h) >> 11) * (1.0 / 9007199254740992.0); }

/// A small deterministic RNG (SplitMix64) with helpers; same sequence on every platform.
class Rng {
 public:
  explicit Rng(std::uint64_t seed) : s_(seed) {}
  std::uint64_t next() { return mix64(s_++ * 0x2545F4914F6CDD1Dull + 0x1234567ull); }
  double uniform() { return static_cast<double>(next() >> 11) * (1.0 / 9007199254740992.0); }
  double uniform(double a, double b) { return a + (b - a) * uniform(); }
  int integer(int lo, int hi_inclusive) {
    return lo + static_cast<int>(next() % static_cast<std::uint64_t>(hi_inclusive - lo + 1));
  }
  bool chance(double p) { return uniform() < p; }
  double normal() {
    const double u1 = std::max(uniform(), 1e-12), u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
  }
  cv::Scalar color(const cv::Scalar& base, double spread) {
    return cv::Scalar(std::clamp(base[0] + normal() * spread, 0.0, 255.0),
                      std::clamp(base[1] + normal() * spread, 0.0, 255.0),
                      std::clamp(base[2] + normal() * spread, 0.0, 255.0), 255);
  }

 private:
  std::uint64_t s_;
};

// ---- textures --------------------------------------------------------------------------
/// A mip-mapped BGRA texture (8 bits per channel). Coordinates (s, t) are in texture
/// repeats: (0,0) top-left corner, (1,1) bottom-right corner of level 0.
struct Texture {
  std::vector<cv::Mat> levels;  // CV_8UC4
  bool wrap = true;             // repeat (true) or clamp to edge
  bool alpha_test = false;      // has transparent texels (discarded when alpha < 128)

  static std::shared_ptr<Texture> Make(const cv::Mat& bgr_or_bgra, bool wrap, bool alpha_test = false);
  int width() const { return levels[0].cols; }
  int height() const { return levels[0].rows; }
  std::size_t bytes() const;
};

/// Trilinear sample. rho = footprint of one pixel in level-0 texels (>= 0).
void sample_trilinear(const Texture& t, float s, float tt, float rho, float out[4]);

/// Procedural texture generators (textures.cpp). `ppm` = texels per metre.
struct TextureFactory {
  explicit TextureFactory(std::uint64_t seed) : seed(seed) {}
  std::uint64_t seed;

  cv::Mat facade(int style, double width_m, double height_m, double ppm, std::uint64_t key) const;
  cv::Mat side_wall(int style, double ppm, std::uint64_t key) const;  // 8 m x 9 m tile
  cv::Mat wall(double width_m, double height_m, double ppm, std::uint64_t key) const;
  cv::Mat road(double width_m, double length_m, double ppm, std::uint64_t key, double lane_half,
               double parking_half) const;
  cv::Mat sidewalk(double width_m, double length_m, double ppm, std::uint64_t key) const;
  cv::Mat ground(double size_m, double ppm, std::uint64_t key) const;
  cv::Mat bark(std::uint64_t key) const;
  cv::Mat foliage(std::uint64_t key) const;  // BGRA with holes
  cv::Mat metal(std::uint64_t key) const;
  cv::Mat sign(std::uint64_t key) const;
  cv::Mat detail(std::uint64_t key) const;  // grey detail multiplier (BGR, mean ~128)
  cv::Mat clouds(std::uint64_t key) const;  // sky: azimuth x elevation
  // Objects: car parts and clothes.
  std::vector<cv::Mat> car(int style) const;         // 0 body side, 1 front, 2 back, 3 cabin side, 4 windscreen, 5 rear window, 6 roof, 7 tyre
  std::vector<cv::Mat> pedestrian(int style) const;  // 0 legs, 1 torso, 2 head
  int facade_styles() const { return 10; }
  int car_styles() const { return 12; }
  int pedestrian_styles() const { return 10; }
};

// ---- the route ---------------------------------------------------------------------------
struct RouteSegment {
  double s0 = 0, length = 0;
  double x0 = 0, z0 = 0, heading0 = 0;  // start point and heading (radians; 0 = +z, pi/2 = +x)
  double curvature = 0;                 // dheading/ds (positive = right turn)
};

/// A closed centre line: straights and circular arcs. Headings: forward = (sin h, cos h)
/// in (x, z); right = (cos h, -sin h).
struct Route {
  std::vector<RouteSegment> segments;
  double length = 0;

  /// Builds a loop through the polygon vertices (x, z) with fillet radii at each vertex;
  /// s = 0 lies start_offset metres from vertex 0 along its outgoing edge.
  static Route Loop(const std::vector<std::array<double, 2>>& vertices, const std::vector<double>& radii,
                    double start_offset);
  /// Position (x, z) and heading at arc length s (taken modulo the length), with lateral offset.
  void eval(double s, double lateral, double& x, double& z, double& heading) const;
  double curvature(double s) const;
  /// Index of the segment at s, and whether it is straight.
  int segment_at(double s) const;
};

// ---- world geometry -------------------------------------------------------------------------
enum class SurfaceKind : std::uint8_t {
  Facade, BuildingSide, Wall, Road, Sidewalk, Ground, Pole, Tree, Sign, Object
};
const char* surface_kind_name(SurfaceKind k);

/// A textured planar parallelogram P(u, v) = O + u U + v V, u, v in [0, 1] (or a triangle,
/// u, v >= 0, u + v <= 1); texture coordinates s = s0 + u su + v sv, t = t0 + u tu + v tv;
/// detail texture coordinates (u du, v dv). One-sided quads are drawn when U points right
/// and V down as the viewer sees them, i.e. when U x V points away from the viewer.
struct Quad {
  Eigen::Vector3d O, U, V;
  int texture = 0;
  float s0 = 0, su = 1, sv = 0, t0 = 0, tu = 0, tv = 1;
  float du = 1, dv = 1;    // detail texture repeats over the quad (0: no detail)
  float detail_strength = 0.35f;
  bool triangle = false;
  bool two_sided = false;
  SurfaceKind kind = SurfaceKind::Facade;
  int owner = -1;          // building index or object id
  int surface = -1;        // surface id (static quads), -2 for objects
  int caster = -1;         // the shadow caster this face belongs to (World::casters, or its
                           // model's casters for object quads); -1: casts no shadow
};

/// A solid that casts sun shadows: a box (centre, three orthogonal half-axis vectors) or a
/// parallelogram (corner `centre`, edges axis[0], axis[1]; optionally alpha-tested by a
/// texture with the quad's texture mapping). Both are zonotopes: their projection along
/// the sun is the centrally symmetric polygon spanned by the (projected) edge vectors.
struct Caster {
  bool box = true;
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  Eigen::Vector3d axis[3] = {Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero()};
  int alpha_texture = -1;  // parallelogram: texels with alpha < 128 let the sun through
  float s0 = 0, su = 1, sv = 0, t0 = 0, tu = 0, tv = 1;

  /// Box from x0..x1, y_top..y_bottom, z0..z1 (axis-aligned in its frame).
  static Caster Box(double x0, double x1, double y_top, double y_bottom, double z0, double z1);
  /// Parallelogram caster of a quad (its texture's alpha if alpha-tested).
  static Caster FromQuad(const Quad& q, bool alpha_tested);
  /// The same solid moved by a rotation and a translation.
  Caster transformed(const Eigen::Matrix3d& R, const Eigen::Vector3d& t) const;
};

/// Adds the 4 side faces (and optionally the top) of an axis-aligned-in-heading box.
/// Local frame: centre (x, z) on the ground at height y_ground (y down), heading h,
/// half sizes hx (right), hz (forward); from height y0 to y1 above ground (y0 < y1).
struct BoxFaces {
  int front = 0, back = 0, left = 0, right = 0, top = -1;  // texture per face
  float front_su = 1, front_tv = 1, side_su = 1, side_tv = 1;
  bool top_face = false;
};

/// One object kind's geometry in its local frame (x right, y down, z forward; ground y = 0).
struct ObjectModel {
  std::vector<Quad> quads;
  std::vector<Caster> casters;  // local frame; Quad::caster indexes these
  double half_length = 0, half_width = 0, height = 0;
};

enum class ObjectClass : std::uint8_t { ParkedCar, MovingCar, Pedestrian };

struct Object {
  int id = 0;
  ObjectClass cls = ObjectClass::ParkedCar;
  int model = 0;
  // Parked: fixed place on the route; moving: s(t) = s0 + velocity * t, lateral fixed.
  double s0 = 0, lateral = 0, velocity = 0;
  bool reverse_heading = false;
  double presence = 1;  // parked: probability to be present per visit
  std::uint64_t key = 0;
};

struct Building {
  Eigen::Vector3d corner[4];  // footprint on the ground, front-left, front-right, back-right, back-left
  double height = 0;
  int style = 0;
};

struct World {
  Route route;
  double road_half = 5.7, lane_offset = 1.75, parking_offset = 4.6, sidewalk_outer = 9.0;
  double ground_y = 1.65;  // y of the road plane (y points down; camera at y ~ 0)
  std::vector<std::shared_ptr<Texture>> textures;
  std::vector<Quad> quads;        // static world
  std::vector<Caster> casters;    // static shadow casters (buildings, walls, poles, signs, trees, kerbs)
  std::vector<Building> buildings;
  std::vector<ObjectModel> models;
  std::vector<Object> objects;
  int detail_texture = -1;
  int cloud_texture = -1;

  static World Generate(const Options& o);
};

// ---- sun shadows (shadows.cpp) ------------------------------------------------------------------
/// A caster projected along the sun onto the light plane (basis e1, e2 perpendicular to
/// the sun direction L): a zonotope = the intersection of m <= 3 slabs |n_j . (p - c)| <= H_j,
/// and its depth range along L.
struct ShadowPrim {
  float cx = 0, cy = 0;
  float ex = 0, ey = 0;  // half extents of its bounding box along e1, e2
  float nx[3] = {0, 0, 0}, ny[3] = {0, 0, 0}, H[3] = {0, 0, 0};
  int m = 0;
  double dmin = 0, dmax = 0;
  int caster = -1;
};

/// Casters binned by the light-plane cells their (widened) projections overlap.
struct ShadowGrid {
  double a0 = 0, b0 = 0, cell = 1;
  int nx = 0, ny = 0;
  std::vector<int> start;  // CSR: items of cell i are items[start[i] .. start[i + 1])
  std::vector<int> items;
  void build(const std::vector<ShadowPrim>& prims, double margin, double cell_size);
};

/// One sun direction's view of a set of casters.
struct ShadowScene {
  Eigen::Vector3d L = Eigen::Vector3d(0, -1, 0), e1 = Eigen::Vector3d(1, 0, 0), e2 = Eigen::Vector3d(0, 0, 1);
  const std::vector<Caster>* casters = nullptr;
  const World* world = nullptr;  // alpha textures
  std::vector<ShadowPrim> prims;
  ShadowGrid grid;

  /// Projects the casters along the sun (unit vector towards it) and bins them. The
  /// caster list must outlive the scene.
  static std::shared_ptr<ShadowScene> Make(const World& world, const std::vector<Caster>& casters,
                                           const Eigen::Vector3d& towards_sun);
  /// Light-plane basis of a sun direction (e1 horizontal).
  static void basis(const Eigen::Vector3d& L, Eigen::Vector3d& e1, Eigen::Vector3d& e2);
  /// The grid cell of light-plane point (a, b); -1 when no caster projects there.
  int cell_at(double a, double b) const {
    if (grid.nx == 0) return -1;
    const double fa = (a - grid.a0) / grid.cell, fb = (b - grid.b0) / grid.cell;
    if (!(fa >= 0 && fb >= 0 && fa < grid.nx && fb < grid.ny)) return -1;
    const int c = static_cast<int>(fb) * grid.nx + static_cast<int>(fa);
    return grid.start[c] < grid.start[c + 1] ? c : -1;
  }
  /// Lowers `vis` (share of the sun disc seen, 1 = lit) for the world point P in cell
  /// cell_at(a, b), with light-plane coordinates (a, b) and depth d = L . P, filtered over
  /// `footprint` metres of the light plane; caster `own` (the receiving solid) is skipped.
  void visibility(int cell, const Eigen::Vector3d& P, double a, double b, double d, double footprint, int own, float& vis) const;
};

/// Half-width cap of the shadow-edge filter (metres in the light plane); casters are binned
/// with this margin, so wider footprints (distant, grazing surfaces) are filtered at this width.
constexpr double kShadowFilterHalfCap = 0.4;
/// Angular radius of the sun (radians): penumbra width = 2 tan(r) x distance to the caster.
constexpr double kSunAngularRadius = 0.00466;

// ---- rendering -------------------------------------------------------------------------------
struct LightState {
  double gain = 1, gamma = 1, ambient = 0.6;
  Eigen::Vector3d sun_dir = Eigen::Vector3d(0, -1, 0);  // towards the sun (world, y down)
  /// Cast shadows (null: none): the static casters seen from sun_dir, and the share of the
  /// sun they take where they cover it fully (1; less while loop-mode laps with and without
  /// shadows blend, so that shadows fade in and out).
  std::shared_ptr<const ShadowScene> shadows;
  double shadow_weight = 1;
};

struct ObjectInstance {
  int id;
  Eigen::Matrix3d R;  // object-to-world
  Eigen::Vector3d t;
  int model;
};

struct RenderInput {
  const World* world = nullptr;
  CameraIntrinsics K;
  Pose pose;  // camera to world
  std::vector<ObjectInstance> objects;
  LightState light;
  double noise_sigma = 0;
  std::uint64_t noise_key = 0;
};

RenderedFrame render(const RenderInput& in);

}  // namespace changedet::sim::detail
