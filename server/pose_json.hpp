#pragma once
// The body of POST /poses, validated without HTTP (so that it can be fuzzed on its own):
//   {"stamp": s, "matrix": [16 or 12 numbers, row-major sensor→map]}
//   {"stamp": s, "position": [x, y, z], "orientation": [qx, qy, qz, qw]}
// Exactly one of the two forms; any other key, a non-finite stamp, a non-rigid matrix, a
// non-unit quaternion or a translation beyond pose.max_translation_m is an error.
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "terragrid/pose.hpp"

namespace terragrid::server {

struct PostedPose {
  double stamp = 0.0;
  Pose pose = Pose::Identity();
};

// Throws std::invalid_argument with the reason.
PostedPose parsePoseJson(const nlohmann::json& body, double max_translation_m);

}  // namespace terragrid::server
