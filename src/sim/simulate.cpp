// The Simulator: ego trajectories (speed profile, jitter), object schedules, lighting per
// traversal, tasks with change boxes, and the dataset writer.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <mutex>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <opencv2/imgcodecs.hpp>

#include "changedet/sim.hpp"
#include "internal.hpp"

namespace fs = std::filesystem;

namespace changedet::sim {

using namespace detail;

namespace {
constexpr double kPi = 3.14159265358979323846;
constexpr double kQueryTimeOffset = 5000.0;  // pair mode: the query traversal's world time origin (s)

double rad(double d) { return d * kPi / 180.0; }

Eigen::Matrix3d rot_y(double a) {
  Eigen::Matrix3d R;
  R << std::cos(a), 0, std::sin(a), 0, 1, 0, -std::sin(a), 0, std::cos(a);
  return R;
}
Eigen::Matrix3d rot_x(double a) {
  Eigen::Matrix3d R;
  R << 1, 0, 0, 0, std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a);
  return R;
}
Eigen::Matrix3d rot_z(double a) {
  Eigen::Matrix3d R;
  R << std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1;
  return R;
}

Json box_json(const Box& b) {
  return Json(std::vector<double>{std::round(b.x0), std::round(b.y0), std::round(b.x1), std::round(b.y1)});
}

const char* class_name(ObjectClass c) {
  switch (c) {
    case ObjectClass::ParkedCar: return "parked_car";
    case ObjectClass::MovingCar: return "car";
    case ObjectClass::Pedestrian: return "pedestrian";
  }
  return "object";
}

}  // namespace

std::vector<Lighting> default_lighting() {
  std::vector<Lighting> l(4);
  l[0] = Lighting{};  // clear day, with cast shadows
  l[0].shadows = true;
  l[1].gain = 0.72;   // overcast, flatter and darker, sun from the other side; no cast shadows
  l[1].gamma = 1.1;
  l[1].sun_azimuth_deg = 210;
  l[1].sun_elevation_deg = 25;
  l[1].ambient = 0.8;
  l[2].gain = 1.12;  // bright noon, short shadows
  l[2].gamma = 0.92;
  l[2].sun_azimuth_deg = 120;
  l[2].sun_elevation_deg = 60;
  l[2].ambient = 0.5;
  l[2].shadows = true;
  l[3].gain = 0.7;  // evening, low sun: long shadows fill most of the streets
  l[3].gamma = 1.3;
  l[3].sun_azimuth_deg = 290;
  l[3].sun_elevation_deg = 12;
  l[3].ambient = 0.65;
  l[3].shadows = true;
  return l;
}

void Lighting::check() const {
  CHANGEDET_CHECK(std::isfinite(gain) && gain > 0 && gain <= 10, "Lighting.gain must be in (0, 10], got " << gain);
  CHANGEDET_CHECK(std::isfinite(gamma) && gamma >= 0.2 && gamma <= 5, "Lighting.gamma must be in [0.2, 5], got " << gamma);
  CHANGEDET_CHECK(std::isfinite(sun_azimuth_deg), "Lighting.sun_azimuth_deg must be finite");
  CHANGEDET_CHECK(std::isfinite(sun_elevation_deg) && sun_elevation_deg >= 0 && sun_elevation_deg <= 90,
                  "Lighting.sun_elevation_deg must be in [0, 90], got " << sun_elevation_deg);
  CHANGEDET_CHECK(std::isfinite(ambient) && ambient >= 0 && ambient <= 1, "Lighting.ambient must be in [0, 1], got " << ambient);
}

