// changedet::sim — a ground-truthed street-scene simulator.
//
// A procedural town (a road loop with straights and 60-120 degree corners, textured
// facades, shop fronts, walls, poles, trees, parked and moving cars, pedestrians) is
// rendered by a software rasterizer (z-buffer, perspective-correct mip-mapped texture
// sampling) from a car-mounted pinhole camera. Every frame comes with its exact pose,
// depth, per-pixel object ids and per-object visible boxes and occlusion; tasks.json
// lists queries and their change boxes (INTERFACES.md). See docs/sim.md.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "changedet/core.hpp"

namespace changedet::sim {

/// Lighting of one traversal (or one lap in loop mode; laps blend smoothly).
struct Lighting {
  double gain = 1.0;               ///< multiplies the radiance before the tone curve
  double gamma = 1.0;              ///< output = 255 * (v / 255)^(1 / gamma)
  double sun_azimuth_deg = 35;     ///< sun heading in the ground plane (0 = world +z, 90 = +x)
  double sun_elevation_deg = 40;   ///< above the horizon
  double ambient = 0.6;            ///< share of the light that is not direct sun (0..1)
  /// Cast sun shadows: every solid (buildings, walls, poles, signs, trees with their foliage,
  /// kerbs, parked and moving cars, pedestrians) shadows every surface; shadowed points get
  /// only the ambient share. Soft edges (sun disc penumbra, filtered over the pixel footprint).
  /// Ground truth (depth, ids, boxes) does not depend on it.
  bool shadows = false;

  void check() const;
};

enum class Mode {
  Loop,  ///< one long sequence that drives the loop repeatedly; queries come from later laps
  Pair   ///< a map traversal (images/) and a separate query traversal (query/) of the route
};

struct Options {
  Mode mode = Mode::Loop;
  int frames = 3000;              ///< frames per traversal
  std::uint64_t seed = 1;         ///< the world, objects, jitter and noise all follow from it
  int width = 1024, height = 768;
  double fx = 795, fy = 795;
  double cx = -1, cy = -1;        ///< < 0: the image centre (width / 2, height / 2)
  double fps = 20;                ///< frame rate, Hz
  double speed = 9.0;             ///< cruise speed on straights, m/s (slower in corners)
  double camera_height = 1.65;    ///< metres above the road
  double pitch_jitter_deg = 0.3;  ///< amplitude of the smooth pitch wobble
  double roll_jitter_deg = 0.2;
  double lateral_jitter = 0.15;   ///< metres
  double noise_sigma = 1.0;       ///< sensor noise, grey levels (deterministic per frame)
  /// Per traversal (pair: [map, query]) or per lap (loop; used cyclically). Empty: the
  /// built-in default_lighting() (clear day with shadows, overcast without, noon, evening).
  std::vector<Lighting> lighting;
  int parked_cars = 60;           ///< parking slots along the kerbs
  double parked_presence = 0.6;   ///< probability a slot is occupied during one visit
  int moving_cars = 10;           ///< oncoming cars driving the loop
  int pedestrians = 40;           ///< walkers on the sidewalks
  // Tasks (tasks.json)
  int exclusion = 400;            ///< loop mode: map frames within this many frames of the query are left out
  int task_step = 20;             ///< minimum frame spacing between two queries
  double max_occlusion = 0.5;     ///< a change box's object is at most this much hidden
  double min_box_fraction = 0.0004;  ///< a change box covers at least this share of the image
  double min_box_coverage = 0.5;  ///< the object's visible pixels fill at least this share of its box
  double reference_radius = 12;   ///< metres: map frames this close to the query (same heading) show "that place"
  // Output
  std::string image_format = "png";  ///< "png" or "jpg"
  int jpeg_quality = 92;
  int png_compression = 1;        ///< zlib level for PNG (1 = fast)

