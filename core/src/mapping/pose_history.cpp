#include "terragrid/pose_history.hpp"

#include <Eigen/Geometry>

namespace terragrid {

void PoseHistory::add(double stamp, const Pose& pose) {
  poses_[stamp] = pose;
  while (poses_.size() > capacity_) poses_.erase(poses_.begin());
}

std::optional<Pose> PoseHistory::at(double stamp) const {
  if (poses_.empty()) return std::nullopt;
  auto hi = poses_.lower_bound(stamp);
  if (hi == poses_.end()) return std::prev(hi)->second;
  if (hi->first == stamp || hi == poses_.begin()) return hi->second;
  auto lo = std::prev(hi);
  const double t = (stamp - lo->first) / (hi->first - lo->first);
  const Eigen::Quaterniond qa(lo->second.linear()), qb(hi->second.linear());
  Pose pose = Pose::Identity();
  pose.linear() = qa.slerp(t, qb).toRotationMatrix();
  pose.translation() = (1.0 - t) * lo->second.translation() + t * hi->second.translation();
  return pose;
}

std::optional<Pose> PoseHistory::latest() const {
  if (poses_.empty()) return std::nullopt;
  return poses_.rbegin()->second;
}

}  // namespace terragrid