void Options::check() const {
  CHANGEDET_CHECK(frames >= 1 && frames <= 1000000, "sim Options.frames must be in [1, 1000000], got " << frames);
  CHANGEDET_CHECK(width >= 16 && width <= 8192 && height >= 16 && height <= 8192,
                  "sim Options: image size must be within 16..8192, got " << width << "x" << height);
  CHANGEDET_CHECK(std::isfinite(fx) && fx > 0 && std::isfinite(fy) && fy > 0, "sim Options: fx, fy must be > 0, got " << fx << ", " << fy);
  CHANGEDET_CHECK(std::isfinite(cx) && std::isfinite(cy), "sim Options: cx, cy must be finite");
  CHANGEDET_CHECK(std::isfinite(fps) && fps > 0 && fps <= 1000, "sim Options.fps must be in (0, 1000], got " << fps);
  CHANGEDET_CHECK(std::isfinite(speed) && speed > 0 && speed <= 40, "sim Options.speed must be in (0, 40] m/s, got " << speed);
  CHANGEDET_CHECK(std::isfinite(camera_height) && camera_height >= 0.3 && camera_height <= 5,
                  "sim Options.camera_height must be in [0.3, 5] m, got " << camera_height);
  CHANGEDET_CHECK(std::isfinite(pitch_jitter_deg) && pitch_jitter_deg >= 0 && pitch_jitter_deg <= 10,
                  "sim Options.pitch_jitter_deg must be in [0, 10], got " << pitch_jitter_deg);
  CHANGEDET_CHECK(std::isfinite(roll_jitter_deg) && roll_jitter_deg >= 0 && roll_jitter_deg <= 10,
                  "sim Options.roll_jitter_deg must be in [0, 10], got " << roll_jitter_deg);
  CHANGEDET_CHECK(std::isfinite(lateral_jitter) && lateral_jitter >= 0 && lateral_jitter <= 1,
                  "sim Options.lateral_jitter must be in [0, 1] m, got " << lateral_jitter);
  CHANGEDET_CHECK(std::isfinite(noise_sigma) && noise_sigma >= 0 && noise_sigma <= 50,
                  "sim Options.noise_sigma must be in [0, 50], got " << noise_sigma);
  for (const auto& l : lighting) l.check();
  CHANGEDET_CHECK(parked_cars >= 0 && parked_cars <= 10000, "sim Options.parked_cars must be in [0, 10000], got " << parked_cars);
  CHANGEDET_CHECK(parked_presence >= 0 && parked_presence <= 1, "sim Options.parked_presence must be in [0, 1], got " << parked_presence);
  CHANGEDET_CHECK(moving_cars >= 0 && moving_cars <= 1000, "sim Options.moving_cars must be in [0, 1000], got " << moving_cars);
  CHANGEDET_CHECK(pedestrians >= 0 && pedestrians <= 10000, "sim Options.pedestrians must be in [0, 10000], got " << pedestrians);
  CHANGEDET_CHECK(exclusion >= 0, "sim Options.exclusion must be >= 0, got " << exclusion);
  CHANGEDET_CHECK(task_step >= 1, "sim Options.task_step must be >= 1, got " << task_step);
  CHANGEDET_CHECK(max_occlusion >= 0 && max_occlusion <= 1, "sim Options.max_occlusion must be in [0, 1], got " << max_occlusion);
  CHANGEDET_CHECK(min_box_fraction >= 0 && min_box_fraction < 1, "sim Options.min_box_fraction must be in [0, 1), got " << min_box_fraction);
  CHANGEDET_CHECK(min_box_coverage >= 0 && min_box_coverage <= 1, "sim Options.min_box_coverage must be in [0, 1], got " << min_box_coverage);
  CHANGEDET_CHECK(std::isfinite(reference_radius) && reference_radius > 0, "sim Options.reference_radius must be > 0, got " << reference_radius);
  CHANGEDET_CHECK(image_format == "png" || image_format == "jpg", "sim Options.image_format must be 'png' or 'jpg', got '" << image_format << "'");
  CHANGEDET_CHECK(jpeg_quality >= 1 && jpeg_quality <= 100, "sim Options.jpeg_quality must be in [1, 100], got " << jpeg_quality);
  CHANGEDET_CHECK(png_compression >= 0 && png_compression <= 9, "sim Options.png_compression must be in [0, 9], got " << png_compression);
}

Mode mode_from_string(const std::string& s) {
  if (s == "loop") return Mode::Loop;
  if (s == "pair") return Mode::Pair;
  throw std::invalid_argument("sim mode must be 'loop' or 'pair', got '" + s + "'");
}
std::string to_string(Mode m) { return m == Mode::Loop ? "loop" : "pair"; }

// ---------------------------------------------------------------------------------------

struct Simulator::Impl {
  Options o;
  World world;
  CameraIntrinsics K;
  std::vector<Surface> surfaces;
  struct Traj {
    std::vector<double> s, t;
    std::vector<Pose> poses;
    double t0 = 0;
  };
  std::vector<Traj> traj;
  std::vector<Lighting> lights;
  // The static casters seen from each lighting's sun, built on first use (any thread).
  struct LazyScene {
    std::once_flag once;
    std::shared_ptr<const ShadowScene> scene;
  };
  std::unique_ptr<LazyScene[]> scenes;

