// The verified scorer, probe points and change regions on images with a known change.
#include <numeric>

#include <opencv2/imgproc.hpp>

#include "changedet/sbow.hpp"
#include "test_util.hpp"

using namespace changedet;
using namespace changedet::sbow;

namespace {

// A textured scene (smooth random blobs, strong corners), cropped at an offset so that two
// crops are two views of one planar scene.
cv::Mat scene_crop(int dx, int dy, int seed = 3) {
  cv::Mat big(560, 720, CV_8U);
  cv::RNG rng(seed);
  rng.fill(big, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(big, big, cv::Size(), 3.0);
  cv::normalize(big, big, 0, 255, cv::NORM_MINMAX);
  for (int k = 0; k < 260; ++k) {  // rectangles: corners for Harris-Laplace
    const cv::Point p(rng.uniform(0, 700), rng.uniform(0, 540));
    cv::rectangle(big, cv::Rect(p, cv::Size(rng.uniform(6, 30), rng.uniform(6, 30))),
                  cv::Scalar(rng.uniform(0, 255)), cv::FILLED);
  }
  return big(cv::Rect(40 + dx, 40 + dy, 640, 480)).clone();
}

// The change: a patch of another texture pasted into the query.
const cv::Rect kChange(380, 150, 110, 90);

struct Pair {
  FeatureExtractor extractor;
  cv::Mat reference_image, query_image;
  ImageFeatures reference, query;
};

const Pair& pair() {
  static const Pair p = [] {
    Pair q;
    q.reference_image = scene_crop(0, 0);
    q.query_image = scene_crop(7, 4);
    scene_crop(0, 0, 11)(kChange).copyTo(q.query_image(kChange));
    q.reference = q.extractor.extract(q.reference_image);
    q.reference.frame = 5;
    q.query = q.extractor.extract(q.query_image);
    return q;
  }();
  return p;
}

// Mean score inside and outside the change (margins of 8 px around it left out).
std::pair<double, double> inside_outside(const std::vector<FeatureScore>& s) {
  double in = 0, out = 0;
  int ni = 0, no = 0;
  const cv::Rect grown(kChange.x - 8, kChange.y - 8, kChange.width + 16, kChange.height + 16);
  for (const FeatureScore& f : s) {
    const cv::Point2f p(f.x, f.y);
    if (kChange.contains(p)) in += f.likelihood, ++ni;
    else if (!grown.contains(p)) out += f.likelihood, ++no;
  }
  REQUIRE(ni >= 5);
  REQUIRE(no >= 50);
  return {in / ni, out / no};
}

}  // namespace

TEST_CASE("score_verified scores the pasted patch above the static scene", "[sbow][verified]") {
  const Pair& p = pair();
  VerifiedScoreStats st;
  const auto s = score_verified(p.query, {&p.reference}, nullptr, {}, {}, &st);
  REQUIRE(s.size() == p.query.size());
  REQUIRE(st.references_used == 1);
  REQUIRE(st.inliers >= 30);
  const auto [in, out] = inside_outside(s);
  INFO("mean score inside " << in << ", outside " << out << "; " << st.inliers << " inliers");
  REQUIRE(in > out + 10);  // bits
  // Static features are explained by the reference's feature at their own place.
  int explained = 0, static_count = 0;
  for (const FeatureScore& f : s) {
    if (kChange.contains(cv::Point2f(f.x, f.y))) continue;
    ++static_count;
    if (f.hamming >= 0 && f.hamming < 20 && f.reference_frame == 5) ++explained;
  }
  REQUIRE(explained > static_count / 3);
  // The paper's L alone separates them less well than the verified score.
  ScorerOptions paper;
  const auto l = score(p.query, {&p.reference}, nullptr, paper);
  const auto [lin, lout] = inside_outside(l);
  INFO("paper L inside " << lin << ", outside " << lout);
  REQUIRE(in - out > lin - lout);
}

TEST_CASE("score_verified: the chance correction raises costs chosen from many candidates, never lowers one",
          "[sbow][verified]") {
  const Pair& p = pair();
  VerifiedScorerOptions raw, corrected;
  raw.chance_correction = false;
  raw.support_weight = corrected.support_weight = 0;  // each feature's own cost
  raw.paper_weight = corrected.paper_weight = 0;
  const auto a = score_verified(p.query, {&p.reference}, nullptr, {}, raw);
  const auto b = score_verified(p.query, {&p.reference}, nullptr, {}, corrected);
  REQUIRE(a.size() == b.size());
  int raised = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    // The best of n >= 2 unrelated codes is likelier close than one: the corrected cost is
    // never below the raw one, and never above chance (B / 2 with chance_cap 0.5).
    REQUIRE(b[i].likelihood >= a[i].likelihood - 1e-4f);
    REQUIRE(b[i].likelihood <= std::max(a[i].likelihood, p.query.codes.bits() / 2.0f) + 1e-4f);
    REQUIRE(b[i].hamming == a[i].hamming);  // FeatureScore::hamming stays the raw distance
    raised += b[i].likelihood > a[i].likelihood + 0.01f;
  }
  REQUIRE(raised > 0);
  // The pasted patch still scores above the static scene, by at least as much.
  const auto [in_a, out_a] = inside_outside(a);
  const auto [in_b, out_b] = inside_outside(b);
  INFO("raw " << in_a << " / " << out_a << ", corrected " << in_b << " / " << out_b);
  REQUIRE(in_b - out_b > 10);
  VerifiedScorerOptions bad;
  bad.chance_cap = 0;
  REQUIRE_THROWS_WITH(score_verified(p.query, {&p.reference}, nullptr, {}, bad), Catch::Contains("chance_cap"));
}

