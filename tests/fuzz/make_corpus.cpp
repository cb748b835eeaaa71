// Writes the seed corpus of every fuzz target: `fuzz_make_corpus OUT_DIR` makes
// OUT_DIR/<target>/ with valid inputs made by the project itself:
//   map_file      a small simulated map, a vocabulary file, an empty map
//   vocabulary_file  that map's vocabulary as 8-bit and float32 vocabulary files, small pq16 and pq32 ones
//   map_sections  that map's sections as a section list (fuzz::make_section_list), whole
//   map_load      and one section at a time; also the whole map and its keyframes and
//                 odometry in the layouts of older builds (sbow.*, map.frames and
//                 egomotion.odometry layout 1), its keyframes in layout Float32
//   json          the map's meta and extractor JSON, tasks.json, objects.json (excerpt)
//   tasks         tasks.json files written by eval::TaskSet::write
//   sequence      the simulated dataset's text files as folder, KITTI and Malaga layouts
//   options       options files written by cv::FileStorage (YAML, JSON)
// Deterministic: the same files on every run. Takes a few seconds (simulates 24 frames
// of 160x120 and builds a map with small vocabularies).
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <sstream>

#include <opencv2/core/persistence.hpp>

#include "changedet/changedet.hpp"
#include "changedet/sim.hpp"
#include "fuzz_util.hpp"

namespace {

using namespace changedet;
namespace fs = std::filesystem;
using Bytes = std::vector<std::uint8_t>;
using Sections = std::vector<std::pair<std::string, Bytes>>;

fs::path g_out;
int g_files = 0;

void put(const std::string& target, const std::string& name, const void* data, std::size_t size) {
  const fs::path dir = g_out / target;
  fs::create_directories(dir);
  std::ofstream out(dir / name, std::ios::binary | std::ios::trunc);
  out.write(static_cast<const char*>(data), static_cast<std::streamsize>(size));
  if (!out) throw IoError((dir / name).string() + ": cannot write");
  ++g_files;
}
void put(const std::string& target, const std::string& name, const std::string& text) {
  put(target, name, text.data(), text.size());
}
void put(const std::string& target, const std::string& name, const Bytes& b) { put(target, name, b.data(), b.size()); }

std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

Sections sections_of(const std::string& map_path) {
  const MapFileReader r(map_path);
  Sections out;
  for (const auto& s : r.sections()) out.emplace_back(s.name, r.read(s.name));
  return out;
}

// The same JSON with every array cut to its first 3 elements (a small seed).
Json excerpt(const Json& j) {
  if (j.is_array()) {
    Json a = Json::array();
    for (std::size_t i = 0; i < j.size() && i < 3; ++i) a.push_back(excerpt(j.at(i)));
    return a;
  }
  if (j.is_object()) {
    Json o = Json::object();
    for (const auto& [k, v] : j.as_object()) o[k] = excerpt(v);
    return o;
  }
  return j;
}

std::string lines(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& l : v) s += l + "\n";
  return s;
}

// Keyframe sections byte by byte as builds before keyframe layout 2 wrote them:
// sbow.index layout 1 (no per-keyframe layout byte), sbow.kf.<frame> layout 1 (f32 keypoints).
Sections layout1_store(const sbow::RandomProjection& projection, const std::vector<sbow::ImageFeatures>& keyframes) {
  Sections out{{"sbow.projection", projection.serialize()}};
  ByteWriter idx;
  idx.put_u32(1);
  idx.put_u64(keyframes.size());
  for (const auto& f : keyframes) {
    idx.put_i32(f.frame);
    idx.put_u8(f.anomaly ? 1 : 0);
    idx.put_i32(f.image_width);
    idx.put_i32(f.image_height);
    idx.put_u64(f.size());
  }
  out.emplace_back("sbow.index", idx.take());
  for (const auto& f : keyframes) {
    ByteWriter w;
    w.put_u32(1);
    w.put_i32(f.frame);
    w.put_i32(f.codes.bits());
    w.put_u64(f.size());
    for (const Keypoint& k : f.keypoints) {
      w.put_f32(k.x);
      w.put_f32(k.y);
      w.put_f32(k.scale);
      w.put_f32(k.angle);
      w.put_f32(k.response);
    }
    for (std::uint64_t v : f.codes.data()) w.put_u64(v);
    out.emplace_back("sbow.kf." + std::to_string(f.frame), w.take());
  }
  return out;
}

