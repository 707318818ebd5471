// The sensor→base extrinsic (sensor_mount.hpp): the height-only mount gives the arithmetic of
// before bit for bit, a rotated mount is a rigid transform with its inverse, and pose.frame=base
// turns a base pose into the sensor pose.
#include <gtest/gtest.h>

#include "terragrid/sensor_mount.hpp"

namespace terragrid {
namespace {

Pose somePose() {
  Pose p = Pose::Identity();
  p.linear() = (Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(-0.05, Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(0.02, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  p.translation() = Eigen::Vector3d(12.5, -3.25, 1.9);
  return p;
}

TEST(SensorMount, HeightOnlyIsTheOldTranslationBitForBit) {
  SensorConfig s;
  s.height_m = 1.73;
  const Pose sensor = somePose();
  const Pose before = sensor * Eigen::Translation3d(0.0, 0.0, -1.73);
  const Pose now = sensor * baseToSensor(s);
  EXPECT_EQ(before.matrix(), now.matrix());  // exact, not near
}

TEST(SensorMount, RotatedMountIsRigidAndInverted) {
  SensorConfig s;
  s.x_m = 0.8;
  s.y_m = -0.3;
  s.height_m = 1.5;
  s.roll_deg = 2.0;
  s.pitch_deg = -3.0;
  s.yaw_deg = 90.0;
  const Pose e = sensorToBase(s);
  EXPECT_NEAR((e.linear().transpose() * e.linear() - Eigen::Matrix3d::Identity()).norm(), 0.0,
              1e-12);
  EXPECT_NEAR(e.linear().determinant(), 1.0, 1e-12);
  EXPECT_TRUE(e.translation().isApprox(Eigen::Vector3d(0.8, -0.3, 1.5)));
  EXPECT_TRUE((e * baseToSensor(s)).matrix().isApprox(Eigen::Matrix4d::Identity(), 1e-12));
  // Yaw 90°: the sensor's x axis is the base's y axis (URDF order, yaw last).
  SensorConfig yaw_only;
  yaw_only.yaw_deg = 90.0;
  EXPECT_TRUE((sensorToBase(yaw_only).linear() * Eigen::Vector3d::UnitX())
                  .isApprox(Eigen::Vector3d::UnitY(), 1e-12));
  // Roll then pitch then yaw: R = Rz·Ry·Rx.
  const Eigen::Matrix3d expected = (Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()) *
                                    Eigen::AngleAxisd(-3.0 * M_PI / 180, Eigen::Vector3d::UnitY()) *
                                    Eigen::AngleAxisd(2.0 * M_PI / 180, Eigen::Vector3d::UnitX()))
                                       .toRotationMatrix();
  EXPECT_TRUE(e.linear().isApprox(expected, 1e-12));
}

TEST(SensorMount, PoseFrameSaysWhoseThePosesAre) {
  Config c;
  c.sensor.x_m = 1.0;
  c.sensor.height_m = 2.0;
  c.sensor.yaw_deg = 90.0;
  const Pose base = somePose();
  EXPECT_EQ(sensorPoseOf(base, c).matrix(), base.matrix());  // pose.frame "sensor": as sent
  c.pose.frame = "base";
  const Pose sensor = sensorPoseOf(base, c);
  EXPECT_TRUE(sensor.matrix().isApprox((base * sensorToBase(c.sensor)).matrix(), 1e-15));
  // The sensor sits 1 m ahead of and 2 m above the base, in the base's own axes.
  EXPECT_TRUE(sensor.translation().isApprox(base * Eigen::Vector3d(1.0, 0.0, 2.0), 1e-12));
}

TEST(SensorMount, KeysAreValidated) {
  EXPECT_NO_THROW(
      configWithOverrides({"sensor.roll_deg=-180", "sensor.pitch_deg=90", "sensor.yaw_deg=180",
                           "sensor.x_m=-100", "sensor.y_m=100", "pose.frame=base"}));
  for (const char* bad :
       {"sensor.roll_deg=180.5", "sensor.pitch_deg=-90.01", "sensor.yaw_deg=nan",
        "sensor.x_m=100.5", "sensor.y_m=\"left\"", "pose.frame=odom", "pose.frame=1"}) {
    EXPECT_THROW(configWithOverrides({bad}), ConfigError) << bad;
  }
  // An existing configuration with only the height keeps its meaning.
  Config c;
  applyConfigJson(c, R"({"sensor": {"height_m": 1.9}})", "test");
  EXPECT_EQ(sensorToBase(c.sensor).translation(), Eigen::Vector3d(0.0, 0.0, 1.9));
  EXPECT_EQ(c.pose.frame, "sensor");
}

}  // namespace
}  // namespace terragrid
