#include "vehicle.hpp"

namespace terragrid::server {

Vehicle::Vehicle(std::string id, std::uint32_t source, std::unique_ptr<TerrainMapper> mapper)
    : id_(std::move(id)),
      source_(source),
      mapper_(std::move(mapper)),
      last_seen_ns_(Clock::now().time_since_epoch().count()) {}

double Vehicle::idleSeconds() const {
  const Clock::time_point seen{Clock::duration{last_seen_ns_.load()}};
  return std::chrono::duration<double>(Clock::now() - seen).count();
}

void Vehicle::addPose(double stamp, const Pose& pose) {
  std::lock_guard lock(poses_mutex_);
  const auto latest = poses_.latestStamp();
  if (!latest || stamp >= *latest) latest_pose_posted_ = Clock::now();
  poses_.add(stamp, pose);
}

std::optional<PoseLookup> Vehicle::lookupPose(std::optional<double> stamp) const {
  std::lock_guard lock(poses_mutex_);
  if (stamp) return poses_.lookup(*stamp);
  const auto latest = poses_.latest();
  if (!latest) return std::nullopt;
  PoseLookup out;
  out.pose = *latest;
  out.source = PoseSource::kLatest;
  out.age_s = std::chrono::duration<double>(Clock::now() - latest_pose_posted_).count();
  return out;
}

std::size_t Vehicle::poseCount() const {
  std::lock_guard lock(poses_mutex_);
  return poses_.size();
}

void Vehicle::clearPoses() {
  std::lock_guard lock(poses_mutex_);
  poses_.clear();
}

}  // namespace terragrid::server