// map.frames and egomotion.odometry as builds before their layout 2 wrote them.
Bytes layout1_frames(const std::vector<MapFrame>& frames) {
  ByteWriter b;
  b.put_u64(frames.size());
  for (const auto& f : frames) {
    b.put_i32(f.index);
    b.put_f64(f.timestamp);
    b.put_string(f.image_path);
    b.put_u8(f.pose ? 1 : 0);
    const auto a = f.pose ? f.pose->to_row_major() : std::array<double, 12>{};
    for (double v : a) b.put_f64(v);
    b.put_u8(static_cast<std::uint8_t>((f.keyframe ? 1 : 0) | (f.anomaly ? 2 : 0)));
    b.put_f64(f.curvature_deg);
  }
  return b.take();
}
Bytes layout1_odometry(const std::vector<OdometryFrame>& frames) {
  ByteWriter b;
  b.put_u32(1);
  b.put_u64(frames.size());
  for (const OdometryFrame& f : frames) {
    b.put_i32(f.index);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) b.put_f64(f.R(r, c));
    for (int k = 0; k < 3; ++k) b.put_f64(f.t(k));
    b.put_i32(f.inliers);
    b.put_i32(f.tracks);
    b.put_f64(f.parallax);
    b.put_u8(static_cast<std::uint8_t>(f.status));
    b.put_f64(f.curvature_deg);
    b.put_u8(f.anomaly ? 1 : 0);
    b.put_u8(f.keyframe ? 1 : 0);
    b.put_f64(0.0);
  }
  return b.take();
}

