// Options of the changedet facade (changedet/changedet.hpp includes every part).
#pragma once

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <sstream>
#include <string>

#include <opencv2/core.hpp>

#include "changedet/bolcf.hpp"
#include "changedet/core.hpp"
#include "changedet/egomotion.hpp"
#include "changedet/image_difference.hpp"
#include "changedet/motion_prior.hpp"
#include "changedet/sbow.hpp"

namespace changedet {

/// The change scorers a query can be scored with (docs/scoring.md). Image-difference
/// baselines (flow_difference, median_background) need the map's images and live in the
/// evaluation only.
enum class Scorer {
  Verified,      ///< changedet's default: geometry-verified, query-calibrated, pooled (sbow::score_verified)
  Paper,         ///< SPEC.md's L with the motion prior
  PaperNoPrior,  ///< SPEC.md's L without it
  Random,        ///< a seeded uniform score per feature (chance)
};

inline const char* scorer_name(Scorer s) {
  switch (s) {
    case Scorer::Verified: return "verified";
    case Scorer::Paper: return "paper";
    case Scorer::PaperNoPrior: return "paper_noprior";
    case Scorer::Random: return "random";
  }
  return "?";
}

/// "verified" (or "default"), "paper", "paper_noprior", "random"; throws std::invalid_argument.
inline Scorer parse_scorer(const std::string& name) {
  if (name == "verified" || name == "default") return Scorer::Verified;
  if (name == "paper") return Scorer::Paper;
  if (name == "paper_noprior") return Scorer::PaperNoPrior;
  if (name == "random") return Scorer::Random;
  throw std::invalid_argument("unknown scorer '" + name + "' (verified, default, paper, paper_noprior, random)");
}

/// Whether `name` is a scorer evaluate_tasks can compare: parse_scorer's names and the image
/// baselines "flow_difference" and "median_background".
inline bool is_evaluation_scorer(const std::string& name) {
  if (name == "flow_difference" || name == "median_background") return true;
  try {
    parse_scorer(name);
    return true;
  } catch (const std::invalid_argument&) {
    return false;
  }
}

/// Every parameter of the pipeline, grouped per component (defaults = SPEC.md).
struct ChangeDetectorOptions {
  EgoMotionOptions egomotion;          ///< VO, curvature window L, Tc, keyframe step
  MotionPriorOptions motion_prior;     ///< N, rounds, words, Tm, unit offset
  BolcfOptions bolcf;                  ///< local features + vocabulary (2^20 words max)
  QueryOptions localization;           ///< R = top_r and the fast NBNN search
  sbow::HarrisLaplaceOptions detector; ///< SBoW keypoints
  int bits = 128;                      ///< B, bits per binary SIFT code
  std::uint64_t projection_seed = sbow::RandomProjection::kDefaultSeed;
  sbow::ScorerOptions scorer;          ///< K, motion prior on/off, skip on anomaly keyframes (paper scorer)
  Scorer scorer_kind = Scorer::Verified;   ///< which scorer detect uses
  sbow::VerifiedScorerOptions verified;    ///< the verified scorer's parameters
  sbow::RegionOptions regions;             ///< grouping scored features into change regions
  /// A static camera's background model: made by build_map when the map's frames are one
  /// static viewpoint, kept in the map, and then part of the default scorer's evidence and
  /// the source of its change regions (docs/scoring.md, "Static cameras").
  imgdiff::BackgroundModelOptions background;
  /// A moving camera's image evidence: the reference keyframes' images (read from the map's
  /// frame paths) registered onto the query, part of the default scorer's evidence and the
  /// source of its change regions (docs/scoring.md, "Registered references").
  imgdiff::RegisteredEvidenceOptions registered;
  /// build_map calibrates the default scorer on this many of its keyframes (0: no
  /// calibration), each against its calibration_references nearest other keyframes.
  int calibration_keyframes = 24;
  int calibration_references = 3;
  bool learn_motion_prior = true;      ///< false: build without a prior (ablation)
  /// Used when the sequence has no calib.txt: fx = fy = focal_guess * image width.
  double focal_guess = 0.8;
  /// build_map with a frame whose image is missing or undecodable: Fail (an IoError naming
  /// the file) or Skip (the map is built from the readable frames; MapBuildStats lists the others).
  UnreadableFrames unreadable_frames = UnreadableFrames::Fail;
  /// Independent stages at once on two threads: detect localizes while it extracts the
  /// query's SBoW features, and build_map indexes the frames for BoLCF while the odometry
  /// runs (when the vocabulary is given). Only with 2+ hardware threads, and a detect runs
  /// its stages one after another while another detect of the process is in flight (the
  /// cores are then busy already). false: one stage after another (the bench baseline).
  /// Results are the same either way.
  bool concurrent_stages = true;