  static Eigen::Vector3d towards_sun(const Lighting& l) {
    const double az = rad(l.sun_azimuth_deg), el = rad(l.sun_elevation_deg);
    return Eigen::Vector3d(std::cos(el) * std::sin(az), -std::sin(el), std::cos(el) * std::cos(az));
  }

  std::shared_ptr<const ShadowScene> shadow_scene(std::size_t k) const {
    LazyScene& ls = scenes[k];
    std::call_once(ls.once, [&] { ls.scene = ShadowScene::Make(world, world.casters, towards_sun(lights[k])); });
    return ls.scene;
  }

  double lateral_of(int trav, double t) const {
    const std::uint64_t k = hash_combine(o.seed, 0x1A7ull + trav);
    const double p1 = hash01(k) * 6.283, p2 = hash01(k + 1) * 6.283, p3 = hash01(k + 2) * 6.283;
    const double slow = 0.25 * std::sin(2 * kPi * t / 37.0 + p1);
    const double fast = o.lateral_jitter * (0.6 * std::sin(2 * kPi * 0.23 * t + p2) + 0.4 * std::sin(2 * kPi * 0.61 * t + p3));
    return world.lane_offset + slow + fast + (trav == 1 ? 0.2 : 0.0);
  }

  void build_trajectories() {
    const double L = world.route.length, ds = 0.25;
    const int n = static_cast<int>(std::ceil(L / ds));
    std::vector<double> v(n);
    const double a_lat = 2.0, a_acc = 1.0, a_dec = 1.6;
    for (int i = 0; i < n; ++i) {
      const double k = std::abs(world.route.curvature(i * ds));
      v[i] = k > 0 ? std::min(o.speed, std::sqrt(a_lat / k)) : o.speed;
    }
    for (int pass = 0; pass < 2; ++pass)
      for (int i = 0; i < n; ++i) {
        const int j = (i + 1) % n;
        v[j] = std::min(v[j], std::sqrt(v[i] * v[i] + 2 * a_acc * ds));
      }
    for (int pass = 0; pass < 2; ++pass)
      for (int i = n - 1; i >= 0; --i) {
        const int j = (i + 1) % n;
        v[i] = std::min(v[i], std::sqrt(v[j] * v[j] + 2 * a_dec * ds));
      }
    auto speed_at = [&](double s) {
      double f = std::fmod(s, L);
      if (f < 0) f += L;
      const double x = f / ds;
      const int i = static_cast<int>(x) % n;
      const double a = x - std::floor(x);
      return v[i] * (1 - a) + v[(i + 1) % n] * a;
    };
    const int ntrav = o.mode == Mode::Loop ? 1 : 2;
    const double dt = 1.0 / o.fps;
    traj.assign(ntrav, Traj{});
    for (int tr = 0; tr < ntrav; ++tr) {
      Traj& T = traj[tr];
      T.t0 = tr == 0 ? 0.0 : kQueryTimeOffset;
      double s = tr == 0 ? 0.0 : 0.17;  // the query traversal starts between map frames
      const std::uint64_t k = hash_combine(o.seed, 0x9E7ull + tr);
      const double pp1 = hash01(k) * 6.283, pp2 = hash01(k + 1) * 6.283, pr1 = hash01(k + 2) * 6.283,
                   pr2 = hash01(k + 3) * 6.283, ph = hash01(k + 4) * 6.283;
      for (int f = 0; f < o.frames; ++f) {
        const double t = f * dt;
        T.s.push_back(s);
        T.t.push_back(T.t0 + t);
        // pose
        const double tw = T.t0 + t;
        double x, z, h;
        const double lat = lateral_of(tr, tw);
        world.route.eval(s, lat, x, z, h);
        // yaw from the lateral drift: dlat/ds
        const double vv = std::max(0.5, speed_at(s));
        const double dlat = (lateral_of(tr, tw + 0.05) - lateral_of(tr, tw - 0.05)) / 0.1 / vv;
        const double yaw = h - std::atan(dlat);  // lateral to the right = +; moving right turns the heading right
        const double pitch = rad(o.pitch_jitter_deg) * (0.7 * std::sin(2 * kPi * 0.5 * tw + pp1) + 0.3 * std::sin(2 * kPi * 1.3 * tw + pp2));
        const double roll = rad(o.roll_jitter_deg) * (0.7 * std::sin(2 * kPi * 0.4 * tw + pr1) + 0.3 * std::sin(2 * kPi * 1.1 * tw + pr2));
        const double dh = 0.01 * std::sin(2 * kPi * 0.8 * tw + ph);
        Pose P;
        P.R = rot_y(yaw) * rot_x(pitch) * rot_z(roll);
        P.t = Eigen::Vector3d(x, world.ground_y - o.camera_height + dh, z);
        T.poses.push_back(P);
        // advance (midpoint rule)
        const double v1 = speed_at(s);
        const double v2 = speed_at(s + 0.5 * v1 * dt);
        s += v2 * dt;
      }
    }
  }

