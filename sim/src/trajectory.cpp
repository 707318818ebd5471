#include "terragrid/sim/trajectory.hpp"

#include <cmath>
#include <numbers>
#include <string>

namespace terragrid::sim {

TrajectoryPoint vehicleAt(const Scene& scene, double s, double n, double mount_height) {
  const RoadPath& path = scene.terrain.path;
  const TerrainFunction& terrain = scene.terrain;
  const double psi = path.heading(s);
  const Eigen::Vector2d fwd(std::cos(psi), std::sin(psi)), lft(-std::sin(psi), std::cos(psi));
  const Eigen::Vector2d g = path.at(s, n);
  constexpr double kHalfBase = 1.4, kHalfTrack = 0.8;
  auto h = [&](const Eigen::Vector2d& p) { return terrain.height(p.x(), p.y()); };
  // Wheels: front/back pairs give pitch, left/right pairs roll.
  const double fl = h(g + kHalfBase * fwd + kHalfTrack * lft),
               fr = h(g + kHalfBase * fwd - kHalfTrack * lft);
  const double bl = h(g - kHalfBase * fwd + kHalfTrack * lft),
               br = h(g - kHalfBase * fwd - kHalfTrack * lft);
  const Eigen::Vector3d f =
      Eigen::Vector3d(2 * kHalfBase * fwd.x(), 2 * kHalfBase * fwd.y(), 0.5 * (fl + fr - bl - br))
          .normalized();
  const Eigen::Vector3d l0(2 * kHalfTrack * lft.x(), 2 * kHalfTrack * lft.y(),
                           0.5 * (fl + bl - fr - br));
  const Eigen::Vector3d up = f.cross(l0).normalized();
  const Eigen::Vector3d left = up.cross(f);
  TrajectoryPoint tp;
  tp.s = s;
  tp.ground = Eigen::Vector3d(g.x(), g.y(), 0.25 * (fl + fr + bl + br));
  Eigen::Matrix3d R;
  R.col(0) = f;
  R.col(1) = left;
  R.col(2) = up;
  tp.sensor_pose = Pose::Identity();
  tp.sensor_pose.linear() = R;
  tp.sensor_pose.translation() = tp.ground + mount_height * up;
  const double ds = 0.5;
  double dpsi = path.heading(s + ds) - path.heading(s - ds);
  dpsi = std::remainder(dpsi, 2.0 * std::numbers::pi);
  tp.curvature = dpsi / (2.0 * ds);
  return tp;
}

Trajectory Trajectory::drive(const Scene& scene, double mount_height, int scans) {
  Trajectory tr;
  const DriveSpec& d = scene.drive;
  const double dt = 1.0 / d.rate_hz;
  double s = d.start_s;
  for (int i = 0; i < scans; ++i) {
    const double time = i * dt;
    const double speed =
        d.speed_mps * (1.0 + d.speed_variation * std::sin(2.0 * std::numbers::pi * time / 20.0));
    if (!scene.terrain.path.closed() && s > scene.terrain.path.length() - 3.0)
      throw SceneError("scene " + scene.name + ": the drive runs off the end of the path after " +
                       std::to_string(i) + " scans (path " +
                       std::to_string(scene.terrain.path.length()) +
                       " m); lengthen the path or drive fewer scans");
    TrajectoryPoint tp = vehicleAt(scene, s, d.lane_offset_m, mount_height);
    tp.time = time;
    tp.speed = speed;
    if (scene.terrain.path.closed())
      tp.lap = static_cast<int>(std::floor((s - d.start_s) / scene.terrain.path.length()));
    tr.points_.push_back(tp);
    s += speed * dt;
  }
  return tr;
}

double Trajectory::length() const {
  double len = 0.0;
  for (std::size_t i = 1; i < points_.size(); ++i)
    len += (points_[i].ground - points_[i - 1].ground).norm();
  return len;
}

}  // namespace terragrid::sim
