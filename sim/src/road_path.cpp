#include "terragrid/sim/road_path.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <numbers>
#include <stdexcept>

namespace terragrid::sim {

RoadPath::RoadPath(const Eigen::Vector2d& start, double heading_rad,
                   const std::vector<PathSegment>& segments, double band_m, double step_m,
                   bool closed)
    : step_(step_m), band_(band_m), closed_(closed) {
  if (step_m <= 0.0 || band_m < 0.0) throw std::invalid_argument("RoadPath: bad step or band");
  // Integrate the segments exactly (arcs in closed form), sampling every step_.
  Eigen::Vector2d p = start;
  double heading = heading_rad;
  points_.push_back(p);
  double carry = 0.0;  // distance already travelled towards the next sample
  for (const PathSegment& seg : segments) {
    if (!(seg.length_m > 0.0)) throw std::invalid_argument("RoadPath: segment length must be > 0");
    double done = 0.0;
    while (done < seg.length_m - 1e-9) {
      const double ds = std::min(step_ - carry, seg.length_m - done);
      if (std::abs(seg.curvature) < 1e-12) {
        p += ds * Eigen::Vector2d(std::cos(heading), std::sin(heading));
      } else {
        const double r = 1.0 / seg.curvature;
        const double h1 = heading + ds * seg.curvature;
        p +=
            r * Eigen::Vector2d(std::sin(h1) - std::sin(heading), std::cos(heading) - std::cos(h1));
        heading = h1;
      }
      done += ds;
      carry += ds;
      if (carry >= step_ - 1e-9) {
        points_.push_back(p);
        carry = 0.0;
      }
    }
    length_ += seg.length_m;
  }
  if (carry > 1e-9) points_.push_back(p);  // the last, shorter chord
  if (points_.size() < 2) throw std::invalid_argument("RoadPath: empty path");
  if (closed_) {
    const double gap = (p - start).norm();
    const double turn = std::abs(std::remainder(heading - heading_rad, 2.0 * std::numbers::pi));
    if (gap > 0.01 || turn > 0.01 * std::numbers::pi / 180.0) {
      char buf[160];
      std::snprintf(buf, sizeof buf,
                    "RoadPath: a closed path must end where it starts, but it ends %.3f m from "
                    "the start, heading %.3f deg off",
                    gap, turn * 180.0 / std::numbers::pi);
      throw std::invalid_argument(buf);
    }
    if (points_.size() < 4) throw std::invalid_argument("RoadPath: closed path too short");
    points_.back() = start;  // the rounding of the integration, closed exactly
  }

  chords_.resize(points_.size() - 1);
  for (std::size_t i = 0; i + 1 < points_.size(); ++i) {
    chords_[i].a = points_[i];
    chords_[i].d = points_[i + 1] - points_[i];
    chords_[i].inv_len2 = 1.0 / chords_[i].d.squaredNorm();
    chords_[i].inv_len = 1.0 / chords_[i].d.norm();
  }
  // On a closed path the first vertex is also the last one: its bisector is between the last
  // chord and the first.
  for (std::size_t i = 0; i < chords_.size(); ++i)
    chords_[i].start_normal =
        chords_[i].d.normalized() +
        (i > 0 ? chords_[i - 1].d.normalized()
               : (closed_ ? chords_.back().d.normalized() : chords_[i].d.normalized()));
  min_ = max_ = points_.front();
  for (const auto& q : points_) {
    min_ = min_.cwiseMin(q);
    max_ = max_.cwiseMax(q);
  }
  // Hint index: the nearest chord to every cell centre within band_ + 0.5 m (a point within
  // band_ of the line is at most 0.36 m from its cell's centre).
  index_origin_ = min_ - Eigen::Vector2d::Constant(band_ + 2.0);
  const Eigen::Vector2d extent = max_ + Eigen::Vector2d::Constant(band_ + 2.0) - index_origin_;
  index_cols_ = static_cast<int>(std::ceil(extent.x() / index_cell_)) + 1;
  index_rows_ = static_cast<int>(std::ceil(extent.y() / index_cell_)) + 1;
  tile_cols_ = (index_cols_ + kTile - 1) >> kTileBits;
  const int tile_rows = (index_rows_ + kTile - 1) >> kTileBits;
  tile_of_.assign(static_cast<std::size_t>(tile_cols_) * tile_rows, -1);
  constexpr std::size_t kTileCells = static_cast<std::size_t>(kTile) * kTile;
  const double far = (band_ + kHintMargin) * (band_ + kHintMargin);
  std::vector<double> best;  // beside hints_: the squared distance of each cell's hint
  for (std::size_t i = 0; i + 1 < points_.size(); ++i) {
    const Eigen::Vector2d lo =
        points_[i].cwiseMin(points_[i + 1]) - Eigen::Vector2d::Constant(band_ + kHintMargin);
    const Eigen::Vector2d hi =
        points_[i].cwiseMax(points_[i + 1]) + Eigen::Vector2d::Constant(band_ + kHintMargin);
    const int c0 = std::max(0, static_cast<int>((lo.x() - index_origin_.x()) / index_cell_));
    const int c1 =
        std::min(index_cols_ - 1, static_cast<int>((hi.x() - index_origin_.x()) / index_cell_));
    const int r0 = std::max(0, static_cast<int>((lo.y() - index_origin_.y()) / index_cell_));
    const int r1 =
        std::min(index_rows_ - 1, static_cast<int>((hi.y() - index_origin_.y()) / index_cell_));
    for (int r = r0; r <= r1; ++r)
      for (int c = c0; c <= c1; ++c) {
        const Eigen::Vector2d centre =
            index_origin_ + index_cell_ * Eigen::Vector2d(c + 0.5, r + 0.5);
        double f = 0.0;
        const double d2 = chordDistance2(i, centre, f);
        if (d2 >= far) continue;  // never a hint (the first test below fails)
        int& tile =
            tile_of_[static_cast<std::size_t>(r >> kTileBits) * tile_cols_ + (c >> kTileBits)];
        if (tile < 0) {
          tile = static_cast<int>(hints_.size());
          hints_.resize(hints_.size() + kTileCells, -1);
          best.resize(hints_.size(), far);
        }
        const std::size_t k = static_cast<std::size_t>(tile) +
                              (static_cast<std::size_t>(r & (kTile - 1)) << kTileBits) +
                              static_cast<std::size_t>(c & (kTile - 1));
        if (d2 < best[k]) best[k] = d2, hints_[k] = static_cast<int>(i);
      }
  }
}

double RoadPath::wrap(double s) const {
  if (!closed_) return std::clamp(s, 0.0, length_);
  double w = s - length_ * std::floor(s / length_);
  if (!(w < length_)) w = 0.0;  // s a hair under a multiple of the length, or not finite
  return w;
}

Eigen::Vector2d RoadPath::point(double s) const {
  const double u = wrap(s) / step_;
  const std::size_t i = std::min(static_cast<std::size_t>(u), points_.size() - 2);
  const double f = std::min(u - static_cast<double>(i), 1.0);
  return points_[i] + f * (points_[i + 1] - points_[i]);
}

double RoadPath::heading(double s) const {
  const double u = wrap(s) / step_;
  const std::size_t i = std::min(static_cast<std::size_t>(u), points_.size() - 2);
  const Eigen::Vector2d d = points_[i + 1] - points_[i];
  return std::atan2(d.y(), d.x());
}

Eigen::Vector2d RoadPath::left(double s) const {
  const double h = heading(s);
  return {-std::sin(h), std::cos(h)};
}

bool RoadPath::mayReach(const Eigen::Vector2d& lo, const Eigen::Vector2d& hi) const {
  // An index cell without a hint has its centre at least band_ + 0.5 m from every chord, so
  // all of it (within 0.36 m of the centre) is beyond band_; outside the index nothing projects.
  const double u0 = (lo.x() - index_origin_.x()) * inv_index_cell_;
  const double v0 = (lo.y() - index_origin_.y()) * inv_index_cell_;
  const double u1 = (hi.x() - index_origin_.x()) * inv_index_cell_;
  const double v1 = (hi.y() - index_origin_.y()) * inv_index_cell_;
  if (!(u1 >= 0.0 && v1 >= 0.0 && u0 < index_cols_ && v0 < index_rows_)) return false;
  const int c0 = static_cast<int>(std::max(u0, 0.0)), r0 = static_cast<int>(std::max(v0, 0.0));
  const int c1 = static_cast<int>(std::min(u1, index_cols_ - 1.0));
  const int r1 = static_cast<int>(std::min(v1, index_rows_ - 1.0));
  for (int r = r0; r <= r1; ++r)
    for (int c = c0; c <= c1; ++c)
      if (hint(c, r) >= 0) return true;
  return false;
}

bool RoadPath::project(const Eigen::Vector2d& p, double& s, double& n, Cursor* cursor) const {
  int i = -1;
  if (cursor && cursor->chord >= 0 && (p - cursor->at).squaredNorm() < 1.0) {
    i = cursor->chord;  // the nearest chord to a point of the band within a metre
  } else {
    const double u = (p.x() - index_origin_.x()) * inv_index_cell_;
    const double v = (p.y() - index_origin_.y()) * inv_index_cell_;
    if (!(u >= 0.0 && v >= 0.0)) return false;
    const int c = static_cast<int>(u), r = static_cast<int>(v);  // truncation is floor here
    if (c >= index_cols_ || r >= index_rows_) return false;
    i = hint(c, r);
    if (i < 0) return false;
  }
  // Walk along the polyline from the hint to the chord whose share of the plane holds p. Within
  // the band and a metre beyond (curve radii exceed it) the shares are bounded by the bisectors
  // at the vertices, the lines through a vertex equally far from both chords' lines: one side
  // test per vertex instead of two distances. The walk only goes one way, so it ends.
  const int last = static_cast<int>(chords_.size()) - 1;
  auto beforeStart = [&](int k) {
    const Chord& ck = chords_[static_cast<std::size_t>(k)];
    return (p - ck.a).dot(ck.start_normal) < 0.0;
  };
  if (!closed_) {
    if (i > 0 && beforeStart(i)) {
      do --i;
      while (i > 0 && beforeStart(i));
    } else {
      while (i < last && !beforeStart(i + 1)) ++i;
    }
  } else {
    // Round the seam: the chord before the first is the last. At most one lap (it cannot
    // take one from a point of the band, but a bound costs nothing).
    int steps = last + 1;
    if (beforeStart(i)) {
      do i = i > 0 ? i - 1 : last;
      while (beforeStart(i) && --steps > 0);
    } else {
      for (int j = i < last ? i + 1 : 0; !beforeStart(j) && --steps > 0; j = j < last ? j + 1 : 0)
        i = j;
    }
  }
  const Chord& chord = chords_[static_cast<std::size_t>(i)];
  const Eigen::Vector2d r = p - chord.a;
  double f = r.dot(chord.d) * chord.inv_len2;
  const double cross = chord.d.x() * r.y() - chord.d.y() * r.x();
  if (f > 0.0 && f < 1.0) {
    n = cross * chord.inv_len;  // the foot is inside the chord: the distance to its line
    if (std::abs(n) > band_) return false;
  } else {  // nearest to an end of the chord
    f = std::clamp(f, 0.0, 1.0);
    const double d2 = (r - f * chord.d).squaredNorm();
    if (d2 > band_ * band_) return false;
    n = (cross >= 0.0 ? 1.0 : -1.0) * std::sqrt(d2);
  }
  if (cursor) cursor->chord = i, cursor->at = p;
  s = std::min((static_cast<double>(i) + f) * step_, length_);
  if (closed_ && s >= length_) s = 0.0;  // the end of the last chord is the start
  return true;
}

}  // namespace terragrid::sim
