#include "terragrid/sim/primitives.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace terragrid::sim {

namespace {

// Rotation by −yaw about z (world → local).
Eigen::Vector3d toLocal(const Eigen::Vector3d& v, double c, double s) {
  return {c * v.x() + s * v.y(), -s * v.x() + c * v.y(), v.z()};
}
Eigen::Vector3d toWorld(const Eigen::Vector3d& v, double c, double s) {
  return {c * v.x() - s * v.y(), s * v.x() + c * v.y(), v.z()};
}

// Smallest root of a t² + b t + c = 0 in (t_min, t_max), preferring the near one.
bool quadraticRoot(double a, double b, double c, double t_min, double t_max, double& t) {
  if (a <= 0.0) return false;
  const double disc = b * b - 4.0 * a * c;
  if (disc < 0.0) return false;
  const double sq = std::sqrt(disc);
  // Numerically stable pair.
  const double q = -0.5 * (b + (b >= 0.0 ? sq : -sq));
  double t0 = q / a;
  double t1 = q != 0.0 ? c / q : t0;
  if (t0 > t1) std::swap(t0, t1);
  if (t0 > t_min && t0 < t_max) {
    t = t0;
    return true;
  }
  if (t1 > t_min && t1 < t_max) {
    t = t1;
    return true;
  }
  return false;
}

}  // namespace

Primitive Primitive::box(const Eigen::Vector3d& centre, const Eigen::Vector3d& half, double yaw,
                         std::uint16_t label) {
  Primitive p;
  p.kind = Kind::kBox;
  p.centre = centre;
  p.half = half;
  p.yaw = yaw;
  p.cos_yaw = std::cos(yaw);
  p.sin_yaw = std::sin(yaw);
  p.label = label;
  return p;
}

Primitive Primitive::cylinder(const Eigen::Vector2d& xy, double z0, double height, double radius,
                              std::uint16_t label) {
  Primitive p;
  p.kind = Kind::kCylinder;
  p.centre = {xy.x(), xy.y(), z0 + 0.5 * height};
  p.half = {radius, radius, 0.5 * height};
  p.label = label;
  return p;
}

Primitive Primitive::ellipsoid(const Eigen::Vector3d& centre, const Eigen::Vector3d& semi_axes,
                               double yaw, std::uint16_t label) {
  Primitive p;
  p.kind = Kind::kEllipsoid;
  p.centre = centre;
  p.half = semi_axes;
  p.yaw = yaw;
  p.cos_yaw = std::cos(yaw);
  p.sin_yaw = std::sin(yaw);
  p.label = label;
  return p;
}

double Primitive::boundingRadius() const {
  switch (kind) {
    case Kind::kBox:
      return half.norm();
    case Kind::kCylinder:
      return std::hypot(half.x(), half.z());
    case Kind::kEllipsoid:
      return half.maxCoeff();
  }
  return half.norm();
}

double Primitive::zMin() const { return centre.z() - half.z(); }
double Primitive::zMax() const { return centre.z() + half.z(); }

bool Primitive::intersect(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_min,
                          double t_max, double& t, Eigen::Vector3d& normal) const {
  const double c = cos_yaw, s = sin_yaw;
  switch (kind) {
    case Kind::kBox: {
      const Eigen::Vector3d o = toLocal(origin - centre, c, s);
      const Eigen::Vector3d d = toLocal(dir, c, s);
      double t_near = -std::numeric_limits<double>::infinity();
      double t_far = std::numeric_limits<double>::infinity();
      int near_axis = -1, far_axis = -1;
      for (int i = 0; i < 3; ++i) {
        if (std::abs(d[i]) < 1e-15) {
          if (std::abs(o[i]) > half[i]) return false;
          continue;
        }
        double ta = (-half[i] - o[i]) / d[i];
        double tb = (half[i] - o[i]) / d[i];
        if (ta > tb) std::swap(ta, tb);
        if (ta > t_near) t_near = ta, near_axis = i;
        if (tb < t_far) t_far = tb, far_axis = i;
        if (t_near > t_far) return false;
      }
      int axis;
      if (t_near > t_min && t_near < t_max) {
        t = t_near, axis = near_axis;
      } else if (t_far > t_min && t_far < t_max) {
        t = t_far, axis = far_axis;
      } else {
        return false;
      }
      if (axis < 0) return false;
      Eigen::Vector3d n = Eigen::Vector3d::Zero();
      n[axis] = (o[axis] + t * d[axis]) > 0.0 ? 1.0 : -1.0;
      normal = toWorld(n, c, s);
      return true;
    }
    case Kind::kCylinder: {
      const Eigen::Vector3d o = origin - centre;
      const double r = half.x(), hz = half.z();
      bool found = false;
      double best = t_max;
      // Side: (o + t d)_xy² = r², with the hit inside the height range.
      const double a = dir.x() * dir.x() + dir.y() * dir.y();
      const double b = 2.0 * (o.x() * dir.x() + o.y() * dir.y());
      const double cc = o.x() * o.x() + o.y() * o.y() - r * r;
      if (a > 1e-15) {
        const double disc = b * b - 4.0 * a * cc;
        if (disc >= 0.0) {
          const double sq = std::sqrt(disc);
          for (double cand : {(-b - sq) / (2.0 * a), (-b + sq) / (2.0 * a)}) {
            if (cand > t_min && cand < best && std::abs(o.z() + cand * dir.z()) <= hz) {
              best = cand;
              found = true;
              const Eigen::Vector3d p = o + cand * dir;
              normal = Eigen::Vector3d(p.x(), p.y(), 0.0) / r;
              break;
            }
          }
        }
      }
      // Caps.
      if (std::abs(dir.z()) > 1e-15) {
        for (double zc : {hz, -hz}) {
          const double tc = (zc - o.z()) / dir.z();
          if (tc > t_min && tc < best) {
            const Eigen::Vector3d p = o + tc * dir;
            if (p.x() * p.x() + p.y() * p.y() <= r * r) {
              best = tc;
              found = true;
              normal = Eigen::Vector3d(0.0, 0.0, zc > 0.0 ? 1.0 : -1.0);
            }
          }
        }
      }
      if (found) t = best;
      return found;
    }
    case Kind::kEllipsoid: {
      const Eigen::Vector3d o = toLocal(origin - centre, c, s).cwiseQuotient(half);
      const Eigen::Vector3d d = toLocal(dir, c, s).cwiseQuotient(half);
      if (!quadraticRoot(d.squaredNorm(), 2.0 * o.dot(d), o.squaredNorm() - 1.0, t_min, t_max, t))
        return false;
      const Eigen::Vector3d p = o + t * d;  // on the unit sphere
      normal = toWorld(p.cwiseQuotient(half), c, s).normalized();
      return true;
    }
  }
  return false;
}

bool Primitive::contains(const Eigen::Vector3d& p) const {
  const double c = cos_yaw, s = sin_yaw;
  switch (kind) {
    case Kind::kBox: {
      const Eigen::Vector3d q = toLocal(p - centre, c, s);
      return std::abs(q.x()) <= half.x() && std::abs(q.y()) <= half.y() &&
             std::abs(q.z()) <= half.z();
    }
    case Kind::kCylinder: {
      const Eigen::Vector3d q = p - centre;
      return q.x() * q.x() + q.y() * q.y() <= half.x() * half.x() && std::abs(q.z()) <= half.z();
    }
    case Kind::kEllipsoid:
      return toLocal(p - centre, c, s).cwiseQuotient(half).squaredNorm() <= 1.0;
  }
  return false;
}

}  // namespace terragrid::sim
