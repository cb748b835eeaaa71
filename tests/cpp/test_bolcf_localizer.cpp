// BoLCF localization end to end on real images: Gardens Point day -> night, a KITTI
// sequence map built, saved, loaded and queried, and config files.
#include <fstream>

#include <opencv2/imgcodecs.hpp>

#include "changedet/bolcf.hpp"
#include "test_util.hpp"

using namespace changedet;

TEST_CASE("BolcfLocalizer: Gardens Point mini day -> night beats chance by far") {
  const std::string gp = test::shared_data("gardenspoint-mini");
  const std::string kitti = test::shared_data("kitti-vo-mini/KITTI_sequence_1");
  CHANGEDET_REQUIRE_DATA(gp + "/ref/9.jpg");
  CHANGEDET_REQUIRE_DATA(kitti);
  // The vocabulary comes from an independent set (KITTI), as SPEC asks.
  const BolcfOptions opts;
  auto extractor = LocalFeatureExtractor::Create(opts.features);
  const auto kseq = Sequence::Open(kitti);
  VocabularyStats vs;
  auto vocab = std::make_shared<const Vocabulary>(train_vocabulary(*kseq, *extractor, opts.vocabulary, &vs));
  CHECK(vs.descriptors == kseq->size() * 169);
  BolcfLocalizer loc(std::move(extractor), vocab);
  for (int i = 0; i < 10; ++i) loc.add_image(i, cv::imread(gp + "/ref/" + std::to_string(i) + ".jpg"));
  int top1 = 0, top5 = 0;
  for (int i = 0; i < 10; ++i) {
    QueryOptions q;
    q.exact = true;
    const auto r = loc.localize(cv::imread(gp + "/query/" + std::to_string(i) + ".jpg"), q);
    REQUIRE(r.size() == 10);
    top1 += r[0].frame == i;
    for (int k = 0; k < 5; ++k) top5 += r[k].frame == i;
    // The fast search agrees with the exact ranking here.
    const auto fast = loc.localize(cv::imread(gp + "/query/" + std::to_string(i) + ".jpg"));
    CHECK(BolcfIndex::recall(r, fast) >= 0.9);
  }
  WARN("Gardens Point mini day->night, vocabulary from KITTI (" << vocab->size() << " words): top-1 " << top1
                                                                << "/10, top-5 " << top5 << "/10");
  // Chance: top-1 0.1, top-5 0.5. Measured with the default extractor: 0.3 and 0.8
  // (neighbouring places overlap heavily, so top-1 is hard here; docs/bolcf.md).
  CHECK(top1 >= 3);
  CHECK(top5 >= 7);
}

TEST_CASE("BolcfLocalizer: build a KITTI map, save, load, localize its own frames") {
  const std::string kitti = test::shared_data("kitti-vo-mini/KITTI_sequence_2");
  CHANGEDET_REQUIRE_DATA(kitti);
  const auto seq = Sequence::Open(kitti);
  BolcfOptions opts;
  opts.vocabulary.words = 4096;
  BolcfBuildStats st;
  const BolcfLocalizer loc = BolcfLocalizer::build(*seq, opts, nullptr, &st);
  CHECK(st.trained_on_map);
  CHECK(st.frames == seq->size());
  CHECK(st.words <= 4096);
  CHECK(st.words > 1000);
  CHECK(st.bytes_per_image <= 512);
  const std::string file = test::temp_dir("bolcf_localizer") + "/map.cdmap";
  MapFileWriter w;
  loc.save(w);
  w.write(file);
  MapFileReader r(file);
  const BolcfLocalizer back = BolcfLocalizer::load(r);
  CHECK(back.index().size() == seq->size());
  CHECK(back.vocabulary().size() == st.words);
  for (std::size_t i : {std::size_t(3), std::size_t(25), std::size_t(48)}) {
    const cv::Mat img = seq->load_image(i);
    const auto res = back.localize(img);
    REQUIRE(!res.empty());
    CHECK(res[0].frame == static_cast<int>(i));
    // With the frame and its neighbours excluded, the best match is still nearby in time.
    QueryOptions q;
    q.exclude_frame = static_cast<int>(i);
    q.exclusion = 1;
    const auto res2 = back.localize(img, q);
    REQUIRE(!res2.empty());
    CHECK(std::abs(res2[0].frame - static_cast<int>(i)) <= 6);
  }
  // A given vocabulary of another dimension is refused.
  auto v8 = std::make_shared<const Vocabulary>(Vocabulary::train(cv::Mat::eye(10, 8, CV_32F)));
  REQUIRE_THROWS_WITH(BolcfLocalizer::build(*seq, opts, v8), Catch::Contains("dimension"));
}

TEST_CASE("BolcfOptions: config files") {
  const std::string dir = test::temp_dir("bolcf_config");
  {
    std::ofstream o(dir + "/c.yaml");
    o << "%YAML:1.0\n---\nbolcf:\n  grid_cols: 9\n  patch_scales: [0.2]\n  words: 5000\n  equalize: true\n";
  }
  const BolcfOptions o = BolcfOptions::from_config_file(dir + "/c.yaml");
  CHECK(o.features.grid_cols == 9);
  CHECK(o.features.patch_scales == std::vector<double>{0.2});
  CHECK(o.features.equalize);
  CHECK(o.vocabulary.words == 5000);
  CHECK(o.to_json().at("vocabulary").at("words").as_int() == 5000);
  {
    std::ofstream b(dir + "/b.yaml");
    b << "%YAML:1.0\n---\nbolcf:\n  grid_colz: 9\n";
  }
  REQUIRE_THROWS_WITH(BolcfOptions::from_config_file(dir + "/b.yaml"), Catch::Contains("grid_colz"));
  {
    std::ofstream b(dir + "/w.yaml");
    b << "%YAML:1.0\n---\nbolcf:\n  words: 3\n  branching: 1\n";
  }
  REQUIRE_THROWS_WITH(BolcfOptions::from_config_file(dir + "/w.yaml"), Catch::Contains("branching"));
  REQUIRE_THROWS_AS(BolcfOptions::from_config_file(dir + "/missing.yaml"), IoError);
  {
    std::ofstream b(dir + "/other.yaml");
    b << "%YAML:1.0\n---\nsbow:\n  bits: 128\n";
  }
  CHECK(BolcfOptions::from_config_file(dir + "/other.yaml").features.grid_cols == 13);
}
