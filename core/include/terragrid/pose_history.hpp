#pragma once
// PoseHistory: sensor poses posted by stamp (POST /api/v1/poses), looked up for scans that come
// without a pose: interpolated between the two poses around the stamp (linear position, slerp
// rotation), the nearest one outside them, the latest without a stamp. Keeps the last `capacity`.
#include <cstddef>
#include <map>
#include <optional>

#include "terragrid/pose.hpp"

namespace terragrid {

class PoseHistory {
 public:
  explicit PoseHistory(std::size_t capacity = 10000) : capacity_(capacity) {}

  // Adds (or replaces) the pose at `stamp`.
  void add(double stamp, const Pose& pose);
  // The pose at `stamp`, or nothing when empty.
  std::optional<Pose> at(double stamp) const;
  // The pose with the greatest stamp, or nothing.
  std::optional<Pose> latest() const;
  std::size_t size() const { return poses_.size(); }
  void clear() { poses_.clear(); }

 private:
  std::size_t capacity_;
  std::map<double, Pose> poses_;
};

}  // namespace terragrid
