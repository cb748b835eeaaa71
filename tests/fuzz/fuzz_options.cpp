// Fuzz target: options files (read_options_file in changedet.hpp, and
// BolcfOptions::from_config_file), parsed by OpenCV's cv::FileStorage.
//
// Input: the file's bytes, written as options.yaml (cv::FileStorage picks YAML, JSON or XML
// from the content). Invariants of accepted options: they pass check(), their JSON form
// (what a map stores) round-trips through set_option for every SPEC.md key, the local
// feature options load back from the JSON a map stores, and the bolcf part equals what
// BolcfOptions::from_config_file reads from the same file.
#include "changedet/changedet.hpp"
#include "fuzz_util.hpp"

namespace {

using namespace changedet;

std::string text_of(const Json& v) {
  if (v.is_bool()) return v.as_bool() ? "1" : "0";
  if (v.is_string()) return v.as_string();
  std::ostringstream os;
  os.precision(17);
  os << v.as_number();
  return os.str();
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  fuzz::clear_temp_dir();
  const std::string path = fuzz::write_temp_file("options.yaml", data, size);
  ChangeDetectorOptions o;
  if (!fuzz::accepts([&] { o = read_options_file(path); })) return 0;
  if (!fuzz::accepts([&] { o.check(); })) fuzz::fail("read_options_file returned options that fail check()");

  // The SPEC.md keys of to_json set back through set_option give the same options.
  const Json j = o.to_json();
  ChangeDetectorOptions back;
  back.bolcf = o.bolcf;
  for (const char* key : {"R", "K", "B", "Tm", "Tc", "L", "N", "rounds", "words", "vocab", "keyframe_step",
                          "keyframe_mode", "motion_prior", "skip_prior_on_anomaly_keyframes", "projection_seed"}) {
    if (!fuzz::accepts([&] { set_option(back, key, text_of(j.at(key))); }))
      fuzz::fail(std::string("set_option rejects the value to_json gives for ") + key);
  }
  fuzz::expect(back.to_json().dump() == j.dump(), "options do not round-trip through to_json + set_option");

  // What a map stores of the local features (section bolcf.extractor) must load back.
  const std::string stored = o.bolcf.features.to_json().dump();
  LocalFeatureOptions loaded;
  if (!fuzz::accepts([&] { loaded = LocalFeatureOptions::from_json(Json::parse(stored)); }))
    fuzz::fail("the local feature options read from the file cannot be read back from their JSON: " + stored);
  fuzz::expect(loaded.to_json().dump() == stored, "local feature options do not round-trip through JSON");

  BolcfOptions b;
  if (fuzz::accepts([&] { b = BolcfOptions::from_config_file(path); })) {
    // The top-level keys bolcf_image_width and vocab override the bolcf mapping's values.
    b.features.image_width = o.bolcf.features.image_width;
    b.vocabulary.words = o.bolcf.vocabulary.words;
    fuzz::expect(b.to_json().dump() == o.bolcf.to_json().dump(), "bolcf options differ between the two readers");
  }
  return 0;
}
