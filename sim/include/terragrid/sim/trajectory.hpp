#pragma once
// Trajectory: the drive through a scene — the vehicle follows the road's centre line at a lane
// offset with the scene's speed (optionally varying slowly), one scan per 1/rate_hz seconds.
// The vehicle sits on the terrain: its pitch and roll come from the ground under its four
// wheels (2.8 m wheelbase, 1.6 m track), and the sensor is mount_height above the ground
// point under it along the vehicle's up axis (so "sensor origin − height along sensor z" is
// exactly that ground point, the segmenter's vehicle base).
#include <vector>

#include "terragrid/pose.hpp"
#include "terragrid/sim/scene.hpp"

namespace terragrid::sim {

struct TrajectoryPoint {
  double time = 0.0;       // s since the first scan
  double s = 0.0;          // arclength along the path (closed path: counted on over the laps)
  int lap = 0;             // closed path: completed laps since the drive's start_s (0 on the first)
  double speed = 0.0;      // m/s
  double curvature = 0.0;  // 1/m, positive turning left
  Eigen::Vector3d ground = Eigen::Vector3d::Zero();  // point on the terrain under the sensor
  Pose sensor_pose = Pose::Identity();               // sensor→world (x forward, y left, z up)
};

class Trajectory {
 public:
  // `scans` scans of the scene's drive with the sensor `mount_height` above the ground. Throws
  // SceneError if the drive runs off the end of the path (a closed path has no end).
  static Trajectory drive(const Scene& scene, double mount_height, int scans);

  const std::vector<TrajectoryPoint>& points() const { return points_; }
  std::size_t size() const { return points_.size(); }
  const TrajectoryPoint& operator[](std::size_t i) const { return points_[i]; }
  double length() const;  // distance driven

 private:
  std::vector<TrajectoryPoint> points_;
};

// The pose of a vehicle standing on the terrain at road coordinates (s, n), facing along the
// road, with its sensor mount_height above the ground.
TrajectoryPoint vehicleAt(const Scene& scene, double s, double n, double mount_height);

}  // namespace terragrid::sim
