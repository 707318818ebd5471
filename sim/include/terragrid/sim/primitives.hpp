#pragma once
// Primitives: the analytic solids objects are made of, with closed-form ray intersection.
// - Box: centre, half sizes, rotated by yaw about the vertical (cars, buildings, walls, fences,
//   bridge decks, canopies).
// - Cylinder: vertical, closed by flat caps (poles, trunks, bridge piers).
// - Ellipsoid: axes along the yaw-rotated x, y and the vertical (tree crowns, bushes, rocks).
// Each carries the SemanticKITTI class of its surface.
#include <Eigen/Core>
#include <cstdint>

namespace terragrid::sim {

struct Primitive {
  enum class Kind : std::uint8_t { kBox, kCylinder, kEllipsoid };

  Kind kind = Kind::kBox;
  std::uint16_t label = 0;
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  // Box: half extents along its local x, y, z. Cylinder: (radius, radius, half height).
  // Ellipsoid: semi-axes.
  Eigen::Vector3d half = Eigen::Vector3d::Ones();
  double yaw = 0.0;  // rad, about +z (not used by cylinders); set through the factories
  double cos_yaw = 1.0, sin_yaw = 0.0;  // cached for the hot loop

  static Primitive box(const Eigen::Vector3d& centre, const Eigen::Vector3d& half, double yaw,
                       std::uint16_t label);
  // A vertical cylinder standing on z0, of the given height.
  static Primitive cylinder(const Eigen::Vector2d& xy, double z0, double height, double radius,
                            std::uint16_t label);
  static Primitive ellipsoid(const Eigen::Vector3d& centre, const Eigen::Vector3d& semi_axes,
                             double yaw, std::uint16_t label);

  // Radius of a sphere around `centre` that contains the solid.
  double boundingRadius() const;
  double zMin() const;
  double zMax() const;

  // First intersection of the ray origin + t·dir (dir unit) with t in (t_min, t_max): sets t and
  // the outward unit normal there. Rays starting inside a solid hit its far side.
  bool intersect(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_min,
                 double t_max, double& t, Eigen::Vector3d& normal) const;
  // Whether a point is inside (or on) the solid.
  bool contains(const Eigen::Vector3d& p) const;
};

}  // namespace terragrid::sim
