#pragma once
// Sensor poses: rigid sensor→map transforms.
#include <Eigen/Geometry>
#include <span>
#include <string>

namespace terragrid {

using Pose = Eigen::Isometry3d;

// Builds a pose from 12 (3×4) or 16 (4×4) row-major numbers. Throws std::invalid_argument, with
// a message saying what is wrong, if a number is not finite, the count is wrong, the last row of
// a 4×4 is not (0 0 0 1), or the rotation is not orthonormal with determinant +1 (tolerance
// `tolerance` on RᵀR − I).
Pose poseFromRowMajor(std::span<const double> values, double tolerance = 1e-3);

// How far from 1 a quaternion's norm may be (float rounding of a normalised one is ~1e-7).
inline constexpr double kQuaternionNormTolerance = 1e-3;

// A pose from a position and a unit quaternion (x, y, z, w); the quaternion is normalised. A
// zero, non-finite or non-unit one (|‖q‖ − 1| > kQuaternionNormTolerance) is an error.
Pose poseFromPositionQuaternion(const Eigen::Vector3d& position, const Eigen::Vector4d& xyzw);

// Throws std::invalid_argument when the translation is farther than `max_translation_m` from the
// map origin (pose.max_translation_m): beyond it the grid and octree arithmetic lose meaning.
void checkPoseTranslation(const Pose& pose, double max_translation_m);

// The 16 row-major numbers of a pose.
std::string poseToString(const Pose& pose);

}  // namespace terragrid
