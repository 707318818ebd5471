#include "terragrid/pose.hpp"

#include <cmath>
#include <sstream>
#include <stdexcept>

namespace terragrid {

Pose poseFromRowMajor(std::span<const double> values, double tolerance) {
  if (values.size() != 12 && values.size() != 16) {
    throw std::invalid_argument("a pose needs 12 or 16 numbers, got " +
                                std::to_string(values.size()));
  }
  for (std::size_t i = 0; i < values.size(); ++i) {
    if (!std::isfinite(values[i])) {
      throw std::invalid_argument("pose number " + std::to_string(i + 1) + " is not finite");
    }
  }
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  for (int r = 0; r < (values.size() == 16 ? 4 : 3); ++r) {
    for (int c = 0; c < 4; ++c) m(r, c) = values[static_cast<std::size_t>(r * 4 + c)];
  }
  if (values.size() == 16) {
    const Eigen::RowVector4d last = m.row(3);
    if ((last - Eigen::RowVector4d(0, 0, 0, 1)).cwiseAbs().maxCoeff() > 1e-9) {
      throw std::invalid_argument("the last row of a 4x4 pose must be 0 0 0 1");
    }
  }
  const Eigen::Matrix3d rot = m.topLeftCorner<3, 3>();
  const double orth = (rot.transpose() * rot - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (orth > tolerance || rot.determinant() < 0.0) {
    std::ostringstream msg;
    msg << "the pose's rotation is not a rigid rotation (|R^T R - I| = " << orth
        << ", det = " << rot.determinant() << ")";
    throw std::invalid_argument(msg.str());
  }
  Pose pose = Pose::Identity();
  pose.matrix() = m;
  return pose;
}

Pose poseFromPositionQuaternion(const Eigen::Vector3d& position, const Eigen::Vector4d& xyzw) {
  if (!position.allFinite() || !xyzw.allFinite()) {
    throw std::invalid_argument("pose position and orientation must be finite");
  }
  const double n = xyzw.norm();
  if (n < 1e-9) throw std::invalid_argument("pose orientation quaternion is zero");
  // A unit quaternion with float rounding is fine; anything farther from unit length is a
  // client bug (an unnormalised or mixed-up orientation), not something to guess around.
  if (std::abs(n - 1.0) > kQuaternionNormTolerance) {
    std::ostringstream msg;
    msg << "pose orientation quaternion must have unit length (|q| = " << n << ", tolerance "
        << kQuaternionNormTolerance << ")";
    throw std::invalid_argument(msg.str());
  }
  const Eigen::Quaterniond q(xyzw.w() / n, xyzw.x() / n, xyzw.y() / n, xyzw.z() / n);
  Pose pose = Pose::Identity();
  pose.linear() = q.toRotationMatrix();
  pose.translation() = position;
  return pose;
}

void checkPoseTranslation(const Pose& pose, double max_translation_m) {
  const double d = pose.translation().stableNorm();  // no overflow for 1e300
  if (!std::isfinite(d) || d > max_translation_m) {
    std::ostringstream msg;
    msg << "the pose's translation is " << d << " m from the map origin, beyond "
        << "pose.max_translation_m = " << max_translation_m << " m";
    throw std::invalid_argument(msg.str());
  }
}

std::string poseToString(const Pose& pose) {
  std::ostringstream out;
  out.precision(17);
  const Eigen::Matrix4d& m = pose.matrix();
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 4; ++c) out << (r || c ? "," : "") << m(r, c);
  }
  return out.str();
}

}  // namespace terragrid
