#pragma once
// PoseHistory: sensor poses posted by stamp (POST /api/v1/poses), looked up for scans that come
// without a pose: interpolated between the two poses around the stamp (linear position, slerp
// rotation), the nearest one outside them, the latest without a stamp. Keeps the last `capacity`.
// Every lookup of finite poses is finite, whatever the stamps (even ±1.7e308: the interpolation
// weight is computed on halved stamps, so no difference overflows).
#include <cstddef>
#include <map>
#include <optional>

#include "terragrid/pose.hpp"

namespace terragrid {

// Where a scan's pose came from (the scan answer reports it).
enum class PoseSource { kQuery, kInterpolated, kNearest, kLatest, kIdentity };
const char* poseSourceName(PoseSource source);

struct PoseLookup {
  Pose pose = Pose::Identity();
  PoseSource source = PoseSource::kIdentity;
  // Stamp distance (s) to the nearest posted pose used: 0 for an exact stamp; for an
  // interpolation the distance to the nearer of the two poses around the stamp.
  double age_s = 0.0;
};

class PoseHistory {
 public:
  explicit PoseHistory(std::size_t capacity = 10000) : capacity_(capacity) {}

  // Adds (or replaces) the pose at `stamp`.
  void add(double stamp, const Pose& pose);
  // The pose at `stamp`, or nothing when empty.
  std::optional<Pose> at(double stamp) const;
  // The pose at `stamp` with its source (kInterpolated or kNearest) and age, or nothing.
  std::optional<PoseLookup> lookup(double stamp) const;
  // The pose with the greatest stamp, or nothing.
  std::optional<Pose> latest() const;
  std::optional<double> latestStamp() const;
  std::size_t size() const { return poses_.size(); }
  void clear() { poses_.clear(); }

 private:
  std::size_t capacity_;
  std::map<double, Pose> poses_;
};

}  // namespace terragrid
