// changedet map info MAP [--json FILE]
#include <iomanip>
#include <iostream>

#include "changedet/bolcf.hpp"
#include "changedet/changedet.hpp"
#include "changedet/core.hpp"
#include "changedet/image_difference.hpp"
#include "cli.hpp"

namespace changedet::cli {
namespace {

// Counts that the map's "meta" section (a JSON object written by whoever built the map)
// may hold; absent ones are reported as 0.
long long meta_count(const Json& meta, const char* key) {
  return meta.contains(key) && meta.at(key).is_number() ? meta.at(key).as_int() : 0;
}

int run(const Args& a) {
  const std::string path = a.positional()[0];
  MapFileReader map(path);
  map.verify_all();
  Json meta = Json::object();
  if (map.has_section("meta")) {
    const auto v = map.view("meta");
    meta = Json::parse(std::string(reinterpret_cast<const char*>(v.data), v.size), path + ": section 'meta'");
  }
  Json out = Json::object();
  out["file"] = path;
  out["format_version"] = map.format_version();
  out["bytes"] = map.file_size();
  for (const char* key : {"frames", "keyframes", "motion_words", "vocabulary_words"}) out[key] = meta_count(meta, key);
  Json sections = Json::array();
  for (const auto& s : map.sections()) {
    Json j = Json::object();
    j["name"] = s.name;
    j["bytes"] = s.size;
    sections.push_back(j);
  }
  out["sections"] = sections;
  // Tm the map's motion vocabulary uses (calibrated at build time unless set).
  out["motion_tm"] = meta.contains("motion_tm") ? meta.at("motion_tm").as_number() : 0.0;
  out["parameters"] = meta.contains("parameters") ? meta.at("parameters") : Json::object();
  // A static camera's map holds its background model (docs/scoring.md, "Static cameras").
  out["background_model"] = map.has_section(imgdiff::BackgroundModel::kSection);
  // The default scorer's calibration, and whether this build's scorer can use it.
  if (map.has_section(sbow::ScoreCalibration::kSection)) {
    const auto v = map.view(sbow::ScoreCalibration::kSection);
    const auto c = sbow::ScoreCalibration::Read(v.data, v.size, path + ": section 'sbow.calibration'");
    Json cj = Json::object();
    cj["samples"] = c.samples();
    cj["scorer_revision"] = c.scorer_revision();
    cj["current"] = c.scorer_revision() == ChangeDetector::kVerifiedScorerRevision;
    out["calibration"] = cj;
  }
  // The vocabulary: stored in the map (its words) or referenced (hash + file name; the file's
  // bytes are separate from `bytes`). A referenced file is located and its hash checked.
  Json vocab = Json::object();
  MapVocabularyRef ref;
  std::string note;
  if (MapVocabularyRef::read(map, ref)) {
    vocab["stored"] = "reference";
    vocab["hash"] = hash_hex(ref.hash);
    vocab["file_name"] = ref.file_name;
    vocab["encoding"] = to_string(ref.encoding);
    vocab["words"] = ref.words;
    // Inspecting a map works without its vocabulary (a warning); a wrong one is an error.
    std::string file;
    try {
      file = find_map_vocabulary(map, ref, a.has("vocabulary") ? a.get("vocabulary") : std::string());
    } catch (const IoError& e) {
      std::cerr << "map info: warning: " << e.what() << "\n";
    }
    vocab["path"] = file;
    vocab["found"] = !file.empty();
    out["vocabulary_bytes"] = 0;
    if (!file.empty()) {
      const VocabularyFileRef found = vocabulary_file_ref(file);
      CHANGEDET_IO_CHECK(found.hash == ref.hash, path << ": built with the vocabulary '" << ref.file_name << "' of hash "
                                                      << vocab.at("hash").as_string() << ", but " << file << " has hash "
                                                      << found.hash_hex());
      out["vocabulary_bytes"] = found.bytes;
    }
  } else {
    vocab["stored"] = map.has_section("bolcf.vocabulary") ? "embedded" : "none";
    out["vocabulary_bytes"] = 0;  // the words, if any, are counted in `bytes`
  }
  out["vocabulary"] = vocab;

  if (a.has("json")) {
    out.write_file(a.get("json"));
    if (a.get("json") == "-") return 0;
  }
  std::cout << path << ": changedet map, format " << map.format_version() << ", " << map.file_size()
            << " bytes\n";
  if (vocab.at("stored").as_string() == "reference")
    std::cout << "  vocabulary        "
              << (vocab.at("found").as_bool() ? vocab.at("path").as_string() : "'" + ref.file_name + "' (not found)")
              << " (hash " << vocab.at("hash").as_string() << ", " << out.at("vocabulary_bytes").as_int() << " bytes, "
              << vocab.at("encoding").as_string() << ", not in the map)\n";
  else
    std::cout << "  vocabulary        " << vocab.at("stored").as_string() << "\n";
  for (const char* key : {"frames", "keyframes", "motion_words", "vocabulary_words"})
    std::cout << "  " << std::left << std::setw(18) << key << out.at(key).as_int() << "\n";
  if (out.at("motion_tm").as_number() > 0)
    std::cout << "  " << std::left << std::setw(18) << "motion_tm" << out.at("motion_tm").as_number()
              << " px (at 1024 px width)\n";
  if (out.at("background_model").as_bool())
    std::cout << "  background_model  yes (one static viewpoint: its per-pixel median and spread)\n";
  if (out.contains("calibration")) {
    const Json& c = out.at("calibration");
    std::cout << "  calibration       " << c.at("samples").as_int() << " static scores, scorer revision "
              << c.at("scorer_revision").as_int()
              << (c.at("current").as_bool() ? "\n"
                                            : " (this build's scorer is revision " +
                                                  std::to_string(ChangeDetector::kVerifiedScorerRevision) +
                                                  ": not used; rebuild the map to calibrate it again)\n");
  }
  std::cout << "  sections:\n";
  for (const auto& s : map.sections())
    std::cout << "    " << std::left << std::setw(32) << s.name << std::right << std::setw(14) << s.size
              << " bytes\n";
  if (out.at("parameters").size() > 0) std::cout << "  parameters: " << out.at("parameters").dump() << "\n";
  return 0;
}

const Register reg({"map info",
                    "prints what a map holds (frames, keyframes, words, bytes per part)",
                    "[--json FILE] [--vocabulary FILE]",
                    {{"json", "FILE", "write the summary as JSON ('-' = stdout)", "", false},
                     {"vocabulary", "FILE", "the vocabulary file the map references (default: its file name beside the map)", "", false}},
                    1,
                    {"MAP"},
                    run});

}  // namespace
}  // namespace changedet::cli
