// Unit tests for what the fuzz targets of tests/fuzz found (docs/reliability_fuzzing.md).
// Each finding's input is also kept under tests/fuzz/regressions/<target>/ and replayed by
// the "fuzz-replay: <target>" tests.
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <utility>

#include <opencv2/imgcodecs.hpp>

#include "changedet/changedet.hpp"
#include "reliability.hpp"
#include "test_util.hpp"

using namespace changedet;

TEST_CASE("options files whose top level is not a mapping are an IoError, not an OpenCV assertion", "[fuzz]") {
  const std::string dir = test::temp_dir("fuzz_findings_options");
  std::ofstream(dir + "/scalar.yaml") << "%YAML:1.0\n---\njust a value\n";
  std::ofstream(dir + "/list.yaml") << "%YAML:1.0\n---\n- R\n- 5\n";
  std::ofstream(dir + "/list.json") << "[1, 2]\n";
  for (const char* f : {"/scalar.yaml", "/list.yaml", "/list.json"}) {
    INFO(f);
    REQUIRE_THROWS_AS(read_options_file(dir + f), IoError);
    REQUIRE_THROWS_AS(BolcfOptions::from_config_file(dir + f), IoError);
  }
  REQUIRE_THROWS_WITH(read_options_file(dir + "/list.yaml"), Catch::Contains("list.yaml") && Catch::Contains("mapping"));
  // An empty document sets nothing.
  std::ofstream(dir + "/empty.yaml") << "%YAML:1.0\n---\n";
  REQUIRE(read_options_file(dir + "/empty.yaml").localization.top_r == ChangeDetectorOptions().localization.top_r);
  test::fixed("fuzz_options: an options file whose top level is a scalar or a list hit an OpenCV assertion (cv::Exception); now an IoError naming the file");
}

TEST_CASE("YAML files with a second document are refused before OpenCV's parser loops on them", "[fuzz]") {
  // Found by fuzz_options: OpenCV 4.6's YAML parser never returns on these 22 bytes.
  const std::string dir = test::temp_dir("fuzz_findings_yaml");
  std::ofstream(dir + "/hang1.yaml") << "%YAML:1.0\n -R\n---\n- 5\n";
  std::ofstream(dir + "/hang2.yaml") << "%YAML:1.0\nR: 5\n...\n- 5\n";
  std::ofstream(dir + "/hang3.yaml") << "%YAML:1.0\n -R\n)--\n- 2\n";  // any 3 characters end it
  std::ofstream(dir + "/hang4.yaml") << "%YAML 1.0\nbolcf:\n  a: 1\n...\n- 5\n";
  std::ofstream(dir + "/two_docs.yaml") << "%YAML:1.0\n---\nR: 5\n---\nK: 4\n";
  std::ofstream(dir + "/flow.yaml") << "%YAML:1.0\n--- {R: 5}\n- 5\n";
  for (const char* f : {"/hang1.yaml", "/hang2.yaml", "/hang3.yaml", "/hang4.yaml", "/two_docs.yaml", "/flow.yaml"}) {
    INFO(f);
    REQUIRE_THROWS_WITH(read_options_file(dir + f), Catch::Contains(f + 1) && Catch::Contains("one YAML document"));
    REQUIRE_THROWS_AS(BolcfOptions::from_config_file(dir + f), IoError);
  }
  // One document, with its start and end markers and comments, reads as before.
  std::ofstream(dir + "/ok.yaml") << "%YAML:1.0\n---\n# comment\nR: 4\nbolcf:\n   grid_cols: 5\n...\n\n# end\n";
  REQUIRE(read_options_file(dir + "/ok.yaml").localization.top_r == 4);
  REQUIRE(read_options_file(dir + "/ok.yaml").bolcf.features.grid_cols == 5);
  // Not text, or too large, is refused with the file's name.
  std::ofstream(dir + "/nul.yaml") << std::string("%YAML:1.0\nR: 4\n\0", 16);
  REQUIRE_THROWS_WITH(open_file_storage(dir + "/nul.yaml", "options file"), Catch::Contains("NUL"));
  REQUIRE_THROWS_WITH(open_file_storage(dir + "/ok.yaml", "options file", 10), Catch::Contains("larger than 10"));
  REQUIRE_THROWS_AS(open_file_storage(dir + "/absent.yaml", "options file"), IoError);
  test::fixed("fuzz_options: OpenCV 4.6's YAML parser never returned on a second document or an indented top level (22 bytes); open_file_storage accepts one document in OpenCV's layout, at most 1 MiB, no NUL");
}

