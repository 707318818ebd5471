#include "terragrid/sensor_mount.hpp"

#include <numbers>

namespace terragrid {
namespace {

bool unrotated(const SensorConfig& s) {
  return s.roll_deg == 0.0 && s.pitch_deg == 0.0 && s.yaw_deg == 0.0;
}

Eigen::Matrix3d mountRotation(const SensorConfig& s) {
  const double rad = std::numbers::pi / 180.0;
  return (Eigen::AngleAxisd(s.yaw_deg * rad, Eigen::Vector3d::UnitZ()) *
          Eigen::AngleAxisd(s.pitch_deg * rad, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(s.roll_deg * rad, Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

}  // namespace

Pose sensorToBase(const SensorConfig& s) {
  Pose e = Pose::Identity();
  if (!unrotated(s)) e.linear() = mountRotation(s);
  e.translation() = Eigen::Vector3d(s.x_m, s.y_m, s.height_m);
  return e;
}

Pose baseToSensor(const SensorConfig& s) {
  if (!unrotated(s)) return sensorToBase(s).inverse(Eigen::Isometry);
  Pose inverse = Pose::Identity();
  // 0.0 − x, not −x: an unset offset stays +0, as the height-only translation had it.
  inverse.translation() = Eigen::Vector3d(0.0 - s.x_m, 0.0 - s.y_m, -s.height_m);
  return inverse;
}

Pose sensorPoseOf(const Pose& sent, const Config& config) {
  if (config.pose.frame == "base") return sent * sensorToBase(config.sensor);
  return sent;
}

}  // namespace terragrid
