#pragma once
// POST /scans?origin=x,y,z: a registered cloud, i.e. points already in the map frame with the
// sensor origin given separately (as LIO/SLAM systems publish them and octomap_server takes
// them). The segmenter works from a sensor pose; a registered cloud's is its origin with the
// orientation of the pose the scan would get without origin= (its stamp in /poses, or the
// latest), else the identity. The orientation only places the vehicle base plane (ALGORITHM 2,
// the vehicle prior); the points are used as sent, bit for bit.
#include <optional>

#include "terragrid/config.hpp"
#include "terragrid/pose_history.hpp"
// httplib (through http_util.hpp) after Eigen.
#include "http_util.hpp"

namespace terragrid::server {

// The origin= of a request, validated: three finite numbers within pose.max_translation_m (400
// bad_origin), never together with pose= (400 conflicting_pose). Nothing when absent.
std::optional<Eigen::Vector3d> registeredOrigin(const Query& q, const PoseConfig& limits);

// The sensor pose of a registered cloud: `origin` with the rotation of `looked_up` (the sensor
// pose the scan would have had, already through pose.frame), or the identity when nothing was
// posted (looked_up.source == kIdentity). The source and age stay those of the lookup.
PoseLookup registeredPose(const Eigen::Vector3d& origin, const PoseLookup& looked_up);

}  // namespace terragrid::server
