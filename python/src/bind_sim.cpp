// Python bindings of the street-scene simulator: changedet.sim.
#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/stl.h>

#include "changedet/sim.hpp"
#include "numpy_cv.hpp"
#include "progress.hpp"
#include "registry.hpp"

namespace py = pybind11;
using namespace changedet;

namespace {

py::dict frame_to_python(const sim::RenderedFrame& f) {
  py::dict d;
  d["image"] = python::mat_to_numpy(f.image);
  d["depth"] = python::mat_to_numpy(f.depth);
  d["object_ids"] = python::mat_to_numpy(f.object_ids);
  d["surface_ids"] = python::mat_to_numpy(f.surface_ids);
  d["objects"] = py::cast(f.objects);
  d["pose"] = py::cast(f.pose);
  d["time"] = f.time;
  return d;
}

}  // namespace

CHANGEDET_PYTHON_BINDINGS(10, sim) {
  py::module_ s = m.def_submodule("sim", "Ground-truthed street-scene simulator (see docs/sim.md).");

  py::class_<sim::Lighting>(s, "Lighting", "Lighting of one traversal (or one lap in loop mode; laps blend).")
      .def(py::init<>())
      .def(py::init([](double gain, double gamma, double az, double el, double ambient, bool shadows) {
             sim::Lighting l;
             l.gain = gain;
             l.gamma = gamma;
             l.sun_azimuth_deg = az;
             l.sun_elevation_deg = el;
             l.ambient = ambient;
             l.shadows = shadows;
             l.check();
             return l;
           }),
           py::arg("gain") = 1.0, py::arg("gamma") = 1.0, py::arg("sun_azimuth_deg") = 35.0,
           py::arg("sun_elevation_deg") = 40.0, py::arg("ambient") = 0.6, py::arg("shadows") = false)
      .def_readwrite("gain", &sim::Lighting::gain, "multiplies the radiance before the tone curve")
      .def_readwrite("gamma", &sim::Lighting::gamma, "output = 255 * (v / 255) ** (1 / gamma)")
      .def_readwrite("sun_azimuth_deg", &sim::Lighting::sun_azimuth_deg, "sun heading in the ground plane (0 = world +z, 90 = +x)")
      .def_readwrite("sun_elevation_deg", &sim::Lighting::sun_elevation_deg, "sun elevation above the horizon, 0..90")
      .def_readwrite("ambient", &sim::Lighting::ambient, "share of the light that is not direct sun, 0..1 (all a shadowed point gets)")
      .def_readwrite("shadows", &sim::Lighting::shadows,
                     "cast sun shadows from every solid (buildings, walls, poles, signs, trees, kerbs, cars, "
                     "pedestrians) onto every surface, with soft edges; ground truth does not change")
      .def("check", &sim::Lighting::check)
      .def("__repr__", [](const sim::Lighting& l) {
        return "Lighting(gain=" + std::to_string(l.gain) + ", gamma=" + std::to_string(l.gamma) +
               ", sun_azimuth_deg=" + std::to_string(l.sun_azimuth_deg) + ", sun_elevation_deg=" +
               std::to_string(l.sun_elevation_deg) + ", ambient=" + std::to_string(l.ambient) +
               ", shadows=" + (l.shadows ? "True" : "False") + ")";
      });
  s.def("default_lighting", &sim::default_lighting,
        "The built-in lighting cycle used when Options.lighting is empty: clear day (shadows), overcast (no "
        "shadows), noon (shadows), evening (low sun, shadows). Pair mode uses the first two.");

  py::class_<sim::Options>(s, "Options", "Simulator options; defaults: 1024x768, fx = fy = 795, 20 Hz, 9 m/s, loop mode.")
      .def(py::init<>())
      .def_property(
          "mode", [](const sim::Options& o) { return sim::to_string(o.mode); },
          [](sim::Options& o, const std::string& v) { o.mode = sim::mode_from_string(v); }, "'loop' or 'pair'")
      .def_readwrite("frames", &sim::Options::frames)
      .def_readwrite("seed", &sim::Options::seed)
      .def_readwrite("width", &sim::Options::width)
      .def_readwrite("height", &sim::Options::height)
      .def_readwrite("fx", &sim::Options::fx)
      .def_readwrite("fy", &sim::Options::fy)
      .def_readwrite("cx", &sim::Options::cx)
      .def_readwrite("cy", &sim::Options::cy)
      .def_readwrite("fps", &sim::Options::fps)
      .def_readwrite("speed", &sim::Options::speed)
      .def_readwrite("camera_height", &sim::Options::camera_height)
      .def_readwrite("pitch_jitter_deg", &sim::Options::pitch_jitter_deg)
      .def_readwrite("roll_jitter_deg", &sim::Options::roll_jitter_deg)
      .def_readwrite("lateral_jitter", &sim::Options::lateral_jitter)
      .def_readwrite("noise_sigma", &sim::Options::noise_sigma)
      .def_readwrite("lighting", &sim::Options::lighting,
                     "list of Lighting per traversal (pair) or per lap (loop, cyclic); empty = default_lighting(). "
                     "Assign a whole list: o.lighting = [l0, l1]")
      .def_readwrite("parked_cars", &sim::Options::parked_cars)
      .def_readwrite("parked_presence", &sim::Options::parked_presence)
      .def_readwrite("moving_cars", &sim::Options::moving_cars)
      .def_readwrite("pedestrians", &sim::Options::pedestrians)
      .def_readwrite("exclusion", &sim::Options::exclusion)
      .def_readwrite("task_step", &sim::Options::task_step)
      .def_readwrite("max_occlusion", &sim::Options::max_occlusion)
      .def_readwrite("min_box_fraction", &sim::Options::min_box_fraction)
      .def_readwrite("min_box_coverage", &sim::Options::min_box_coverage)
      .def_readwrite("reference_radius", &sim::Options::reference_radius)
      .def_readwrite("image_format", &sim::Options::image_format)
      .def_readwrite("jpeg_quality", &sim::Options::jpeg_quality)
      .def_readwrite("png_compression", &sim::Options::png_compression)
      .def("check", &sim::Options::check);

  py::class_<sim::ObjectView>(s, "ObjectView", "One object as seen in one frame.")
      .def_readonly("id", &sim::ObjectView::id)
      .def_readonly("class_name", &sim::ObjectView::class_name)
      .def_readonly("box", &sim::ObjectView::box)
      .def_readonly("full_box", &sim::ObjectView::full_box)
      .def_readonly("dynamic", &sim::ObjectView::dynamic)
      .def_readonly("occlusion", &sim::ObjectView::occlusion)
      .def_readonly("pixels", &sim::ObjectView::pixels)
      .def_readonly("distance", &sim::ObjectView::distance)
      .def("__repr__", [](const sim::ObjectView& v) {
        return "ObjectView(id=" + std::to_string(v.id) + ", class=" + v.class_name + ", pixels=" + std::to_string(v.pixels) +
               ", occlusion=" + std::to_string(v.occlusion) + ")";
      });

  py::class_<sim::Surface>(s, "Surface", "A world surface: parallelogram corner, corner+U, corner+U+V, corner+V.")
      .def_readonly("id", &sim::Surface::id)
      .def_readonly("kind", &sim::Surface::kind)
      .def_readonly("owner", &sim::Surface::owner)
      .def_readonly("corner", &sim::Surface::corner)
      .def_readonly("U", &sim::Surface::U)
      .def_readonly("V", &sim::Surface::V);

  py::class_<sim::SimulationStats>(s, "SimulationStats")
      .def_readonly("traversals", &sim::SimulationStats::traversals)
      .def_readonly("frames", &sim::SimulationStats::frames)
      .def_readonly("tasks", &sim::SimulationStats::tasks)
      .def_readonly("change_boxes", &sim::SimulationStats::change_boxes)
      .def_readonly("loop_closures", &sim::SimulationStats::loop_closures)
      .def_readonly("route_length", &sim::SimulationStats::route_length)
      .def_readonly("path_length", &sim::SimulationStats::path_length)
      .def_readonly("seconds", &sim::SimulationStats::seconds)
      .def_readonly("render_ms", &sim::SimulationStats::render_ms)
      .def_readonly("bytes", &sim::SimulationStats::bytes);

  py::class_<sim::Simulator>(s, "Simulator", "The simulated town and the car's traversals.")
      .def(py::init([](const sim::Options& o) {
             py::gil_scoped_release release;
             return std::make_unique<sim::Simulator>(o);
           }),
           py::arg("options") = sim::Options())
      .def_property_readonly("options", [](const sim::Simulator& sm) { return sm.options(); }, "A copy of the options.")
      .def("intrinsics", &sim::Simulator::intrinsics)
      .def_property_readonly("traversals", &sim::Simulator::traversals)
      .def_property_readonly("frame_count", &sim::Simulator::frame_count)
      .def_property_readonly("route_length", &sim::Simulator::route_length)
      .def("pose", &sim::Simulator::pose, py::arg("traversal"), py::arg("frame"))
      .def("time", &sim::Simulator::time, py::arg("traversal"), py::arg("frame"))
      .def("lighting", &sim::Simulator::lighting, py::arg("traversal"), py::arg("frame"))
      .def(
          "render",
          [](const sim::Simulator& sm, int traversal, int frame) {
            sim::RenderedFrame f;
            {
              py::gil_scoped_release release;
              f = sm.render(traversal, frame);
            }
            return frame_to_python(f);
          },
          py::arg("traversal"), py::arg("frame"),
          "Renders one frame: dict with image (H x W x 3 uint8 BGR), depth (float32, inf = sky), "
          "object_ids and surface_ids (int32, -1 = none), objects (list of ObjectView), pose, time.")
      .def(
          "render_at",
          [](const sim::Simulator& sm, const Pose& pose, double t, int traversal) {
            sim::RenderedFrame f;
            {
              py::gil_scoped_release release;
              f = sm.render_at(pose, t, traversal);
            }
            return frame_to_python(f);
          },
          py::arg("pose"), py::arg("time"), py::arg("traversal") = 0)
      .def("surfaces", &sim::Simulator::surfaces, py::return_value_policy::reference_internal)
      .def("object_position", &sim::Simulator::object_position, py::arg("id"), py::arg("time"), py::arg("traversal") = 0)
      .def(
          "write",
          [](const sim::Simulator& sm, const std::string& dir, py::object progress) {
            const auto cb = python::progress_callback<std::size_t, std::size_t>(progress);
            py::gil_scoped_release release;
            return sm.write(dir, cb);
          },
          py::arg("dir"), py::arg("progress") = py::none(),
          "Writes the dataset folder (images/, poses.txt, calib.txt, objects.json, tasks.json; pair mode: query/ "
          "and query_poses.txt). progress(done, total) is called after each batch of frames.");

  s.def(
      "simulate",
      [](const std::string& dir, int frames, std::uint64_t seed, int width, int height, const std::string& mode,
         const std::string& image_format, py::object options, py::object progress) {
        sim::Options o = options.is_none() ? sim::Options() : options.cast<sim::Options>();
        if (options.is_none()) {
          o.frames = frames;
          o.seed = seed;
          o.width = width;
          o.height = height;
          o.fx = o.fy = 795.0 * width / 1024.0;
          o.mode = sim::mode_from_string(mode);
          o.image_format = image_format;
        }
        const auto cb = python::progress_callback<std::size_t, std::size_t>(progress);
        py::gil_scoped_release release;
        return sim::simulate(o, dir, cb);
      },
      py::arg("dir"), py::arg("frames") = 3000, py::arg("seed") = 1, py::arg("width") = 1024, py::arg("height") = 768,
      py::arg("mode") = "loop", py::arg("image_format") = "jpg", py::arg("options") = py::none(),
      py::arg("progress") = py::none(),
      "Simulates a dataset into a folder (like `changedet simulate`). With `options`, the other "
      "arguments are ignored. fx = fy = 795 * width / 1024. progress(done, total) after each batch of "
      "frames; Ctrl-C stops it there (KeyboardInterrupt).");

  s.def(
      "render_frame",
      [](int frame, int width, int height, std::uint64_t seed, int traversal, const std::string& mode) {
        sim::Options o;
        o.width = width;
        o.height = height;
        o.fx = o.fy = 795.0 * width / 1024.0;
        o.seed = seed;
        o.mode = sim::mode_from_string(mode);
        CHANGEDET_CHECK(frame >= 0, "render_frame: frame must be >= 0, got " << frame);
        o.frames = frame + 1;
        sim::RenderedFrame f;
        {
          py::gil_scoped_release release;
          f = sim::Simulator(o).render(traversal, frame);
        }
        return frame_to_python(f);
      },
      py::arg("frame") = 0, py::arg("width") = 1024, py::arg("height") = 768, py::arg("seed") = 1, py::arg("traversal") = 0,
      py::arg("mode") = "loop", "Renders one frame of a fresh simulator to numpy (see Simulator.render).");
}
