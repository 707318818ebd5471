#include "terragrid/pose_history.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>

namespace terragrid {

const char* poseSourceName(PoseSource source) {
  switch (source) {
    case PoseSource::kQuery:
      return "query";
    case PoseSource::kInterpolated:
      return "interpolated";
    case PoseSource::kNearest:
      return "nearest";
    case PoseSource::kLatest:
      return "latest";
    case PoseSource::kIdentity:
      return "identity";
  }
  return "identity";
}

void PoseHistory::add(double stamp, const Pose& pose) {
  poses_[stamp] = pose;
  while (poses_.size() > capacity_) poses_.erase(poses_.begin());
}

std::optional<PoseLookup> PoseHistory::lookup(double stamp) const {
  if (poses_.empty()) return std::nullopt;
  // Halved stamps: their differences stay finite for any finite stamps (|a/2 − b/2| ≤ DBL_MAX).
  auto gap = [](double a, double b) { return std::abs(a / 2 - b / 2) * 2; };
  PoseLookup out;
  auto hi = poses_.lower_bound(stamp);
  if (hi == poses_.end() || hi == poses_.begin() || hi->first == stamp) {
    const auto it = hi == poses_.end() ? std::prev(hi) : hi;
    out.pose = it->second;
    out.source = it->first == stamp ? PoseSource::kInterpolated : PoseSource::kNearest;
    out.age_s = gap(stamp, it->first);  // may be +inf only if the stamps span > DBL_MAX
    return out;
  }
  const auto lo = std::prev(hi);
  const double span = hi->first / 2 - lo->first / 2;  // > 0, finite
  const double t = std::clamp((stamp / 2 - lo->first / 2) / span, 0.0, 1.0);
  const Eigen::Quaterniond qa(lo->second.linear()), qb(hi->second.linear());
  out.pose = Pose::Identity();
  out.pose.linear() = qa.slerp(t, qb).toRotationMatrix();
  out.pose.translation() = (1.0 - t) * lo->second.translation() + t * hi->second.translation();
  if (!out.pose.matrix().allFinite()) out.pose = t < 0.5 ? lo->second : hi->second;
  out.source = PoseSource::kInterpolated;
  out.age_s = std::min(gap(stamp, lo->first), gap(hi->first, stamp));
  return out;
}

std::optional<Pose> PoseHistory::at(double stamp) const {
  const auto found = lookup(stamp);
  if (!found) return std::nullopt;
  return found->pose;
}

std::optional<Pose> PoseHistory::latest() const {
  if (poses_.empty()) return std::nullopt;
  return poses_.rbegin()->second;
}

std::optional<double> PoseHistory::latestStamp() const {
  if (poses_.empty()) return std::nullopt;
  return poses_.rbegin()->first;
}

}  // namespace terragrid
