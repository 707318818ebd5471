#include "registered_scan.hpp"

#include <string>

namespace terragrid::server {

std::optional<Eigen::Vector3d> registeredOrigin(const Query& q, const PoseConfig& limits) {
  if (!q.text("origin")) return std::nullopt;
  if (q.text("pose"))
    throw HttpError(400, "conflicting_pose",
                    "give either origin= (points in the map frame, the sensor origin apart) or "
                    "pose= (points in the sensor frame), not both");
  std::array<double, 3> xyz;
  try {
    xyz = *q.triple("origin");
  } catch (const HttpError& e) {
    throw HttpError(400, "bad_origin", e.what());
  }
  Pose at = Pose::Identity();
  at.translation() = Eigen::Vector3d(xyz[0], xyz[1], xyz[2]);
  try {
    checkPoseTranslation(at, limits.max_translation_m);
  } catch (const std::invalid_argument& e) {
    throw HttpError(400, "bad_origin", std::string("origin: ") + e.what());
  }
  return at.translation();
}

PoseLookup registeredPose(const Eigen::Vector3d& origin, const PoseLookup& looked_up) {
  PoseLookup out = looked_up;
  if (looked_up.source == PoseSource::kIdentity) out.pose = Pose::Identity();
  out.pose.translation() = origin;
  return out;
}

}  // namespace terragrid::server