TEST_CASE("an empty key in a nested YAML mapping is an IoError, not OpenCV's std::length_error", "[fuzz]") {
  // Found by fuzz_options: OpenCV 4.6's YAML parser throws std::length_error here.
  const std::string dir = test::temp_dir("fuzz_findings_empty_key");
  std::ofstream(dir + "/o.yaml") << "%YAML:1.0\n---\nbolcf:\n   grid_cols: 9\n   : 9\n";
  REQUIRE_THROWS_WITH(read_options_file(dir + "/o.yaml"), Catch::Contains("o.yaml") && Catch::Contains("cannot parse"));
  REQUIRE_THROWS_AS(BolcfOptions::from_config_file(dir + "/o.yaml"), IoError);
  test::fixed("fuzz_options: OpenCV 4.6's YAML parser let std::length_error out on an empty key in a nested mapping; now an IoError");
}

TEST_CASE("projection_seed takes every 64-bit integer and refuses larger ones", "[fuzz]") {
  // 1e20 was cast to uint64 (undefined behaviour, UBSan in the fuzz_options target).
  ChangeDetectorOptions o;
  set_option(o, "projection_seed", "18446744073709551615");
  REQUIRE(o.projection_seed == 18446744073709551615ull);
  set_option(o, "projection_seed", "1e6");
  REQUIRE(o.projection_seed == 1000000u);
  for (const char* bad : {"1e20", "18446744073709551616", "12.5", "-3", "nan"}) {
    INFO(bad);
    REQUIRE_THROWS_AS(set_option(o, "projection_seed", bad), std::invalid_argument);
  }
  test::fixed("fuzz_options: projection_seed 1e20 was cast to uint64 (undefined behaviour, UBSan); values beyond 2^64-1, fractions and negatives are refused");
}

TEST_CASE("local feature options refuse non-finite numbers a map could not store", "[fuzz]") {
  // A NaN mean from a YAML '.nan' was accepted; the map's JSON then held null and the map
  // could not be loaded.
  const std::string dir = test::temp_dir("fuzz_findings_nan_mean");
  std::ofstream(dir + "/o.yaml") << "%YAML:1.0\n---\nbolcf:\n   mean: [ .nan, 1 ]\n";
  REQUIRE_THROWS_WITH(read_options_file(dir + "/o.yaml"), Catch::Contains("mean"));
  LocalFeatureOptions f;
  f.scale = INFINITY;  // not used by the dense extractor, still stored in maps
  REQUIRE_THROWS_WITH(f.check(), Catch::Contains("scale"));
  f = LocalFeatureOptions();
  f.type = "dnn";
  f.model = "m.onnx";
  f.patch_scales = {NAN};
  REQUIRE_THROWS_WITH(f.check(), Catch::Contains("patch_scales"));
  test::fixed("fuzz_options: a NaN or Inf local-feature mean/scale/patch scale was accepted and made a map that could not be loaded (JSON null); refused");
}

TEST_CASE("negative bolcf seed and max_train_descriptors are refused, not wrapped", "[fuzz]") {
  const std::string dir = test::temp_dir("fuzz_findings_negative");
  std::ofstream(dir + "/a.yaml") << "%YAML:1.0\n---\nbolcf:\n   seed: -1\n";
  std::ofstream(dir + "/b.yaml") << "%YAML:1.0\n---\nbolcf:\n   max_train_descriptors: -5\n";
  REQUIRE_THROWS_WITH(BolcfOptions::from_config_file(dir + "/a.yaml"), Catch::Contains("seed"));
  REQUIRE_THROWS_WITH(read_options_file(dir + "/b.yaml"), Catch::Contains("max_train_descriptors"));
  test::fixed("fuzz_options: a negative bolcf seed or max_train_descriptors wrapped to a huge unsigned value; refused");
}

TEST_CASE("XML options files are refused before OpenCV's XML parser sees them", "[fuzz]") {
  // Found by fuzz_options: OpenCV 4.6 dereferences a null pointer on these 14 bytes.
  const std::string dir = test::temp_dir("fuzz_findings_xml");
  std::ofstream(dir + "/crash.xml") << "<?xml version=";
  std::ofstream(dir + "/valid.xml") << "<?xml version=\"1.0\"?>\n<opencv_storage>\n<R>5</R>\n</opencv_storage>\n";
  for (const char* f : {"/crash.xml", "/valid.xml"}) {
    INFO(f);
    REQUIRE_THROWS_WITH(read_options_file(dir + f), Catch::Contains(f + 1) && Catch::Contains("XML"));
    REQUIRE_THROWS_AS(BolcfOptions::from_config_file(dir + f), IoError);
  }
  // JSON stays readable.
  std::ofstream(dir + "/o.json") << "{\"R\": 6, \"bolcf\": {\"grid_cols\": 7}}\n";
  REQUIRE(read_options_file(dir + "/o.json").localization.top_r == 6);
  REQUIRE(read_options_file(dir + "/o.json").bolcf.features.grid_cols == 7);
  test::fixed("fuzz_options: OpenCV 4.6's XML parser dereferenced a null pointer on '<?xml version=' (14 bytes, SEGV); options files are YAML or JSON, XML is refused");
}

