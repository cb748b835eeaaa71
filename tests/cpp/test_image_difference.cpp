// The image-difference baselines on synthetic images with a known change.
#include <thread>

#include <opencv2/imgproc.hpp>

#include "changedet/image_difference.hpp"
#include "test_util.hpp"

using namespace changedet;

namespace {
// A textured scene (smooth random blobs), shifted by (dx, dy) pixels.
cv::Mat scene(int dx, int dy) {
  cv::Mat big(300, 400, CV_8U);
  cv::RNG rng(7);
  rng.fill(big, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(big, big, cv::Size(), 4.0);
  cv::normalize(big, big, 0, 255, cv::NORM_MINMAX);
  return big(cv::Rect(40 + dx, 40 + dy, 240, 180)).clone();
}
}  // namespace

TEST_CASE("flow_difference registers the reference and finds the pasted square", "[image_difference]") {
  cv::Mat query = scene(0, 0);
  const cv::Mat reference = scene(3, 2);  // the camera moved by a few pixels
  query(cv::Rect(100, 70, 30, 30)).setTo(cv::Scalar(255));
  const cv::Mat d = imgdiff::flow_difference(query, {reference});
  REQUIRE(d.type() == CV_32F);
  REQUIRE(d.size() == query.size());
  const auto v = imgdiff::sample(d, {{115, 85}, {40, 40}, {200, 150}});
  INFO("inside " << v[0] << ", outside " << v[1] << " / " << v[2]);
  REQUIRE(v[0] > 4 * std::max(v[1], v[2]));
  // Without registration the shifted scene itself differs everywhere.
  const cv::Mat plain = imgdiff::background_difference(query, reference);
  REQUIRE(imgdiff::sample(plain, {{40, 40}})[0] > v[1]);
  REQUIRE_THROWS_WITH(imgdiff::flow_difference(query, {}), Catch::Contains("no reference"));
}

TEST_CASE("registered_evidence: a new object against shifted, darker references; unrelated references register badly",
          "[image_difference]") {
  cv::Mat query = scene(0, 0);
  // The references saw the place from a few pixels away, under other light (darker, less contrast).
  std::vector<cv::Mat> refs;
  for (const auto& [dx, dy] : {std::pair{3, 2}, std::pair{-2, 3}}) {
    cv::Mat r;
    scene(dx, dy).convertTo(r, CV_8U, 0.6, 20);
    refs.push_back(r);
  }
  cv::Mat patch(30, 30, CV_8U);
  cv::RNG rng(99);
  rng.fill(patch, cv::RNG::UNIFORM, 0, 255);  // a textured object, not a flat one
  patch.copyTo(query(cv::Rect(100, 70, 30, 30)));
  double residual = -1;
  const cv::Mat z = imgdiff::registered_evidence(query, refs, {}, &residual);
  REQUIRE(z.type() == CV_32F);
  REQUIRE(z.size() == query.size());
  const auto v = imgdiff::sample(z, {{115, 85}, {40, 40}, {200, 150}, {60, 140}});
  INFO("inside " << v[0] << ", outside " << v[1] << " / " << v[2] << " / " << v[3] << ", residual " << residual);
  REQUIRE(v[0] > 8);
  for (int k = 1; k < 4; ++k) REQUIRE(v[k] < 3);
  REQUIRE(residual < imgdiff::RegisteredEvidenceOptions{}.max_residual);
  // The object is the highest blob of the evidence.
  const auto blobs = imgdiff::change_blobs(z, 4.0f, 16);
  REQUIRE(!blobs.empty());
  REQUIRE(blobs[0].box.iou(Box(100, 70, 130, 100)) > 0.3);
  // References of another place: nothing explains the query, the residual says so.
  cv::Mat other(180, 240, CV_8U);
  cv::RNG(5).fill(other, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(other, other, cv::Size(), 4.0);
  cv::normalize(other, other, 0, 255, cv::NORM_MINMAX);
  double bad_residual = -1;
  imgdiff::registered_evidence(query, {other}, {}, &bad_residual);
  INFO("unrelated residual " << bad_residual);
  REQUIRE(bad_residual > 2 * residual);
  REQUIRE(bad_residual > imgdiff::RegisteredEvidenceOptions{}.max_residual);
  // Another size is resized to the query's; bad input throws with a message.
  cv::Mat big;
  cv::resize(refs[0], big, cv::Size(480, 360));
  REQUIRE(imgdiff::registered_evidence(query, {big}).size() == query.size());
  REQUIRE_THROWS_WITH(imgdiff::registered_evidence(query, {}), Catch::Contains("no reference"));
  imgdiff::RegisteredEvidenceOptions o;
  o.working_width = 8;
  REQUIRE_THROWS_WITH(imgdiff::registered_evidence(query, refs, o), Catch::Contains("working_width"));
  o = {};
  o.max_residual = -1;
  REQUIRE_THROWS_WITH(o.check(), Catch::Contains("max_residual"));
  o = {};
  o.flow = "slow";
  REQUIRE_THROWS_WITH(o.check(), Catch::Contains("ultrafast, fast or medium"));
  REQUIRE_THROWS_AS(imgdiff::registered_evidence(cv::Mat(), refs), std::invalid_argument);
  // The cheaper flow presets find the object too (a coarser flow: weaker, but the same peak).
  for (const char* flow : {"fast", "ultrafast"}) {
    o = {};
    o.flow = flow;
    const cv::Mat zf = imgdiff::registered_evidence(query, refs, o);
    const auto vf = imgdiff::sample(zf, {{115, 85}, {40, 40}});
    INFO(flow << ": inside " << vf[0] << ", outside " << vf[1]);
    CHECK(vf[0] > 4);
    CHECK(vf[1] < 3);
  }
}

TEST_CASE("RegistrationJob: registered in parts, from two threads, the same evidence as registered_evidence",
          "[image_difference]") {
  cv::Mat query = scene(0, 0);
  std::vector<cv::Mat> refs;
  for (const auto& [dx, dy] : {std::pair{3, 2}, std::pair{-2, 3}, std::pair{1, -2}}) {
    cv::Mat r;
    scene(dx, dy).convertTo(r, CV_8U, 0.7, 10);
    refs.push_back(r);
  }
  cv::Mat patch(24, 24, CV_8U);
  cv::RNG(7).fill(patch, cv::RNG::UNIFORM, 0, 255);
  patch.copyTo(query(cv::Rect(60, 40, 24, 24)));
  double want_residual = -1;
  const cv::Mat want = imgdiff::registered_evidence(query, refs, {}, &want_residual);

  imgdiff::RegistrationJob job(query, refs);
  REQUIRE(job.references() == 3);
  REQUIRE_THROWS_WITH(job.evidence(), Catch::Contains("not registered"));
  REQUIRE(job.untaken() == 3);
  bool other_last = false;
  std::thread other([&] { other_last = job.work(); });
  const bool this_last = job.work();
  other.join();
  REQUIRE(job.untaken() == 0);
  REQUIRE(this_last != other_last);  // exactly one of them completed the set
  double residual = -1;
  const cv::Mat got = job.evidence(&residual);
  REQUIRE(residual == want_residual);
  REQUIRE(got.size() == want.size());
  REQUIRE(cv::norm(got, want, cv::NORM_INF) == 0);
  // At most options.references, each registered once by index; bad input as registered_evidence.
  imgdiff::RegisteredEvidenceOptions two;
  two.references = 2;
  imgdiff::RegistrationJob first_two(query, refs, two);
  REQUIRE(first_two.references() == 2);
  REQUIRE_FALSE(first_two.register_reference(1));
  REQUIRE(first_two.register_reference(0));  // the last of the two
  REQUIRE(first_two.untaken() == 2);  // by index: work() would take them again
  REQUIRE(cv::norm(first_two.evidence(), imgdiff::registered_evidence(query, {refs[0], refs[1]}), cv::NORM_INF) == 0);
  REQUIRE_THROWS_WITH(first_two.register_reference(2), Catch::Contains("no reference 2"));
  REQUIRE_THROWS_WITH(imgdiff::RegistrationJob(query, {}), Catch::Contains("no reference"));
}

TEST_CASE("median_background removes an object that moves through a static view", "[image_difference]") {
  const cv::Mat clean = scene(0, 0);
  std::vector<cv::Mat> frames;
  for (int k = 0; k < 7; ++k) {
    cv::Mat f = clean.clone();
    f(cv::Rect(10 + 30 * k, 60, 20, 20)).setTo(cv::Scalar(0));  // an object at another place each frame
    frames.push_back(f);
  }
  const cv::Mat median = imgdiff::median_background(frames);
  REQUIRE(cv::norm(median, clean, cv::NORM_INF) == 0);
  double mean = -1;
  REQUIRE(imgdiff::is_static_viewpoint(frames, median, 12.0, &mean));
  REQUIRE(mean < 12.0);
  std::vector<cv::Mat> moving;
  for (int k = 0; k < 5; ++k) moving.push_back(scene(8 * k, 5 * k));
  REQUIRE_FALSE(imgdiff::is_static_viewpoint(moving, imgdiff::median_background(moving)));
  cv::Mat query = clean.clone();
  query(cv::Rect(150, 100, 20, 20)).setTo(cv::Scalar(255));
  const cv::Mat d = imgdiff::background_difference(query, median);
  REQUIRE(imgdiff::sample(d, {{160, 110}})[0] > 50);
  REQUIRE(imgdiff::sample(d, {{30, 30}})[0] < 1);
  REQUIRE_THROWS_WITH(imgdiff::median_background({clean, cv::Mat(10, 10, CV_8U, cv::Scalar(0))}),
                      Catch::Contains("frames of"));
}

TEST_CASE("sample reads bilinearly and clamps to the border", "[image_difference]") {
  cv::Mat m = (cv::Mat_<float>(2, 2) << 0, 10, 20, 30);
  const auto v = imgdiff::sample(m, {{0.5f, 0.5f}, {1, 0}, {-5, 7}});
  REQUIRE(v[0] == Approx(15));
  REQUIRE(v[1] == Approx(10));
  REQUIRE(v[2] == Approx(20));
  REQUIRE_THROWS(imgdiff::sample(cv::Mat(2, 2, CV_8U), {{0, 0}}));
  REQUIRE_THROWS(imgdiff::sample(m, {{NAN, 0}}));
  imgdiff::DifferenceOptions bad;
  bad.sigma = -1;
  REQUIRE_THROWS_WITH(bad.check(), Catch::Contains("sigma"));
}

namespace {
// Frames of a static camera: the scene with sensor noise and an object at another place each frame.
std::vector<cv::Mat> static_frames(int n, int noise_seed = 3) {
  const cv::Mat clean = scene(0, 0);
  std::vector<cv::Mat> frames;
  cv::RNG rng(noise_seed);
  for (int k = 0; k < n; ++k) {
    cv::Mat noise(clean.size(), CV_16S);
    rng.fill(noise, cv::RNG::NORMAL, 0, 2);
    cv::Mat f;
    clean.convertTo(f, CV_16S);
    f += noise;
    f.convertTo(f, CV_8U);
    f(cv::Rect(10 + 20 * k % 200, 20, 16, 16)).setTo(cv::Scalar(0));
    frames.push_back(f);
  }
  return frames;
}
}  // namespace

TEST_CASE("typical_difference separates a static camera from a moving one", "[image_difference]") {
  const auto still = static_frames(9);
  const double s = imgdiff::typical_difference(still, imgdiff::median_background(still));
  std::vector<cv::Mat> moving;
  for (int k = 0; k < 9; ++k) moving.push_back(scene(6 * k, 4 * k));
  const double m = imgdiff::typical_difference(moving, imgdiff::median_background(moving));
  INFO("static " << s << ", moving " << m);
  REQUIRE(s <= 2);
  REQUIRE(m > 6);
  REQUIRE_THROWS_WITH(imgdiff::typical_difference({}, still[0]), Catch::Contains("no frames"));
  REQUIRE_THROWS_WITH(imgdiff::typical_difference({cv::Mat(5, 5, CV_8U, cv::Scalar(0))}, still[0]),
                      Catch::Contains("median's size"));
}

TEST_CASE("BackgroundModel: a static camera's median and spread; nothing for a moving camera", "[image_difference]") {
  const auto frames = static_frames(11);
  double difference = -1;
  const auto model = imgdiff::BackgroundModel::Create(frames, {}, &difference);
  REQUIRE(model);
  REQUIRE(difference <= 2);
  REQUIRE(model->image_size() == frames[0].size());
  REQUIRE(model->frames() == 11);
  REQUIRE(model->median().size() == frames[0].size());
  // The median is the clean scene within the noise; the spread is about the noise's sigma (2).
  REQUIRE(cv::norm(model->median(), scene(0, 0), cv::NORM_L1) / frames[0].total() < 1.5);
  const double spread = cv::mean(model->spread())[0];
  INFO("mean spread " << spread);
  REQUIRE(spread > 0.8);
  REQUIRE(spread < 4);
  std::vector<cv::Mat> moving;
  for (int k = 0; k < 6; ++k) moving.push_back(scene(6 * k, 4 * k));
  REQUIRE_FALSE(imgdiff::BackgroundModel::Create(moving));
  REQUIRE(model->matches({frames[2]}, 6.0));
  REQUIRE_FALSE(model->matches({scene(40, 30)}, 6.0));
  // A larger image is stored at most max_side pixels on its longer side.
  imgdiff::BackgroundModelOptions small;
  small.max_side = 120;
  const auto reduced = imgdiff::BackgroundModel::Create(frames, small);
  REQUIRE(reduced);
  REQUIRE(reduced->median().cols == 120);
  REQUIRE(reduced->image_size() == frames[0].size());
  REQUIRE_THROWS_WITH(imgdiff::BackgroundModel::Create({frames[0]}), Catch::Contains("at least 2 frames"));
  imgdiff::BackgroundModelOptions bad;
  bad.noise_floor = 0;
  REQUIRE_THROWS_WITH(imgdiff::BackgroundModel::Create(frames, bad), Catch::Contains("noise_floor"));
}

TEST_CASE("BackgroundModel::evidence marks a new object, not a global brightness change or a cast shadow",
          "[image_difference]") {
  const auto frames = static_frames(11);
  const auto model = imgdiff::BackgroundModel::Create(frames);
  REQUIRE(model);
  cv::Mat query = frames[4].clone();
  query(cv::Rect(150, 100, 24, 24)).setTo(cv::Scalar(250));                   // a new object
  cv::Mat shadow = query(cv::Rect(40, 120, 40, 30));
  shadow.convertTo(shadow, CV_8U, 0.6);                                        // a shadow on textured ground
  const cv::Mat e = model->evidence(query);
  REQUIRE(e.type() == CV_32F);
  REQUIRE(e.size() == query.size());
  const auto v = imgdiff::sample(e, {{162, 112}, {200, 60}, {60, 135}});
  INFO("object " << v[0] << ", background " << v[1] << ", shadow " << v[2]);
  REQUIRE(v[0] > 10);
  REQUIRE(v[1] < 2);
  imgdiff::BackgroundModelOptions no_shadow_rule;
  no_shadow_rule.shadow_weight = 1;
  const float shadow_plain = imgdiff::sample(model->evidence(query, no_shadow_rule), {{60, 135}})[0];
  REQUIRE(v[2] < 0.5 * shadow_plain);
  // Everything 20 grey levels brighter: the same evidence (the offset absorbs it).
  cv::Mat brighter;
  query.convertTo(brighter, CV_8U, 1, 20);
  const auto w = imgdiff::sample(model->evidence(brighter), {{162, 112}, {200, 60}});
  REQUIRE(w[1] < 2.5);
  REQUIRE(w[0] > 0.5 * v[0]);
  // A query of another size: evidence at its own size.
  cv::Mat half;
  cv::resize(query, half, cv::Size(), 0.5, 0.5, cv::INTER_AREA);
  const cv::Mat eh = model->evidence(half);
  REQUIRE(eh.size() == half.size());
  REQUIRE(imgdiff::sample(eh, {{81, 56}})[0] > 5);
}

TEST_CASE("BackgroundModel bytes round-trip; corrupt bytes are an IoError", "[image_difference]") {
  const auto model = imgdiff::BackgroundModel::Create(static_frames(7));
  REQUIRE(model);
  const std::vector<std::uint8_t> bytes = model->bytes();
  const auto back = imgdiff::BackgroundModel::Read(bytes.data(), bytes.size(), "test");
  REQUIRE(back.image_size() == model->image_size());
  REQUIRE(back.frames() == 7);
  REQUIRE(cv::norm(back.median(), model->median(), cv::NORM_INF) == 0);
  REQUIRE(cv::norm(back.spread(), model->spread(), cv::NORM_INF) < 1e-4);
  for (std::size_t cut : {std::size_t(0), std::size_t(3), std::size_t(20), bytes.size() - 1})
    REQUIRE_THROWS_AS(imgdiff::BackgroundModel::Read(bytes.data(), cut, "test"), IoError);
  auto newer = bytes;
  newer[0] = 9;
  REQUIRE_THROWS_WITH(imgdiff::BackgroundModel::Read(newer.data(), newer.size(), "m.map"),
                      Catch::Contains("m.map") && Catch::Contains("newer changedet"));
  auto longer = bytes;
  longer.push_back(0);
  REQUIRE_THROWS_WITH(imgdiff::BackgroundModel::Read(longer.data(), longer.size(), "m.map"), Catch::Contains("trailing"));
  // An image size smaller than the stored median is refused.
  auto shrunk = bytes;
  shrunk[4] = 10, shrunk[5] = 0, shrunk[6] = 0, shrunk[7] = 0;
  REQUIRE_THROWS_WITH(imgdiff::BackgroundModel::Read(shrunk.data(), shrunk.size(), "m.map"), Catch::Contains("larger than"));
}

TEST_CASE("change_blobs: connected areas above the threshold, highest first, small ones dropped", "[image_difference]") {
  cv::Mat e(100, 120, CV_32F, cv::Scalar(0));
  e(cv::Rect(10, 10, 20, 15)).setTo(cv::Scalar(5));
  e.at<float>(12, 14) = 9;
  e(cv::Rect(60, 50, 30, 30)).setTo(cv::Scalar(12));
  e(cv::Rect(100, 90, 2, 2)).setTo(cv::Scalar(50));  // 4 pixels: below min_area
  const auto blobs = imgdiff::change_blobs(e, 4.0f, 16);
  REQUIRE(blobs.size() == 2);
  REQUIRE(blobs[0].peak_value == 12);
  REQUIRE(blobs[0].box.x0 == 60);
  REQUIRE(blobs[0].box.x1 == 90);
  REQUIRE(blobs[0].area == 900);
  REQUIRE(blobs[1].peak_value == 9);
  REQUIRE(blobs[1].peak.x == 14);
  REQUIRE(blobs[1].peak.y == 12);
  REQUIRE(blobs[1].box.y1 == 25);
  REQUIRE(imgdiff::change_blobs(e, 100.0f, 1).empty());
  REQUIRE_THROWS_WITH(imgdiff::change_blobs(cv::Mat(), 1.0f, 1), Catch::Contains("CV_32F"));
  REQUIRE_THROWS_WITH(imgdiff::change_blobs(e, 1.0f, 0), Catch::Contains("min_area"));
  // With an extent threshold: a blob is the area >= it around evidence >= the threshold. A
  // halo of 3 around the second blob joins it; a patch of 3 touching nothing >= 4 is no blob.
  e(cv::Rect(5, 5, 35, 30)).setTo(cv::Scalar(3), e(cv::Rect(5, 5, 35, 30)) < 3);
  e(cv::Rect(5, 70, 20, 20)).setTo(cv::Scalar(3));
  const auto grown = imgdiff::change_blobs(e, 4.0f, 16, 2.5f);
  REQUIRE(grown.size() == 2);
  REQUIRE(grown[1].peak_value == 9);
  REQUIRE(grown[1].area == 35 * 30);
  REQUIRE((grown[1].box.x0 == 5 && grown[1].box.y0 == 5 && grown[1].box.x1 == 40 && grown[1].box.y1 == 35));
  REQUIRE(grown[0].area == 900);  // nothing around it
  const auto same = imgdiff::change_blobs(e, 4.0f, 16, 4.0f);  // = the threshold: the plain blobs
  REQUIRE(same.size() == 2);
  REQUIRE(same[1].area == 20 * 15);
  REQUIRE_THROWS_WITH(imgdiff::change_blobs(e, 4.0f, 16, 5.0f), Catch::Contains("at most threshold"));
  imgdiff::RegisteredEvidenceOptions o;
  o.peak_extent_threshold = o.blob_threshold + 1;
  REQUIRE_THROWS_WITH(o.check(), Catch::Contains("peak_extent_threshold"));
}