TEST_CASE("score_verified: no references, no features and bad input", "[sbow][verified]") {
  const Pair& p = pair();
  // Nothing to explain a feature: every one gets the same (chance) score, no error.
  const auto none = score_verified(p.query, {}, nullptr);
  REQUIRE(none.size() == p.query.size());
  for (const auto& f : none) REQUIRE(f.likelihood == none.front().likelihood);
  ImageFeatures empty;
  empty.image_width = 640;
  empty.image_height = 480;
  empty.codes = BinaryCodes(128, 0);
  REQUIRE(score_verified(empty, {&p.reference}, nullptr).empty());
  REQUIRE_THROWS_WITH(score_verified(p.query, {nullptr}, nullptr), Catch::Contains("reference 0 is null"));
  ImageFeatures other = p.reference;
  other.codes = BinaryCodes(64, other.size());
  REQUIRE_THROWS_WITH(score_verified(p.query, {&other}, nullptr), Catch::Contains("64-bit codes"));
  ImageFeatures sizeless = p.query;
  sizeless.image_width = 0;
  REQUIRE_THROWS_WITH(score_verified(sizeless, {&p.reference}, nullptr), Catch::Contains("image size"));
  VerifiedScorerOptions bad;
  bad.support_weight = 2;
  REQUIRE_THROWS_WITH(score_verified(p.query, {&p.reference}, nullptr, {}, bad), Catch::Contains("support_weight"));
  bad = {};
  bad.ratio = 0;
  REQUIRE_THROWS_WITH(bad.check(), Catch::Contains("ratio"));
}

TEST_CASE("add_probe_points carries the reference's keypoints into the query", "[sbow][verified]") {
  const Pair& p = pair();
  std::size_t added = 0;
  const ImageFeatures probed = add_probe_points(p.query_image, p.query, {&p.reference}, p.extractor, {}, &added);
  REQUIRE(added > 50);
  REQUIRE(probed.size() == p.query.size() + added);
  REQUIRE(probed.codes.size() == probed.size());
  // The query's own features come first, unchanged.
  for (std::size_t i = 0; i < p.query.size(); ++i) REQUIRE(probed.keypoints[i].x == p.query.keypoints[i].x);
  // A probe lands where its reference keypoint is seen in the query: shifted by the views'
  // offset (the query crop starts 7 px right, 4 px down: a point moves by (-7, -4)).
  int near_shifted = 0;
  for (std::size_t i = p.query.size(); i < probed.size(); ++i) {
    const Keypoint& k = probed.keypoints[i];
    REQUIRE((k.x >= 0 && k.x < 640 && k.y >= 0 && k.y < 480 && k.scale > 0));
    for (const Keypoint& r : p.reference.keypoints)
      if (std::abs(r.x - 7 - k.x) < 1.5f && std::abs(r.y - 4 - k.y) < 1.5f) {
        ++near_shifted;
        break;
      }
  }
  REQUIRE(near_shifted > 0.8 * added);
  // detect_verified: one geometry for both, the same points.
  const VerifiedDetection vd = detect_verified(p.query_image, p.query, {&p.reference}, p.extractor, nullptr);
  REQUIRE(vd.points.size() == probed.size());
  REQUIRE(vd.scores.size() == vd.points.size());
  REQUIRE(vd.probes == added);
  const auto [in, out] = inside_outside(vd.scores);
  REQUIRE(in > out + 10);
  VerifiedScorerOptions off;
  off.probes = false;
  REQUIRE(detect_verified(p.query_image, p.query, {&p.reference}, p.extractor, nullptr, {}, off).probes == 0);
  REQUIRE_THROWS_WITH(add_probe_points(scene_crop(0, 0)(cv::Rect(0, 0, 320, 240)).clone(), p.query,
                                       {&p.reference}, p.extractor),
                      Catch::Contains("320x240"));
}

