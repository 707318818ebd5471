#pragma once
// The sensor's mount on the vehicle: the sensor→base extrinsic of the configuration
// (translation sensor.x_m, sensor.y_m, sensor.height_m; rotation sensor.roll_deg, pitch_deg,
// yaw_deg in the URDF order R = Rz(yaw)·Ry(pitch)·Rx(roll)), and what it turns a client's pose
// into. The segmenter works from the sensor pose (points, origin) and the base pose (the vehicle
// plane of ALGORITHM 2 and the vehicle prior); pose.frame says which of the two clients send.
#include "terragrid/config.hpp"
#include "terragrid/pose.hpp"

namespace terragrid {

// sensor→base: a point in the sensor frame to the base frame.
Pose sensorToBase(const SensorConfig& sensor);

// base→sensor, the inverse, built directly: for an unrotated mount it is the pure translation
// (−x, −y, −height), so base = sensor · this is bit for bit the height-only arithmetic of before.
Pose baseToSensor(const SensorConfig& sensor);

// The sensor pose (sensor→map) of a pose a client sent (pose= or /poses): the pose itself for
// pose.frame "sensor", base · sensorToBase for "base".
Pose sensorPoseOf(const Pose& sent, const Config& config);

}  // namespace terragrid
