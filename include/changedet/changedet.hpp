// changedet facade: composes the four components into the paper's pipeline.
//
//   changedet::ChangeDetector det;                       // Options: SPEC.md defaults
//   det.build_map(*changedet::Sequence::Open("route/")); // VO, motion prior, BoLCF, SBoW
//   det.save("route.map");
//   auto map = changedet::ChangeDetector::load("route.map");
//   auto result = map.detect(cv::imread("query.png"));   // every feature's likelihood
//
// Header-only: the components live in the library; this file only wires them.
#pragma once

#include "changedet/facade/options.hpp"   // ChangeDetectorOptions, set_option, read_options_file
#include "changedet/facade/detector.hpp"  // ChangeDetector, DetectionResult, MapBuildStats
#include "changedet/facade/evaluate.hpp"  // evaluate_tasks, EvaluationReport
#include "changedet/facade/stream.hpp"    // DetectionStream, StreamOptions, StreamFrame (the online detector)
#include "changedet/facade/evaluate_stream.hpp"  // evaluate_stream, evaluate_stream_localization