  /// Ego arc length at a world time within traversal tr (extrapolated at cruise speed).
  double ego_s(int tr, double t) const {
    const Traj& T = traj[tr];
    const double dt = 1.0 / o.fps;
    const double f = (t - T.t0) / dt;
    if (f <= 0) return T.s.front() + (t - T.t0) * o.speed;
    const int i = static_cast<int>(f);
    if (i >= static_cast<int>(T.s.size()) - 1) return T.s.back() + (t - T.t.back()) * o.speed;
    const double a = f - i;
    return T.s[i] * (1 - a) + T.s[i + 1] * a;
  }

  bool present(const Object& ob, double t, int tr) const {
    if (ob.cls != ObjectClass::ParkedCar) return true;
    const double L = world.route.length;
    // The slot's state changes while the ego is half a lap away from it.
    const long long epoch = static_cast<long long>(std::floor((ego_s(tr, t) - ob.s0) / L + 0.5)) + 1000LL * tr;
    return hash01(hash_combine(ob.key, static_cast<std::uint64_t>(epoch + 4096))) < ob.presence;
  }

  /// Object placement at time t: world position (ground point) and heading.
  void place(const Object& ob, double t, Eigen::Vector3d& pos, double& heading) const {
    double s = ob.s0 + ob.velocity * t;
    double x, z, h;
    world.route.eval(s, ob.lateral, x, z, h);
    heading = ob.reverse_heading ? h + kPi : h;
    const double y = ob.cls == ObjectClass::Pedestrian ? world.ground_y - 0.12 : world.ground_y;
    pos = Eigen::Vector3d(x, y, z);
  }

  std::vector<ObjectInstance> instances(double t, int tr, const Eigen::Vector3d& cam) const {
    std::vector<ObjectInstance> out;
    for (const Object& ob : world.objects) {
      if (!present(ob, t, tr)) continue;
      Eigen::Vector3d p;
      double h;
      place(ob, t, p, h);
      if ((p - cam).norm() > 250) continue;  // too far to cover a pixel reliably; saves time
      out.push_back({ob.id, rot_y(h), p, ob.model});
    }
    return out;
  }

  /// The lighting of a frame: pair mode: its traversal's; loop mode: its lap's, blended
  /// into the next lap's over the last 15 % of the lap. a, b: indices into lights; w: weight of b.
  void lap_blend(int tr, int frame, std::size_t& a, std::size_t& b, double& w) const {
    if (o.mode == Mode::Pair) {
      a = b = std::min<std::size_t>(tr, lights.size() - 1) % lights.size();
      w = 0;
      return;
    }
    const double lap = traj[0].s[frame] / world.route.length;
    const int k = static_cast<int>(std::floor(lap));
    const double frac = lap - k;
    a = static_cast<std::size_t>(k) % lights.size();
    b = static_cast<std::size_t>(k + 1) % lights.size();
    w = std::clamp((frac - 0.85) / 0.15, 0.0, 1.0);
    w = w * w * (3 - 2 * w);
  }

  Lighting lighting_at(int tr, int frame) const {
    std::size_t ia, ib;
    double w;
    lap_blend(tr, frame, ia, ib, w);
    const Lighting& a = lights[ia];
    const Lighting& b = lights[ib];
    Lighting l;
    l.gain = a.gain + w * (b.gain - a.gain);
    l.gamma = a.gamma + w * (b.gamma - a.gamma);
    l.sun_azimuth_deg = a.sun_azimuth_deg + w * (b.sun_azimuth_deg - a.sun_azimuth_deg);
    l.sun_elevation_deg = a.sun_elevation_deg + w * (b.sun_elevation_deg - a.sun_elevation_deg);
    l.ambient = a.ambient + w * (b.ambient - a.ambient);
    l.shadows = w < 0.5 ? a.shadows : b.shadows;  // the nearer lap's (the renderer cross-fades them)
    return l;
  }

