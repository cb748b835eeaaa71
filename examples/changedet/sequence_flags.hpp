// `--topic T` and `--pose-topic T` for the commands that open a sequence: which topics of a
// ROS bag to read (docs/bags.md). Refused (exit 2) for a source that is not a bag.
#pragma once

#include <memory>
#include <string>

#include "changedet/core.hpp"
#include "cli.hpp"

namespace changedet::cli {

inline const OptionSpec kTopicOption{"topic", "T", "image topic of a ROS bag (default: its only image topic)", "", false};
inline const OptionSpec kPoseTopicOption{
    "pose-topic", "T", "pose topic of a ROS bag (nav_msgs/Odometry or geometry_msgs/PoseStamped; 'none': no poses)", "",
    false};

inline SequenceOptions sequence_options_from_args(const Args& a, const std::string& path) {
  SequenceOptions o;
  o.topic = a.get("topic");
  o.pose_topic = a.get("pose-topic");
  for (const char* name : {"topic", "pose-topic"})
    if (a.has(name) && !BagSequence::Detect(path) && !Ros2BagSequence::Detect(path))
      throw UsageError(std::string("--") + name + ": " + path + " is not a ROS bag");
  return o;
}

/// Sequence::Open with the topics of the command line.
inline std::unique_ptr<Sequence> open_sequence(const std::string& path, const Args& a) {
  return Sequence::Open(path, sequence_options_from_args(a, path));
}

}  // namespace changedet::cli
