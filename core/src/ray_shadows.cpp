#include "ray_shadows.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "terragrid/sliding_grid.hpp"

namespace terragrid {

namespace {
constexpr float kFloatMax = std::numeric_limits<float>::max();
}  // namespace

RayShadows::RayShadows(int cells, double grid_length, const SegmentationConfig& seg)
    : n_(cells),
      // The grid's farthest cell centre is half its diagonal away; its look-up bin is the one
      // beyond its own, and the last bin gathers every point farther out.
      bins_(static_cast<int>(std::ceil(0.5 * std::sqrt(2.0) * grid_length / kRangeBin)) + 2),
      ray_slope_(static_cast<float>(seg.terrain_shadow_ray_slope)),
      depth_m_(static_cast<float>(seg.terrain_shadow_depth_m)),
      over_m_(static_cast<float>(seg.terrain_shadow_over_m)) {
  const std::size_t bins = static_cast<std::size_t>(kAzimuths) * static_cast<std::size_t>(bins_);
  if (enabled()) {
    slope_.assign(bins, kFloatMax);
    far_code_.assign(bins, 0);
  }
  cells_.assign(static_cast<std::size_t>(n_) * static_cast<std::size_t>(n_), kNoShadow);
  column_dy_.assign(static_cast<std::size_t>(n_), 0.f);
}

// The pseudo-angle of (dx, dy) in [0, 4) (a quarter per quadrant, dy / (|dx| + |dy|) in it),
// as one of kAzimuths bins. Monotonic in the angle: each bin is a wedge, narrower along the axes.
int RayShadows::azimuthOf(float dx, float dy) const {
  const float ax = std::fabs(dx), ay = std::fabs(dy);
  const float p = ay / (ax + ay);
  float a;
  if (dx >= 0.f) {
    a = dy >= 0.f ? p : 4.f - p;
  } else {
    a = dy >= 0.f ? 2.f - p : 2.f + p;
  }
  const int bin = static_cast<int>(a * (kAzimuths / 4));
  return std::min(bin, kAzimuths - 1);
}

void RayShadows::cast(const std::vector<Eigen::Vector3f>& points, const Eigen::Vector3d& origin,
                      const SlidingGrid& grid, const float* low, double min_distance) {
  if (!enabled()) return;
  // In floats relative to the sensor (a map coordinate's float already rounds so).
  const float ox = static_cast<float>(origin.x()), oy = static_cast<float>(origin.y()),
              oz = static_cast<float>(origin.z());
  const float min_sq = static_cast<float>(min_distance * min_distance);
  const float last = static_cast<float>(bins_ - 1);
  std::fill(slope_.begin(), slope_.end(), kFloatMax);
  float* const slopes = slope_.data();
  std::uint8_t* const far_codes = far_code_.data();
  base_ = oz - kBelow;
  const float base = base_;
  // The least slope per bin, the first point of the scan's order on a tie (selects, not a
  // branch: which point is lower in its bin is a coin toss for the branch predictor).
  for (const Eigen::Vector3f& q : points) {
    const float dx = q.x() - ox, dy = q.y() - oy;
    const float r_sq = dx * dx + dy * dy;
    if (!(r_sq >= min_sq) || !(r_sq > 0.f)) continue;
    const float r = std::sqrt(r_sq);
    const std::size_t at =
        static_cast<std::size_t>(azimuthOf(dx, dy)) * static_cast<std::size_t>(bins_) +
        static_cast<std::size_t>(std::min(r * (1.f / kRangeBin), last));
    const float t = (q.z() - oz) / r;
    // The point's height as a code rounded up (a higher far ground: never a wider shadow); 255
    // for every height from the code's top up (no shadow, see below).
    const float steps = std::ceil((q.z() - base) * (1.f / kStep));
    const auto code = static_cast<std::uint8_t>(std::clamp(steps, 0.f, 255.f));
    const float was = slopes[at];
    const bool lower = t < was;
    slopes[at] = lower ? t : was;
    far_codes[at] = lower ? code : far_codes[at];
  }
  for (int a = 0; a < kAzimuths; ++a) {
    float* slope = slope_.data() + static_cast<std::size_t>(a) * static_cast<std::size_t>(bins_);
    std::uint8_t* far_code =
        far_code_.data() + static_cast<std::size_t>(a) * static_cast<std::size_t>(bins_);
    for (int b = bins_ - 2; b >= 0; --b) {
      if (slope[b + 1] < slope[b]) slope[b] = slope[b + 1], far_code[b] = far_code[b + 1];
    }
  }
  // Cell centres relative to the sensor: x by the row, y by the column (SlidingGrid::cellCentre).
  const Eigen::Vector2d corner = grid.cellCentre(0, 0);
  const double res = grid.resolution();
  for (int c = 0; c < n_; ++c)
    column_dy_[static_cast<std::size_t>(c)] = static_cast<float>(corner.y() - c * res - origin.y());
  for (int r = 0; r < n_; ++r) {
    std::uint16_t* row = cells_.data() + static_cast<std::size_t>(r) * static_cast<std::size_t>(n_);
    const float* low_row = low + static_cast<std::size_t>(r) * static_cast<std::size_t>(n_);
    const float dx = static_cast<float>(corner.x() - r * res - origin.x());
    for (int c = 0; c < n_; ++c) {
      row[c] = kNoShadow;
      if (low_row[c] != kFloatMax) continue;  // the reach reads shadows in unseen cells only
      const float dy = column_dy_[static_cast<std::size_t>(c)];
      const float d = std::sqrt(dx * dx + dy * dy);
      if (!(d > 0.f)) continue;
      const std::size_t at =
          static_cast<std::size_t>(azimuthOf(dx, dy)) * static_cast<std::size_t>(bins_) +
          static_cast<std::size_t>(std::min(d * (1.f / kRangeBin) + 1.f, last));
      const float t = slope_[at];
      if (!(t < kFloatMax) || !(t > -ray_slope_)) continue;
      const float over = oz + d * t;
      const std::uint8_t far_code = far_code_[at];
      const float far = base + static_cast<float>(far_code) * kStep;
      if (far_code == 255 || !(over - far > depth_m_)) continue;
      // The ray's code rounded down and the far ground's up: the decoded shadow is never wider
      // than the measured one (a lower ray, higher ground). Out of range the cell is no shadow
      // (its ray below code 0, its ground at 255 or above) or the ray clamped the same safe way.
      const float over_steps = std::floor((over - base) * (1.f / kStep));
      if (over_steps < 0.f) continue;
      const auto over_code = static_cast<std::uint16_t>(std::min(over_steps, 255.f));
      row[c] = static_cast<std::uint16_t>((over_code << 8) | far_code);
    }
  }
}

std::size_t RayShadows::memoryBytes() const {
  return slope_.capacity() * sizeof(float) + far_code_.capacity() * sizeof(std::uint8_t) +
         cells_.capacity() * sizeof(std::uint16_t) + column_dy_.capacity() * sizeof(float);
}

}  // namespace terragrid