TEST_CASE("prepare_verified then finish_verified equals detect_verified", "[sbow][verified]") {
  const Pair& p = pair();
  // Extra points at scales from the finest octave to the coarsest the image has: a
  // separate pass over the scale space must describe them as the joint one does.
  std::vector<Keypoint> extra;
  const float scales[] = {1.2f, 2.5f, 5.0f, 11.0f, 24.0f, 40.0f};
  for (int k = 0; k < 6; ++k) {
    Keypoint e;
    e.x = 200.0f + 45.0f * k + 0.37f;
    e.y = 240.0f - 13.0f * k;
    e.scale = scales[k];
    extra.push_back(e);
  }
  const std::vector<const ImageFeatures*> refs{&p.reference};
  for (const bool with_extra : {false, true}) {
    const std::vector<Keypoint> ex = with_extra ? extra : std::vector<Keypoint>{};
    const VerifiedDetection joint = detect_verified(p.query_image, p.query, refs, p.extractor, nullptr, {}, {}, ex);
    VerifiedPlan plan = prepare_verified(p.query_image, p.query, refs, p.extractor);
    REQUIRE(plan.probes() > 50);
    REQUIRE(plan.points().size() == p.query.size() + plan.probes());
    const VerifiedDetection split = finish_verified(std::move(plan), p.query_image, p.extractor, nullptr, {}, ex);
    REQUIRE(split.probes == joint.probes);
    REQUIRE(split.points.size() == joint.points.size());
    REQUIRE(split.points.codes.size() == joint.points.codes.size());
    for (std::size_t i = 0; i < joint.points.size(); ++i) {
      REQUIRE(split.points.keypoints[i].x == joint.points.keypoints[i].x);
      REQUIRE(split.points.keypoints[i].scale == joint.points.keypoints[i].scale);
      REQUIRE(hamming(split.points.codes, i, joint.points.codes, i) == 0);
    }
    REQUIRE(split.scores.size() == joint.scores.size());
    for (std::size_t i = 0; i < joint.scores.size(); ++i) REQUIRE(split.scores[i].likelihood == joint.scores[i].likelihood);
    REQUIRE(split.stats.query_features == joint.stats.query_features);
  }
  // A plan is used once; an image of another size is refused.
  VerifiedPlan plan = prepare_verified(p.query_image, p.query, refs, p.extractor);
  REQUIRE_THROWS_WITH(finish_verified(std::move(plan), p.query_image(cv::Rect(0, 0, 320, 240)).clone(), p.extractor,
                                      nullptr),
                      Catch::Contains("320x240"));
  VerifiedPlan used = prepare_verified(p.query_image, p.query, refs, p.extractor);
  VerifiedPlan moved = std::move(used);
  REQUIRE_THROWS_WITH(used.points(), Catch::Contains("used up"));
  (void)finish_verified(std::move(moved), p.query_image, p.extractor, nullptr);
  REQUIRE_THROWS_WITH(finish_verified(std::move(moved), p.query_image, p.extractor, nullptr), Catch::Contains("used up"));
}