  /// Throws std::invalid_argument naming the first bad field.
  void check() const;
};

/// One object as seen in one frame.
struct ObjectView {
  int id = 0;                 ///< stable across frames and traversals
  std::string class_name;     ///< "car", "parked_car", "pedestrian"
  Box box;                    ///< bounding box of the object's visible pixels
  Box full_box;               ///< its whole projection (ignoring occluders), clipped to the image
  bool dynamic = false;       ///< moves in the world
  double occlusion = 0;       ///< share of its in-image projection hidden by nearer geometry
  int pixels = 0;             ///< visible pixels
  double distance = 0;        ///< metres from the camera centre
};

struct RenderedFrame {
  cv::Mat image;        ///< CV_8UC3 BGR
  cv::Mat depth;        ///< CV_32F, z in metres along the optical axis; +inf for sky
  cv::Mat object_ids;   ///< CV_32S, object id per pixel, -1 where no object
  cv::Mat surface_ids;  ///< CV_32S, world surface (quad) id per pixel, -1 for sky
  std::vector<ObjectView> objects;  ///< every object with at least one visible pixel
  Pose pose;            ///< camera-to-world
  double time = 0;      ///< seconds in world time
};

/// A world surface: a planar parallelogram corner, corner + U, corner + U + V, corner + V.
struct Surface {
  int id = 0;
  std::string kind;   ///< "facade", "building_side", "wall", "road", "sidewalk", "ground", "pole", "tree", "object", ...
  int owner = -1;     ///< building index, or object id for kind "object"
  Eigen::Vector3d corner, U, V;
};

/// One evaluation task (INTERFACES.md tasks.json).
struct Task {
  std::string query;             ///< path relative to the dataset folder
  int query_traversal = 0;       ///< 0 (loop / map) or 1 (pair-mode query traversal)
  int query_index = 0;           ///< frame index within its traversal
  int query_frame = 0;           ///< its place along the map sequence (loop: itself; pair: nearest map frame)
  Pose query_pose;
  std::vector<Box> changes;
  std::vector<int> change_ids;
  std::vector<std::string> change_classes;
  std::vector<int> reference_frames;  ///< map frames that show the query's place
};

struct SimulationStats {
  int traversals = 0;
  int frames = 0;             ///< images written (all traversals)
  int tasks = 0;
  int change_boxes = 0;
  int loop_closures = 0;      ///< loop mode: frames that revisit a place seen > exclusion frames before
  double route_length = 0;    ///< metres, one lap
  double path_length = 0;     ///< metres driven in traversal 0
  double seconds = 0;         ///< wall time of write()
  double render_ms = 0;       ///< mean render time per frame
  std::uint64_t bytes = 0;    ///< bytes written
};

class Simulator {
 public:
  explicit Simulator(const Options& options = Options());
  ~Simulator();
  Simulator(Simulator&&) noexcept;
  Simulator& operator=(Simulator&&) noexcept;

  const Options& options() const;
  CameraIntrinsics intrinsics() const;
  int traversals() const;                  ///< 1 (loop) or 2 (pair)
  int frame_count() const;                 ///< per traversal
  double route_length() const;             ///< one lap of the loop, metres
  Pose pose(int traversal, int frame) const;
  double time(int traversal, int frame) const;
  Lighting lighting(int traversal, int frame) const;

  /// Renders one frame (thread-safe; rows are rendered in parallel bands).
  RenderedFrame render(int traversal, int frame) const;
  /// Renders with an arbitrary pose and time (objects at their places at that time).
  RenderedFrame render_at(const Pose& camera_to_world, double time, int traversal) const;

  const std::vector<Surface>& surfaces() const;
  /// World position of an object at a time (nullopt when it is absent then).
  std::optional<Eigen::Vector3d> object_position(int id, double time, int traversal) const;

  /// The tasks, given every frame's object views (views[traversal][frame]).
  std::vector<Task> make_tasks(const std::vector<std::vector<std::vector<ObjectView>>>& views) const;

  /// Writes the dataset folder (INTERFACES.md): images/, poses.txt, calib.txt,
  /// objects.json, tasks.json, and in pair mode query/ and query_poses.txt.
  /// progress(done, total) is called from the calling thread.
  SimulationStats write(const std::string& dir,
                        const std::function<void(std::size_t, std::size_t)>& progress = {}) const;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

/// Convenience: Simulator(options).write(dir).
SimulationStats simulate(const Options& options, const std::string& dir,
                         const std::function<void(std::size_t, std::size_t)>& progress = {});

/// The built-in lighting cycle used when Options::lighting is empty: a clear day (sun at
/// azimuth 35, elevation 40, shadows), an overcast darker day (ambient 0.8, no shadows), a
/// bright noon (elevation 60, shadows) and an evening (elevation 12, long shadows). Pair
/// mode uses the first two (map: clear day, query: overcast).
std::vector<Lighting> default_lighting();

Mode mode_from_string(const std::string& s);  ///< "loop" or "pair"; throws otherwise
std::string to_string(Mode m);

}  // namespace changedet::sim