void map_seeds(const std::string& work, const Sequence& seq) {
  ChangeDetectorOptions o;
  o.motion_prior.database_size = 500;
  o.motion_prior.rounds = 5;
  o.motion_prior.words = 40;
  o.bolcf.vocabulary.words = 16;
  o.bolcf.vocabulary.branching = 4;
  o.bolcf.features.grid_cols = 6;
  o.bolcf.features.grid_rows = 5;
  o.bolcf.features.image_width = 160;
  o.bits = 32;
  ChangeDetector det(o);
  det.build_map(seq);
  const std::string map = work + "/tiny.map";
  det.save(map);
  const std::string bytes = read_text(map);
  put("map_file", "tiny.map", bytes);

  const Sections all = sections_of(map);
  const Bytes whole = fuzz::make_section_list(all);
  put("map_load", "tiny.sections", whole);
  put("map_sections", "tiny.sections", whole);
  for (const auto& s : all) {
    // One section alone (the parsers that need a vocabulary get the map's).
    Sections one{s};
    if (s.first == "bolcf.index")
      for (const auto& v : all)
        if (v.first == "bolcf.vocabulary") one.insert(one.begin(), v);
    if (s.first == "sbow.index" || s.first.rfind("sbow.kf.", 0) == 0) continue;
    std::string fname = s.first;
    for (char& c : fname)
      if (c == '.') c = '_';
    put("map_sections", fname + ".sections", fuzz::make_section_list(one));
  }
  // A static camera's background model (the tiny map is a moving camera's: made here from a
  // still scene with noise).
  {
    std::vector<cv::Mat> still;
    cv::RNG rng(5);
    const cv::Mat base = seq.load_image(0, cv::IMREAD_GRAYSCALE);
    for (int k = 0; k < 5; ++k) {
      cv::Mat noise(base.size(), CV_8U);
      rng.fill(noise, cv::RNG::UNIFORM, 0, 3);
      still.push_back(base + noise);
    }
    imgdiff::BackgroundModelOptions bo;
    bo.max_side = 64;
    const auto model = imgdiff::BackgroundModel::Create(still, bo);
    if (!model) throw std::runtime_error("make_corpus: the still frames made no background model");
    put("map_sections", "image_difference_background.sections",
          fuzz::make_section_list(Sections{{imgdiff::BackgroundModel::kSection, model->bytes()}}));
  }
  {
    std::vector<float> scores;
    for (int k = 0; k < 2000; ++k) scores.push_back(static_cast<float>((k * 7919) % 1000) / 10.0f);
    const std::vector<std::uint8_t> v2 = sbow::ScoreCalibration::FromScores(scores, 2).bytes();
    put("map_sections", "sbow_calibration_synthetic.sections",
        fuzz::make_section_list(Sections{{sbow::ScoreCalibration::kSection, v2}}));
    // Layout 1 (no scorer revision), as maps of older builds hold it.
    std::vector<std::uint8_t> v1(v2.begin(), v2.begin() + 4);
    v1[0] = 1;
    v1.insert(v1.end(), v2.begin() + 8, v2.end());
    put("map_sections", "sbow_calibration_layout1.sections",
        fuzz::make_section_list(Sections{{sbow::ScoreCalibration::kSection, v1}}));
  }
  // The keyframe store: projection + index + the first keyframe only.
  Sections store;
  for (const auto& s : all)
    if (s.first == "sbow.projection" || s.first == "sbow.index" || s.first.rfind("sbow.kf.", 0) == 0) store.push_back(s);
  put("map_sections", "sbow_store.sections", fuzz::make_section_list(store));
  // The same keyframes as builds before keyframe layout 2 wrote them (index layout 1, f32
  // keypoints), alone and in the whole map; and the index of layout 2 with Float32 sections.
  {
    const MapFileReader reader(map);
    const sbow::KeyframeStore kfs(reader);
    std::vector<sbow::ImageFeatures> features;
    for (const auto& e : kfs.entries()) features.push_back(kfs.load(e.frame));
    const Sections v1 = layout1_store(kfs.projection(), features);
    put("map_sections", "sbow_store_layout1.sections", fuzz::make_section_list(v1));
    // The whole map as an older build wrote it: keyframes, map.frames and odometry in layout 1.
    Sections whole_v1;
    for (const auto& s : all) {
      if (s.first == "sbow.projection" || s.first == "sbow.index" || s.first.rfind("sbow.kf.", 0) == 0) continue;
      if (s.first == ChangeDetector::kFramesSection)
        whole_v1.emplace_back(s.first, layout1_frames(det.frames()));
      else if (s.first == "egomotion.odometry")
        whole_v1.emplace_back(s.first, layout1_odometry(det.odometry()));
      else
        whole_v1.push_back(s);
    }
    whole_v1.insert(whole_v1.end(), v1.begin(), v1.end());
    put("map_load", "tiny_layout1.sections", fuzz::make_section_list(whole_v1));
    put("map_sections", "egomotion_odometry_layout1.sections",
        fuzz::make_section_list(Sections{{"egomotion.odometry", layout1_odometry(det.odometry())}}));
    MapFileWriter fw;
    sbow::save_keyframes(fw, kfs.projection(), features, sbow::KeyframeLayout::Float32);
    fw.write(work + "/float32.map");
    put("map_sections", "sbow_store_float32.sections", fuzz::make_section_list(sections_of(work + "/float32.map")));
  }

  for (const auto& s : all) {
    if (s.first == "meta") put("json", "meta.json", s.second);
    if (s.first == "bolcf.extractor") put("json", "bolcf_extractor.json", s.second);
  }

  // A vocabulary file and an empty map for the container target.
  save_vocabulary_file(work + "/vocab.map", det.localizer().vocabulary(), det.localizer().extractor().options());
  put("map_file", "vocab.map", read_text(work + "/vocab.map"));
  // The vocabulary file target: the default 8-bit file above and a float32 one.
  put("vocabulary_file", "uint8.vocab", read_text(work + "/vocab.map"));
  save_vocabulary_file(work + "/vocab_f32.map", det.localizer().vocabulary(), det.localizer().extractor().options(),
                       VocabularyEncoding::Float32);
  put("vocabulary_file", "float32.vocab", read_text(work + "/vocab_f32.map"));
  // Small product-quantized files: D = 16 (pq16) and D = 32 (pq32), so the codebooks (256 x D
  // floats) stay 16 and 32 KB; 24 words under a tree of branching 4.
  for (const int d : {16, 32}) {
    cv::Mat train(200, d, CV_32F);
    cv::RNG rng(20 + d);
    rng.fill(train, cv::RNG::UNIFORM, 0.0, 1.0);
    VocabularyOptions vo;
    vo.words = 24;
    vo.branching = 4;
    vo.max_node_samples = 200;
    const Vocabulary small = Vocabulary::train(train, vo);
    const std::string name = d == 16 ? "pq16" : "pq32";
    save_vocabulary_file(work + "/vocab_" + name + ".map", small, det.localizer().extractor().options(),
                         d == 16 ? VocabularyEncoding::Pq16 : VocabularyEncoding::Pq32);
    put("vocabulary_file", name + ".vocab", read_text(work + "/vocab_" + name + ".map"));
  }
  MapFileWriter().write(work + "/empty.map");
  put("map_file", "empty.map", read_text(work + "/empty.map"));
  MapFileWriter w;
  w.add_section("a", {1, 2, 3});
  w.add_section("second section", Bytes(17, 0xAB));
  w.write(work + "/two.map");
  put("map_file", "two_sections.map", read_text(work + "/two.map"));
}