TEST_CASE("group_regions groups nearby high scores and boxes them", "[sbow][regions]") {
  std::vector<FeatureScore> s;
  const auto add = [&](float x, float y, float score) {
    FeatureScore f;
    f.x = x, f.y = y, f.scale = 2, f.likelihood = score;
    s.push_back(f);
  };
  for (int k = 0; k < 5; ++k) add(100 + 6 * k, 100 + 3 * k, 60 + k);  // a cluster
  add(400, 300, 58);                                                // a lone strong feature
  add(402, 302, 20);                                                // a weak neighbour: not a member
  for (int k = 0; k < 20; ++k) add(10 + 30 * k, 450, 10);           // static background
  RegionOptions o;  // min_score 50, link 0.04 * 640 = 25.6 px
  const auto regions = group_regions(s, cv::Size(640, 480), o);
  REQUIRE(regions.size() == 2);
  REQUIRE(regions[0].features == 5);  // the cluster first: best 64 plus the others' evidence
  REQUIRE(regions[0].score > 64);
  REQUIRE(regions[0].box.contains(100, 100));
  REQUIRE(regions[0].box.contains(124, 112));
  REQUIRE(regions[0].box.x0 == Approx(100 - 1.5 * 2));
  REQUIRE(regions[1].features == 1);
  REQUIRE(regions[1].score == Approx(58));
  REQUIRE(regions[1].members == std::vector<int>{5});
  // Boxes are clipped to the image.
  add(639, 479, 70);
  const auto clipped = group_regions(s, cv::Size(640, 480), o);
  for (const auto& g : clipped) REQUIRE((g.box.x1 <= 640 && g.box.y1 <= 480 && g.box.x0 >= 0 && g.box.y0 >= 0));
  REQUIRE(group_regions({}, cv::Size(640, 480)).empty());
  REQUIRE_THROWS_WITH(group_regions(s, cv::Size(0, 480)), Catch::Contains("image size"));
  s[0].likelihood = NAN;
  REQUIRE_THROWS_WITH(group_regions(s, cv::Size(640, 480)), Catch::Contains("feature 0"));
  RegionOptions bad;
  bad.link = 0;
  REQUIRE_THROWS_WITH(bad.check(), Catch::Contains("link"));
}

TEST_CASE("render_overlay draws the change regions", "[sbow][regions]") {
  const cv::Mat img(120, 160, CV_8UC3, cv::Scalar(90, 90, 90));
  std::vector<FeatureScore> s(1);
  s[0].x = 50, s[0].y = 50, s[0].scale = 2, s[0].likelihood = 1;
  ChangeRegion g;
  g.box = Box(20, 30, 80, 90);
  g.score = 60;
  g.features = 1;
  const cv::Mat plain = render_overlay(img, s);
  const cv::Mat with = render_overlay(img, s, {}, {}, {g});
  REQUIRE(cv::norm(plain, with, cv::NORM_L1) > 0);
  // Magenta on the box's left edge.
  const cv::Vec3b px = with.at<cv::Vec3b>(60, 20);
  REQUIRE((px[0] > 200 && px[1] < 60 && px[2] > 200));
  OverlayOptions none;
  none.regions = 0;
  REQUIRE(cv::norm(plain, render_overlay(img, s, {}, none, {g}), cv::NORM_L1) == 0);
}

TEST_CASE("score_verified and group_regions: finite keypoints far outside the image do no harm", "[sbow][verified][fuzz]") {
  // Found by fuzz_map_load in CI: a map's keypoint at x = 3.4e26 (finite, so it loaded) made
  // the scorer's point grid cast 3.4e26 to int (undefined behaviour). Maps now refuse
  // keypoints outside their image; the grid clamps before it casts, whatever it is given.
  const Pair& p = pair();
  ImageFeatures far_ref = p.reference;
  far_ref.keypoints[0].x = 3.40709e26f;
  far_ref.keypoints[1].y = -2e30f;
  far_ref.keypoints[2].x = 3e38f, far_ref.keypoints[2].y = -3e38f;
  ImageFeatures far_query = p.query;
  far_query.keypoints[0].x = -3e38f;
  far_query.keypoints[1].x = 3e38f, far_query.keypoints[1].y = 3e38f;
  const auto s = score_verified(far_query, {&far_ref, &p.reference}, nullptr);
  REQUIRE(s.size() == far_query.size());
  for (const auto& f : s) REQUIRE(std::isfinite(f.likelihood));
  std::vector<FeatureScore> spread = s;
  spread[2].x = 1e30f, spread[3].y = -1e30f;
  const auto regions = group_regions(spread, cv::Size(640, 480));
  for (const auto& r : regions) REQUIRE(std::isfinite(r.score));
}