  void check() const {
    egomotion.check();
    motion_prior.check();
    bolcf.features.check();
    bolcf.vocabulary.check();
    localization.check();
    detector.check();
    scorer.check();
    verified.check();
    regions.check();
    background.check();
    registered.check();
    CHANGEDET_CHECK(calibration_keyframes >= 0 && calibration_keyframes <= 100000,
                    "calibration_keyframes must be in [0, 100000], got " << calibration_keyframes);
    CHANGEDET_CHECK(calibration_references >= 1 && calibration_references <= 100,
                    "calibration_references must be in [1, 100], got " << calibration_references);
    CHANGEDET_CHECK(bits >= 16 && bits <= 256, "bits (B) must be in [16, 256], got " << bits);
    CHANGEDET_CHECK(focal_guess > 0 && std::isfinite(focal_guess), "focal_guess must be > 0, got " << focal_guess);
  }

  /// The parameters as JSON (stored in the map, shown by `changedet map info`).
  Json to_json() const {
    Json p = Json::object();
    p["R"] = localization.top_r;
    p["K"] = scorer.k;
    p["B"] = bits;
    p["Tm"] = motion_prior.tm;  // 0 = calibrated when the map was built (map info shows the value)
    p["Tm_false_alarm"] = motion_prior.tm_false_alarm;
    p["motion_all_offsets"] = motion_prior.all_offsets;
    p["Tc"] = egomotion.curvature_threshold_deg;
    p["L"] = egomotion.curvature_window;
    p["N"] = motion_prior.database_size;
    p["rounds"] = motion_prior.rounds;
    p["words"] = motion_prior.words;
    p["vocab"] = bolcf.vocabulary.words;
    p["keyframe_step"] = egomotion.keyframe_step;
    p["keyframe_mode"] = egomotion.keyframe_mode == KeyframeMode::EveryN ? "every_n" : "track_survival";
    p["motion_prior"] = learn_motion_prior && scorer.use_motion_prior;
    p["skip_prior_on_anomaly_keyframes"] = scorer.skip_prior_on_anomaly_keyframes;
    p["projection_seed"] = static_cast<double>(projection_seed);
    p["local_features"] = bolcf.features.to_json();
    p["scorer"] = scorer_name(scorer_kind);
    return p;
  }
};

/// Sets one parameter by its SPEC.md name from text (what `--set KEY=VALUE` and the YAML
/// reader use): R, K, B, Tm (0 = calibrated), Tm_false_alarm, motion_all_offsets (0/1), Tc, L, N,
/// rounds, words, vocab, keyframe_step, keyframe_mode
/// ("every_n" | "track_survival"), motion_prior (0/1), skip_prior_on_anomaly_keyframes (0/1),
/// projection_seed, bolcf_image_width, unreadable_frames ("fail" | "skip"), concurrent_stages (0/1), scorer
/// (verified | default | paper | paper_noprior | random), the verified scorer's
/// verified_<field> (ratio, max_match_bits, min_inliers, epipolar, flow_neighbours,
/// search_radius, max_search_radius, scale_tolerance, support_radius, support_neighbours,
/// support_weight), region_<field> (min_score, link, box_margin) and the static camera's
/// calibration_keyframes, calibration_references, background_<field> (enabled, frames, max_typical_difference, max_side, noise_floor, sigma,
/// blob_threshold, blob_min_area, weight, shadow_min_ratio, shadow_max_ratio,
/// shadow_correlation, shadow_weight), the moving camera's registered_<field> (enabled,
/// references, working_width, normalise_sigma, contrast_floor, sigma, blob_threshold, blob_min_area,
/// weight, max_evidence, max_residual) and verified_chance_correction / verified_chance_cap. Throws
/// std::invalid_argument naming the key or value.
inline void set_option(ChangeDetectorOptions& o, const std::string& key, const std::string& value) {
  const auto number = [&]() {
    char* end = nullptr;
    const double v = std::strtod(value.c_str(), &end);
    CHANGEDET_CHECK(!value.empty() && *end == '\0' && std::isfinite(v),
                    "option '" << key << "': expected a number, got '" << value << "'");
    return v;
  };
  const auto integer = [&]() {
    const double v = number();
    CHANGEDET_CHECK(std::floor(v) == v && std::fabs(v) < 2e9, "option '" << key << "': expected an integer, got '" << value << "'");
    return static_cast<int>(v);
  };
  const auto flag = [&]() {
    const int v = integer();
    CHANGEDET_CHECK(v == 0 || v == 1, "option '" << key << "': expected 0 or 1, got '" << value << "'");
    return v == 1;
  };
  if (key == "R") o.localization.top_r = integer();
  else if (key == "knn_words") o.localization.knn_words = integer();
  else if (key == "tree_checks") o.localization.tree_checks = integer();
  else if (key == "max_rerank") o.localization.max_rerank = integer();
  else if (key == "K") o.scorer.k = integer();
  else if (key == "B") o.bits = integer();
  else if (key == "Tm") o.motion_prior.tm = number();
  else if (key == "Tm_false_alarm") o.motion_prior.tm_false_alarm = number();
  else if (key == "motion_all_offsets") o.motion_prior.all_offsets = flag();
  else if (key == "Tc") o.egomotion.curvature_threshold_deg = number();
  else if (key == "L") o.egomotion.curvature_window = integer();
  else if (key == "N") o.motion_prior.database_size = integer();
  else if (key == "rounds") o.motion_prior.rounds = integer();
  else if (key == "words") o.motion_prior.words = integer();
  else if (key == "vocab") o.bolcf.vocabulary.words = integer();
  else if (key == "keyframe_step") o.egomotion.keyframe_step = integer();
  else if (key == "bolcf_image_width") o.bolcf.features.image_width = integer();
  else if (key == "projection_seed") {
    // Digits are read exactly (all 64 bits); other numbers ("1e6") as a double below 2^64
    // (fuzz_options finding: 1e20 was cast to uint64, undefined behaviour).
    if (!value.empty() && value.find_first_not_of("0123456789") == std::string::npos) {
      errno = 0;
      const unsigned long long v = std::strtoull(value.c_str(), nullptr, 10);
      CHANGEDET_CHECK(errno != ERANGE, "option 'projection_seed': " << value << " does not fit 64 bits");
      o.projection_seed = v;
    } else {
      const double v = number();
      CHANGEDET_CHECK(v >= 0 && std::floor(v) == v && v < 18446744073709551616.0,
                      "option 'projection_seed': expected an integer in [0, 2^64), got '" << value << "'");
      o.projection_seed = static_cast<std::uint64_t>(v);
    }
  } else if (key == "unreadable_frames") {
    CHANGEDET_CHECK(value == "fail" || value == "skip",
                    "option 'unreadable_frames': expected fail or skip, got '" << value << "'");
    o.unreadable_frames = value == "skip" ? UnreadableFrames::Skip : UnreadableFrames::Fail;
  } else if (key == "scorer") o.scorer_kind = parse_scorer(value);
  else if (key == "verified_ratio") o.verified.ratio = number();
  else if (key == "verified_max_match_bits") o.verified.max_match_bits = number();
  else if (key == "verified_min_inliers") o.verified.min_inliers = integer();
  else if (key == "verified_ransac_iterations") o.verified.ransac_iterations = integer();
  else if (key == "verified_probes") o.verified.probes = flag();
  else if (key == "verified_probe_spacing") o.verified.probe_spacing = number();
  else if (key == "verified_max_probes") o.verified.max_probes = integer();
  else if (key == "verified_support_fill") o.verified.support_fill = flag();
  else if (key == "verified_probe_min_inliers") o.verified.probe_min_inliers = integer();
  else if (key == "verified_reference_inlier_share") o.verified.reference_inlier_share = number();
  else if (key == "verified_probe_inlier_share") o.verified.probe_inlier_share = number();
  else if (key == "verified_epipolar") o.verified.epipolar = number();
  else if (key == "verified_flow_neighbours") o.verified.flow_neighbours = integer();
  else if (key == "verified_search_radius") o.verified.search_radius = number();
  else if (key == "verified_max_search_radius") o.verified.max_search_radius = number();
  else if (key == "verified_scale_tolerance") o.verified.scale_tolerance = number();
  else if (key == "verified_support_radius") o.verified.support_radius = number();
  else if (key == "verified_support_neighbours") o.verified.support_neighbours = integer();
  else if (key == "verified_support_weight") o.verified.support_weight = number();
  else if (key == "verified_paper_weight") o.verified.paper_weight = number();
  else if (key == "verified_chance_correction") o.verified.chance_correction = flag();
  else if (key == "verified_chance_cap") o.verified.chance_cap = number();
  else if (key == "region_min_z") o.regions.min_z = static_cast<float>(number());
  else if (key == "region_min_score") o.regions.min_score = static_cast<float>(number());
  else if (key == "region_link") o.regions.link = number();
  else if (key == "region_box_margin") o.regions.box_margin = number();
  else if (key == "calibration_keyframes") o.calibration_keyframes = integer();
  else if (key == "calibration_references") o.calibration_references = integer();
  else if (key == "background_enabled") o.background.enabled = flag();
  else if (key == "registered_enabled") o.registered.enabled = flag();
  else if (key == "registered_references") o.registered.references = integer();
  else if (key == "registered_working_width") o.registered.working_width = integer();
  else if (key == "registered_flow") o.registered.flow = value;
  else if (key == "registered_normalise_sigma") o.registered.normalise_sigma = number();
  else if (key == "registered_contrast_floor") o.registered.contrast_floor = number();
  else if (key == "registered_sigma") o.registered.sigma = number();
  else if (key == "registered_blob_threshold") o.registered.blob_threshold = static_cast<float>(number());
  else if (key == "registered_blob_min_area") o.registered.blob_min_area = integer();
  else if (key == "registered_peak_extent_threshold") o.registered.peak_extent_threshold = static_cast<float>(number());
  else if (key == "registered_weight") o.registered.weight = number();
  else if (key == "registered_max_evidence") o.registered.max_evidence = static_cast<float>(number());
  else if (key == "registered_max_residual") o.registered.max_residual = number();
  else if (key == "background_frames") o.background.frames = integer();
  else if (key == "background_max_typical_difference") o.background.max_typical_difference = number();
  else if (key == "background_max_side") o.background.max_side = integer();
  else if (key == "background_noise_floor") o.background.noise_floor = number();
  else if (key == "background_sigma") o.background.sigma = number();
  else if (key == "background_blob_threshold") o.background.blob_threshold = static_cast<float>(number());
  else if (key == "background_blob_min_area") o.background.blob_min_area = integer();
  else if (key == "background_weight") o.background.weight = number();
  else if (key == "background_shadow_min_ratio") o.background.shadow_min_ratio = number();
  else if (key == "background_shadow_max_ratio") o.background.shadow_max_ratio = number();
  else if (key == "background_shadow_correlation") o.background.shadow_correlation = number();
  else if (key == "background_shadow_weight") o.background.shadow_weight = number();
  else if (key == "concurrent_stages") o.concurrent_stages = flag();
  else if (key == "motion_prior") o.learn_motion_prior = o.scorer.use_motion_prior = flag();
  else if (key == "skip_prior_on_anomaly_keyframes") o.scorer.skip_prior_on_anomaly_keyframes = flag();
  else if (key == "keyframe_mode") {
    CHANGEDET_CHECK(value == "every_n" || value == "track_survival",
                    "option 'keyframe_mode': expected every_n or track_survival, got '" << value << "'");
    o.egomotion.keyframe_mode = value == "every_n" ? KeyframeMode::EveryN : KeyframeMode::TrackSurvival;
  } else {
    CHANGEDET_CHECK(false, "unknown option '" << key << "'");
  }
}

/// Reads options from a YAML (or JSON; not XML) file through cv::FileStorage: the keys of
/// set_option, plus a `bolcf` mapping (docs/bolcf.md). Unknown keys are an error (typos
/// must not pass silently); errors are IoError naming the file.
inline ChangeDetectorOptions read_options_file(const std::string& path, ChangeDetectorOptions o = {}) {
  // Checked before OpenCV parses it (core/file_storage.hpp: a size limit, one YAML document).
  const cv::FileStorage fs = open_file_storage(path, "options file");
  const cv::FileNode root = fs.root();
  // A file that is empty or holds no mapping sets nothing; any other top-level node (a list,
  // a lone value) is an error: keys() would assert (fuzz_options finding).
  if (root.empty() || root.isNone()) {
    o.check();
    return o;
  }
  CHANGEDET_IO_CHECK(root.isMap(), path << ": expected a mapping of options (KEY: VALUE), found a "
                                        << (root.isSeq() ? "list" : "single value"));
  try {
    if (!root["bolcf"].empty()) o.bolcf = BolcfOptions::from_config_file(path);
    for (const auto& key : root.keys()) {
      if (key == "bolcf") continue;
      const cv::FileNode n = root[key];
      std::string value;
      if (n.isInt()) {
        value = std::to_string(static_cast<int>(n));
      } else if (n.isReal()) {
        std::ostringstream os;
        os.precision(17);
        os << static_cast<double>(n);
        value = os.str();
      } else if (n.isString()) {
        value = static_cast<std::string>(n);
      } else {
        throw std::invalid_argument("option '" + key + "' must be a number or a string");
      }
      set_option(o, key, value);
    }
    o.check();
  } catch (const std::invalid_argument& e) {
    throw IoError(path + ": " + e.what());
  } catch (const cv::Exception& e) {
    throw IoError(path + ": cannot read options: " + e.what());
  }
  return o;
}

}  // namespace changedet