void sequence_seeds(const std::string& dataset, const Sequence& seq) {
  const std::string poses = read_text(dataset + "/poses.txt");
  const std::string calib = read_text(dataset + "/calib.txt");
  std::vector<std::string> names;
  for (std::size_t i = 0; i < seq.size(); ++i) names.push_back(fs::path(seq.frame(i).image_path).filename().string());
  put("sequence", "folder.txt",
      fuzz::join_parts({{"layout", "folder\n"}, {"images", lines(names)}, {"poses.txt", poses}, {"calib.txt", calib}}));
  put("sequence", "folder_no_poses.txt", fuzz::join_parts({{"layout", "folder\n"}, {"images", lines(names)}}));

  const CameraIntrinsics k = *seq.intrinsics();
  std::ostringstream p0;
  p0 << std::setprecision(12) << k.fx << " 0 " << k.cx << " 0 0 " << k.fy << " " << k.cy << " 0 0 0 1 0";
  const std::string kitti_calib = "P0: " + p0.str() + "\nP1: " + p0.str() + "\nP2: " + p0.str() +
                                  "\nP3: " + p0.str() + "\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n";
  std::ostringstream times;
  times << std::scientific << std::setprecision(6);
  for (std::size_t i = 0; i < seq.size(); ++i) times << i * 0.103 << "\n";
  put("sequence", "kitti.txt",
      fuzz::join_parts({{"layout", "kitti\n"}, {"images", lines(names)}, {"poses.txt", poses},
                        {"calib.txt", kitti_calib}, {"times.txt", times.str()}}));
  put("sequence", "kitti_l_p0_bare.txt",
      fuzz::join_parts({{"layout", "kitti_l\n"}, {"images", lines(names)}, {"calib.txt", p0.str() + "\n"}}));

  // Malaga: image names carry the time stamps; the GPS file has local X/Y/Z in columns 9-11.
  std::vector<std::string> malaga_names;
  std::ostringstream gps;
  gps << "% Time Lat Lon Alt fix #sats speed dir LocalX LocalY LocalZ rawlogID GeocenX GeocenY GeocenZ\n";
  gps << std::fixed << std::setprecision(6);
  const double t0 = 1261229981.5;
  for (std::size_t i = 0; i < seq.size(); ++i) {
    std::ostringstream n;
    n << std::fixed << std::setprecision(6) << "img_CAMERA1_" << t0 + 0.05 * i << "_left.jpg";
    malaga_names.push_back(n.str());
  }
  for (std::size_t i = 0; i < seq.size(); i += 4) {
    const Eigen::Vector3d c = seq.frame(i).pose->center();
    gps << t0 + 0.05 * i << " 36.7" << i << " -4.47" << i << " 48.2 1 9 " << 3.1 << " 170.0 " << c.x() << " "
        << c.z() << " " << -c.y() << " " << i << " 5.07e6 -3.9e5 3.79e6\n";
  }
  put("sequence", "malaga.txt",
      fuzz::join_parts({{"layout", "malaga\n"}, {"images", lines(malaga_names)}, {"gps", gps.str()}}));
  put("sequence", "malaga_sub.txt", fuzz::join_parts({{"layout", "malaga_sub\n"}, {"images", lines(malaga_names)}}));
}