  LightState light_state(int tr, int frame) const {
    const Lighting l = lighting_at(tr, frame);
    LightState s;
    s.gain = l.gain;
    s.gamma = l.gamma;
    s.ambient = l.ambient;
    s.sun_dir = towards_sun(l);
    // Shadows from the (blended) sun; while a lap with shadows blends into one without (or
    // back), weighted, so that they fade instead of jumping. The static casters' scene of each
    // lighting is built once; in blends the sun moves every frame, and the scene (< 1 ms) is
    // built for the frame.
    std::size_t ia, ib;
    double w;
    lap_blend(tr, frame, ia, ib, w);
    const double share = (lights[ia].shadows ? 1 - w : 0.0) + (lights[ib].shadows ? w : 0.0);
    if (share > 0) {
      if (w <= 0)
        s.shadows = shadow_scene(ia);
      else if (w >= 1)
        s.shadows = shadow_scene(ib);
      else
        s.shadows = ShadowScene::Make(world, world.casters, s.sun_dir);
      s.shadow_weight = share;
    }
    return s;
  }

  RenderedFrame render_full(const Pose& pose, double t, int tr, const LightState& light, std::uint64_t noise_key) const {
    RenderInput in;
    in.world = &world;
    in.K = K;
    in.pose = pose;
    in.objects = instances(t, tr, pose.t);
    in.light = light;
    in.noise_sigma = o.noise_sigma;
    in.noise_key = noise_key;
    RenderedFrame f = detail::render(in);
    f.time = t;
    for (ObjectView& v : f.objects) {
      const Object& ob = world.objects[v.id];
      v.class_name = class_name(ob.cls);
      v.dynamic = ob.cls != ObjectClass::ParkedCar;
    }
    return f;
  }
};

Simulator::Simulator(const Options& options) : impl_(std::make_unique<Impl>()) {
  options.check();
  Impl& m = *impl_;
  m.o = options;
  m.K = CameraIntrinsics(options.fx, options.fy, options.cx < 0 ? options.width / 2.0 : options.cx,
                         options.cy < 0 ? options.height / 2.0 : options.cy, options.width, options.height);
  m.world = World::Generate(options);
  m.lights = options.lighting.empty() ? default_lighting() : options.lighting;
  m.scenes = std::make_unique<Impl::LazyScene[]>(m.lights.size());
  m.build_trajectories();
  for (const Quad& q : m.world.quads) {
    Surface s;
    s.id = q.surface;
    s.kind = surface_kind_name(q.kind);
    s.owner = q.owner;
    s.corner = q.O;
    s.U = q.U;
    s.V = q.V;
    m.surfaces.push_back(s);
  }
}

Simulator::~Simulator() = default;
Simulator::Simulator(Simulator&&) noexcept = default;
Simulator& Simulator::operator=(Simulator&&) noexcept = default;

const Options& Simulator::options() const { return impl_->o; }
CameraIntrinsics Simulator::intrinsics() const { return impl_->K; }
int Simulator::traversals() const { return static_cast<int>(impl_->traj.size()); }
int Simulator::frame_count() const { return impl_->o.frames; }
double Simulator::route_length() const { return impl_->world.route.length; }
const std::vector<Surface>& Simulator::surfaces() const { return impl_->surfaces; }

static void check_frame(const Simulator& s, int traversal, int frame) {
  CHANGEDET_CHECK(traversal >= 0 && traversal < s.traversals(),
                  "sim: traversal " << traversal << " out of range (" << s.traversals() << " traversals)");
  CHANGEDET_CHECK(frame >= 0 && frame < s.frame_count(), "sim: frame " << frame << " out of range (" << s.frame_count() << " frames)");
}

Pose Simulator::pose(int traversal, int frame) const {
  check_frame(*this, traversal, frame);
  return impl_->traj[traversal].poses[frame];
}
double Simulator::time(int traversal, int frame) const {
  check_frame(*this, traversal, frame);
  return impl_->traj[traversal].t[frame];
}
Lighting Simulator::lighting(int traversal, int frame) const {
  check_frame(*this, traversal, frame);
  return impl_->lighting_at(traversal, frame);
}