TEST_CASE("binary blocks in options files are refused before OpenCV's base64 reader loops on them", "[fuzz]") {
  // Found by fuzz_options in CI (run of f44c03d) and again locally: OpenCV 4.6's parseBase64
  // never returns on these 47 bytes (an unterminated "$base64$" string, then spaces and a number).
  const std::string dir = test::temp_dir("fuzz_findings_base64");
  std::ofstream(dir + "/hang.json") << "{\"p\":\"$base64$          1.5000000000000000e-01\n";
  std::ofstream(dir + "/b64.json") << "{\n  \"R\": 5,\n  \"bolcf\": { \"patch_scales\": [ \"$base64$AAAA\" ] }\n}\n";
  std::ofstream(dir + "/b64.yaml") << "%YAML:1.0\nR: 5\nbolcf:\n  patch_scales: [ \"$base64$AAAA\" ]\n";
  std::ofstream(dir + "/binary.yaml") << "%YAML:1.0\nR: 5\np: !!binary |\n  1.5000000000000000e-01\n";
  std::ofstream(dir + "/binary2.yaml") << "%YAML:1.0\nR: 5\np: !^binary |\n  AAAA\n";
  for (const char* f : {"/hang.json", "/b64.json", "/b64.yaml", "/binary.yaml", "/binary2.yaml"}) {
    INFO(f);
    REQUIRE_THROWS_WITH(read_options_file(dir + f), Catch::Contains(f + 1) && Catch::Contains("no binary blocks"));
    REQUIRE_THROWS_AS(BolcfOptions::from_config_file(dir + f), IoError);
    test::tried("read_options_file", std::string("options file with a binary block (") + (f + 1) + ")",
                "IoError naming the file and line");
  }
  REQUIRE_THROWS_WITH(read_options_file(dir + "/binary.yaml"), Catch::Contains("binary.yaml:3:"));
  // The words base64 or binary (in a comment here) are not a block.
  std::ofstream(dir + "/ok.yaml") << "%YAML:1.0\nR: 5  # no base64, no !binary\n";
  REQUIRE(read_options_file(dir + "/ok.yaml").localization.top_r == 5);
  test::fixed("fuzz_options: OpenCV 4.6's base64 reader never returned on an unterminated \"$base64$\" string (47 bytes, a timeout that failed CI); options files with $base64$, !!binary or !^binary are refused before OpenCV sees them");
}

TEST_CASE("Malaga GPS files with non-finite or huge fields are refused, not turned into non-finite poses", "[fuzz]") {
  // Found by fuzz_sequence (a local 7-minute run): strtod reads "-0.0001e308000" as -inf and
  // the GPS reader interpolated it into the frames' poses.
  const std::string dir = test::temp_dir("fuzz_findings_malaga_gps");
  const std::string img_dir = dir + "/malaga-urban-dataset-extract-07_rectified_1024x768_Images";
  std::filesystem::create_directories(img_dir);
  for (int i = 0; i < 3; ++i)
    cv::imwrite(img_dir + cv::format("/img_CAMERA1_%.6f_left.jpg", 1261230000.0 + 0.05 * i),
                cv::Mat(32, 32, CV_8UC1, cv::Scalar::all(40 * i)));
  const std::string gps_file = dir + "/malaga-urban-dataset-extract-07_all-sensors_GPS.txt";
  const auto write_gps = [&](const std::string& bad_x) {
    std::ofstream gps(gps_file);
    gps << "% Time Lat Lon Alt fix #sats speed dir LocalX LocalY LocalZ rawlog_ID\n";
    gps << "1261229999.9 36.7 -4.4 50 1 8 10 0 " << bad_x << " 0 0 0\n";
    gps << "1261230000.3 36.7 -4.4 50 1 8 10 0 0 4 0 1\n";
  };
  for (const char* bad : {"-0.0001e308000", "inf", "nan", "1e300"}) {
    INFO(bad);
    write_gps(bad);
    REQUIRE_THROWS_WITH(Sequence::Open(dir), Catch::Contains("GPS.txt:2: field 9") && Catch::Contains("finite"));
    test::tried("Sequence::Open (Malaga)", std::string("GPS LocalX ") + bad, "IoError naming the file, line and field");
  }
  write_gps("1.5");
  const auto seq = Sequence::Open(dir);
  REQUIRE(seq->has_poses());
  for (std::size_t i = 0; i < seq->size(); ++i) REQUIRE(seq->frame(i).pose->finite());
  test::fixed("fuzz_sequence: a Malaga GPS field of -inf, NaN or 1e300 (strtod's overflow) was interpolated into non-finite frame poses; time and local position fields must be finite within +-1e15");
}