void task_seeds(const Sequence& seq) {
  eval::TaskSet ts;
  ts.exclusion = 10;
  for (int i = 0; i < 3; ++i) {
    eval::Task t;
    t.query = "images/" + fs::path(seq.frame(5 + 6 * i).image_path).filename().string();
    t.query_frame = 5 + 6 * i;
    t.changes = {Box(10.5, 20, 40.25, 60), Box(100, 30, 150, 90.75)};
    if (i != 1) t.query_pose = *seq.frame(t.query_frame).pose;
    if (i == 2) {  // a query inside a bag
      t.query = "run.bag";
      t.query_stamp = 1634567890.125;
      t.query_topic = "/camera/image_raw";
    }
    ts.tasks.push_back(t);
  }
  const std::string path = (g_out / "tasks" / "written.json").string();
  fs::create_directories(g_out / "tasks");
  ts.write(path);
  ++g_files;
  eval::TaskSet none;
  none.exclusion = 0;
  none.write((g_out / "tasks" / "no_tasks.json").string());
  ++g_files;
  put("json", "tasks.json", read_text(path));
}

void option_seeds() {
  for (const char* ext : {".yaml", ".json"}) {
    cv::FileStorage fs(ext, cv::FileStorage::WRITE | cv::FileStorage::MEMORY);
    fs << "R" << 5 << "K" << 8 << "B" << 64 << "Tm" << 12.5 << "Tc" << 4.5 << "L" << 12 << "N" << 5000 << "rounds"
       << 50 << "words" << 500 << "vocab" << 4096 << "keyframe_step" << 8 << "keyframe_mode" << "track_survival"
       << "motion_prior" << 1 << "skip_prior_on_anomaly_keyframes" << 0 << "projection_seed" << 77
       << "bolcf_image_width" << 256;
    fs << "bolcf" << "{";
    fs << "grid_cols" << 9 << "grid_rows" << 7 << "words" << 1024 << "branching" << 16 << "type" << "dense_rootsift"
       << "descriptor" << "both" << "patch_scales" << "[" << 0.25 << 0.5 << "]" << "root" << "true" << "equalize"
       << "false" << "seed" << 3;
    fs << "}";
    put("options", std::string("full") + ext, fs.releaseAndGetString());
  }
  cv::FileStorage fs(".yaml", cv::FileStorage::WRITE | cv::FileStorage::MEMORY);
  fs << "R" << 10 << "motion_prior" << 0;
  put("options", "small.yaml", fs.releaseAndGetString());
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: fuzz_make_corpus OUT_DIR\n");
    return 2;
  }
  try {
    g_out = argv[1];
    fs::create_directories(g_out);
    const std::string work = (g_out / ".work").string();
    fs::remove_all(work);
    fs::create_directories(work);

    sim::Options so;
    so.width = 160;
    so.height = 120;
    so.fx = so.fy = 795.0 * 160 / 1024;
    so.fps = 5;
    so.frames = 24;
    so.seed = 3;
    so.exclusion = 5;
    sim::simulate(so, work + "/dataset");
    const auto seq = Sequence::Open(work + "/dataset");
    put("json", "objects_excerpt.json", excerpt(Json::parse_file(work + "/dataset/objects.json")).dump(2));

    map_seeds(work, *seq);
    sequence_seeds(work + "/dataset", *seq);
    task_seeds(*seq);
    option_seeds();
    fs::remove_all(work);
    std::printf("fuzz_make_corpus: %d seed files in %s\n", g_files, g_out.c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "fuzz_make_corpus: %s\n", e.what());
    return 1;
  }
  return 0;
}