RenderedFrame Simulator::render(int traversal, int frame) const {
  check_frame(*this, traversal, frame);
  const Impl& m = *impl_;
  return m.render_full(m.traj[traversal].poses[frame], m.traj[traversal].t[frame], traversal, m.light_state(traversal, frame),
                       hash_combine(m.o.seed, static_cast<std::uint64_t>(traversal) * 1000003ull + static_cast<std::uint64_t>(frame)));
}

RenderedFrame Simulator::render_at(const Pose& pose, double t, int traversal) const {
  CHANGEDET_CHECK(pose.finite(), "sim render_at: pose has non-finite values");
  CHANGEDET_CHECK(std::isfinite(t), "sim render_at: time must be finite");
  CHANGEDET_CHECK(traversal >= 0 && traversal < traversals(), "sim render_at: traversal " << traversal << " out of range");
  const Impl& m = *impl_;
  const int nearest = std::clamp(static_cast<int>(std::lround((t - m.traj[traversal].t0) * m.o.fps)), 0, m.o.frames - 1);
  return m.render_full(pose, t, traversal, m.light_state(traversal, nearest), hash_combine(m.o.seed, std::hash<double>()(t)));
}

std::optional<Eigen::Vector3d> Simulator::object_position(int id, double t, int traversal) const {
  const Impl& m = *impl_;
  CHANGEDET_CHECK(id >= 0 && id < static_cast<int>(m.world.objects.size()), "sim object_position: no object with id " << id);
  CHANGEDET_CHECK(traversal >= 0 && traversal < traversals(), "sim object_position: traversal " << traversal << " out of range");
  const Object& ob = m.world.objects[id];
  if (!m.present(ob, t, traversal)) return std::nullopt;
  Eigen::Vector3d p;
  double h;
  m.place(ob, t, p, h);
  return p;
}

std::vector<Task> Simulator::make_tasks(const std::vector<std::vector<std::vector<ObjectView>>>& views) const {
  const Impl& m = *impl_;
  const Options& o = m.o;
  CHANGEDET_CHECK(static_cast<int>(views.size()) == traversals(), "sim make_tasks: expected views of " << traversals() << " traversals");
  for (const auto& v : views) CHANGEDET_CHECK(static_cast<int>(v.size()) == o.frames, "sim make_tasks: expected views of " << o.frames << " frames");
  const int qtr = o.mode == Mode::Loop ? 0 : 1;
  const auto& map_poses = m.traj[0].poses;
  const auto& q_poses = m.traj[qtr].poses;
  const double img_area = static_cast<double>(o.width) * o.height;
  auto heading_dir = [](const Pose& p) { return Eigen::Vector3d(p.R(0, 2), 0, p.R(2, 2)).normalized(); };
  std::vector<Task> tasks;
  int last = -1000000;
  for (int q = 0; q < o.frames; ++q) {
    if (q - last < o.task_step) continue;
    const Pose& qp = q_poses[q];
    const Eigen::Vector3d qd = heading_dir(qp);
    std::vector<int> refs;
    int nearest = -1;
    double nearest_d = 1e18;
    for (int r = 0; r < o.frames; ++r) {
      // loop mode: the query revisits a place seen more than `exclusion` frames before
      if (o.mode == Mode::Loop && r >= q - o.exclusion) break;
      const double d = (map_poses[r].t - qp.t).norm();
      if (d > o.reference_radius) continue;
      if (heading_dir(map_poses[r]).dot(qd) < std::cos(rad(30))) continue;
      refs.push_back(r);
      if (d < nearest_d) {
        nearest_d = d;
        nearest = r;
      }
    }
    if (refs.empty()) continue;
    Task t;
    t.query_traversal = qtr;
    t.query_index = q;
    t.query_frame = o.mode == Mode::Loop ? q : nearest;
    t.query_pose = qp;
    const double tq = m.traj[qtr].t[q];
    for (const ObjectView& v : views[qtr][q]) {
      if (v.occlusion > o.max_occlusion) continue;
      if (v.box.area() < o.min_box_fraction * img_area) continue;
      if (v.pixels < o.min_box_coverage * v.box.area()) continue;
      const Object& ob = m.world.objects[v.id];
      Eigen::Vector3d pq;
      double hq;
      m.place(ob, tq, pq, hq);
      bool shown = false;
      for (int r : refs) {
        const double tr = m.traj[0].t[r];
        if (!m.present(ob, tr, 0)) continue;
        Eigen::Vector3d pr;
        double hr;
        m.place(ob, tr, pr, hr);
        if ((pr - pq).norm() < 1.5) {
          shown = true;
          break;
        }
      }
      if (shown) continue;
      t.changes.push_back(v.box);
      t.change_ids.push_back(v.id);
      t.change_classes.push_back(v.class_name);
    }
    if (t.changes.empty()) continue;
    // Keep the reference list compact: the nearest frame of each pass (runs of consecutive frames).
    std::vector<int> compact;
    for (std::size_t i = 0; i < refs.size();) {
      std::size_t j = i;
      int best = refs[i];
      double bd = (map_poses[refs[i]].t - qp.t).norm();
      while (j + 1 < refs.size() && refs[j + 1] == refs[j] + 1) {
        ++j;
        const double d = (map_poses[refs[j]].t - qp.t).norm();
        if (d < bd) {
          bd = d;
          best = refs[j];
        }
      }
      compact.push_back(best);
      i = j + 1;
    }
    t.reference_frames = compact;
    char name[32];
    std::snprintf(name, sizeof name, "%06d.%s", q, o.image_format.c_str());
    t.query = (qtr == 0 ? std::string("images/") : std::string("query/")) + name;
    tasks.push_back(t);
    last = q;
  }
  return tasks;
}