TEST_CASE("a motion vocabulary's Tm is bounded so that its threshold stays finite and positive at every width", "[fuzz]") {
  // Found by fuzz_map_sections (a local 7-minute run): a stored Tm of 2.2e307 passed the
  // "finite and > 0" check and threshold_px(4096) overflowed to inf (nothing anomalous, ever).
  const std::vector<MotionFeature> words = {MotionFeature(1.f, 2.f, 3.f, 4.f)};
  for (const auto& [tm, label] : {std::pair<double, const char*>{2.2e307, "Tm 2.2e307 (overflows)"},
                                   {1e-300, "Tm 1e-300 (underflows)"},
                                   {1.0001e6, "Tm 1.0001e6 (just above the bound)"}}) {
    INFO(label);
    const MotionVocabulary good(words, 160, 10.0, 1024);
    std::vector<std::uint8_t> bytes = good.to_bytes();
    // Patch the f64 Tm behind magic, version and the two widths.
    std::memcpy(bytes.data() + 16, &tm, sizeof tm);
    REQUIRE_THROWS_WITH(MotionVocabulary::from_bytes(bytes.data(), bytes.size(), "mv"), Catch::Contains("bad threshold Tm"));
    REQUIRE_THROWS_AS(MotionVocabulary(words, 160, tm, 1024), std::invalid_argument);
    test::tried("MotionVocabulary::from_bytes", label, "IoError: bad threshold Tm");
  }
  for (const double tm : {MotionVocabulary::kMinTm, MotionVocabulary::kMaxTm}) {
    const MotionVocabulary v(words, 160, tm, 1024);
    for (const int w : {1, 640, 16384, 1 << 30}) {
      const double t = v.threshold_px(w);
      REQUIRE((std::isfinite(t) && t > 0));
    }
  }
  test::fixed("fuzz_map_sections: a motion vocabulary with Tm 2.2e307 (finite, positive) loaded and its threshold overflowed to inf at 4096 px; Tm is bounded to [1e-6, 1e6] px on load, in MotionVocabulary and in MotionPriorOptions");
}

TEST_CASE("a vocabulary's padding after the tree must be zero, so what is read is what is written", "[fuzz]") {
  // Found by fuzz_map_sections (a local 60-second run): layouts 2-4 pad the u16 child counts
  // to 4 bytes; the reader skipped the padding unread, so nonzero padding loaded and
  // to_bytes (zeros) did not give back the bytes read.
  cv::Mat train(400, 8, CV_32F);
  cv::RNG(3).fill(train, cv::RNG::UNIFORM, 0.0, 1.0);
  VocabularyOptions o;
  o.words = 9;  // few nodes, so the count of nodes is odd or even by the tree's shape
  o.branching = 3;
  bool padded = false;
  for (int words : {9, 10, 12, 16}) {
    o.words = words;
    const Vocabulary v = Vocabulary::train(train, o);
    for (const VocabularyEncoding e : {VocabularyEncoding::Float32, VocabularyEncoding::Uint8}) {
      std::vector<std::uint8_t> bytes = v.to_bytes(e);
      std::uint64_t nodes = 0;
      std::memcpy(&nodes, bytes.data() + 8, sizeof nodes);
      const std::size_t end_of_counts = 16 + 2 * nodes;
      if (end_of_counts % 4 == 0) continue;  // no padding in this tree
      padded = true;
      REQUIRE_NOTHROW(Vocabulary::from_bytes(bytes.data(), bytes.size(), "vocabulary"));
      bytes[end_of_counts] = 0x2a;
      REQUIRE_THROWS_WITH(Vocabulary::from_bytes(bytes.data(), bytes.size(), "vocabulary"),
                          Catch::Contains("nonzero padding"));
    }
  }
  REQUIRE(padded);
  test::tried("Vocabulary::from_bytes", "nonzero padding after the tree's child counts", "IoError: nonzero padding");
  test::fixed("fuzz_map_sections: a BoLCF vocabulary (layouts 2-4) with nonzero padding after the tree loaded and was written back with zeros (not the bytes read); the padding must now be zero");
}