SimulationStats Simulator::write(const std::string& dir, const std::function<void(std::size_t, std::size_t)>& progress) const {
  const auto t_start = std::chrono::steady_clock::now();
  const Impl& m = *impl_;
  const Options& o = m.o;
  CHANGEDET_CHECK(!dir.empty(), "sim write: output folder is empty");
  std::error_code ec;
  fs::create_directories(fs::path(dir) / "images", ec);
  CHANGEDET_IO_CHECK(!ec, dir << ": cannot create folder: " << ec.message());
  if (o.mode == Mode::Pair) {
    fs::create_directories(fs::path(dir) / "query", ec);
    CHANGEDET_IO_CHECK(!ec, dir << "/query: cannot create folder: " << ec.message());
  }
  const int ntrav = traversals();
  std::vector<std::vector<std::vector<ObjectView>>> views(ntrav, std::vector<std::vector<ObjectView>>(o.frames));
  std::vector<int> params;
  if (o.image_format == "png")
    params = {cv::IMWRITE_PNG_COMPRESSION, o.png_compression};
  else
    params = {cv::IMWRITE_JPEG_QUALITY, o.jpeg_quality};
  const std::size_t total = static_cast<std::size_t>(ntrav) * o.frames;
  std::atomic<std::uint64_t> bytes{0};
  std::atomic<long long> render_us{0};
  const int chunk = std::max(2, 2 * cv::getNumThreads());
  std::string error;
  for (std::size_t start = 0; start < total; start += chunk) {
    const std::size_t end = std::min(total, start + chunk);
    cv::parallel_for_(cv::Range(static_cast<int>(start), static_cast<int>(end)), [&](const cv::Range& r) {
      for (int i = r.start; i < r.end; ++i) {
        const int tr = i / o.frames, f = i % o.frames;
        const auto t0 = std::chrono::steady_clock::now();
        RenderedFrame rf = render(tr, f);
        render_us += std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::steady_clock::now() - t0).count();
        char name[32];
        std::snprintf(name, sizeof name, "%06d.%s", f, o.image_format.c_str());
        const fs::path file = fs::path(dir) / (tr == 0 ? "images" : "query") / name;
        std::vector<std::uint8_t> buf;
        if (!cv::imencode("." + o.image_format, rf.image, buf, params)) continue;
        std::ofstream out(file, std::ios::binary);
        out.write(reinterpret_cast<const char*>(buf.data()), static_cast<std::streamsize>(buf.size()));
        if (!out) continue;
        bytes += buf.size();
        views[tr][f] = std::move(rf.objects);
      }
    });
    // verify the chunk's files exist (writes inside the parallel loop cannot throw across threads)
    for (std::size_t i = start; i < end; ++i) {
      const int tr = static_cast<int>(i) / o.frames, f = static_cast<int>(i) % o.frames;
      char name[32];
      std::snprintf(name, sizeof name, "%06d.%s", f, o.image_format.c_str());
      const fs::path file = fs::path(dir) / (tr == 0 ? "images" : "query") / name;
      CHANGEDET_IO_CHECK(fs::is_regular_file(file, ec) && fs::file_size(file, ec) > 0, file.string() << ": cannot write image");
    }
    if (progress) progress(end, total);
  }
  // poses, calibration
  write_poses_file((fs::path(dir) / "poses.txt").string(), m.traj[0].poses);
  if (o.mode == Mode::Pair) write_poses_file((fs::path(dir) / "query_poses.txt").string(), m.traj[1].poses);
  {
    std::ostringstream c;
    c.precision(10);
    c << m.K.fx << " " << m.K.fy << " " << m.K.cx << " " << m.K.cy << "\n";
    const std::string s = c.str();
    write_file_atomically((fs::path(dir) / "calib.txt").string(), s.data(), s.size());
  }
  // objects.json
  {
    Json j = Json::object();
    j["format"] = "changedet-sim objects 1";
    j["width"] = o.width;
    j["height"] = o.height;
    for (int tr = 0; tr < ntrav; ++tr) {
      Json frames = Json::array();
      for (int f = 0; f < o.frames; ++f) {
        Json list = Json::array();
        for (const ObjectView& v : views[tr][f]) {
          Json ob = Json::object();
          ob["id"] = v.id;
          ob["class"] = v.class_name;
          ob["box"] = box_json(v.box);
          ob["dynamic"] = v.dynamic;
          ob["occlusion"] = std::round(v.occlusion * 1000) / 1000;
          ob["full_box"] = box_json(v.full_box);
          ob["pixels"] = v.pixels;
          ob["distance"] = std::round(v.distance * 100) / 100;
          list.push_back(ob);
        }
        frames.push_back(list);
      }
      j[tr == 0 ? "frames" : "query_frames"] = frames;
    }
    j.write_file((fs::path(dir) / "objects.json").string(), -1);
  }
  // tasks.json
  const std::vector<Task> tasks = make_tasks(views);
  int boxes = 0;
  {
    Json j = Json::object();
    j["exclusion"] = o.mode == Mode::Loop ? o.exclusion : 0;
    j["mode"] = to_string(o.mode);
    j["seed"] = static_cast<double>(o.seed);
    Json arr = Json::array();
    for (const Task& t : tasks) {
      Json tj = Json::object();
      tj["query"] = t.query;
      tj["query_frame"] = t.query_frame;
      const auto a = t.query_pose.to_row_major();
      tj["query_pose"] = std::vector<double>(a.begin(), a.end());
      Json ch = Json::array();
      for (const Box& b : t.changes) ch.push_back(box_json(b));
      tj["changes"] = ch;
      tj["change_ids"] = t.change_ids;
      tj["change_classes"] = t.change_classes;
      tj["reference_frames"] = t.reference_frames;
      arr.push_back(tj);
      boxes += static_cast<int>(t.changes.size());
    }
    j["tasks"] = arr;
    j.write_file((fs::path(dir) / "tasks.json").string(), 1);
  }
  SimulationStats st;
  st.traversals = ntrav;
  st.frames = static_cast<int>(total);
  st.tasks = static_cast<int>(tasks.size());
  st.change_boxes = boxes;
  st.route_length = m.world.route.length;
  for (int f = 1; f < o.frames; ++f) st.path_length += (m.traj[0].poses[f].t - m.traj[0].poses[f - 1].t).norm();
  if (o.mode == Mode::Loop) {
    // frames that come back within reference_radius of a frame more than `exclusion` frames before
    for (int q = o.exclusion + 1; q < o.frames; ++q) {
      for (int r = 0; r < q - o.exclusion; ++r)
        if ((m.traj[0].poses[r].t - m.traj[0].poses[q].t).norm() < o.reference_radius) {
          ++st.loop_closures;
          break;
        }
    }
  }
  st.bytes = bytes.load();
  st.render_ms = total > 0 ? render_us.load() / 1000.0 / total : 0;
  st.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  return st;
}

SimulationStats simulate(const Options& options, const std::string& dir, const std::function<void(std::size_t, std::size_t)>& progress) {
  return Simulator(options).write(dir, progress);
}

}  // namespace changedet::sim
