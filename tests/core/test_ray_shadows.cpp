// RayShadows: the lowest ray over an unseen cell from the scan's seen cells, and its codes; the
// vector lanes (SSE2 on x86-64) against the rule one cell at a time.
#include <gtest/gtest.h>

#include <algorithm>
#include <cfloat>
#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

#include "ray_shadows.hpp"  // core/src: internal to terragrid_core
#include "terragrid/sliding_grid.hpp"
#include "thread_pool.hpp"

namespace terragrid {
namespace {

SegmentationConfig shadowConfig() {
  SegmentationConfig seg;
  seg.terrain_shadow_over_m = 0.7;
  seg.terrain_shadow_ray_slope = 0.06;
  seg.terrain_shadow_depth_m = 0.2;
  return seg;
}

// The cells with a low point (not float max), as the segmenter's touched lists: in `parts` parts,
// the order shuffled when `rng` is given.
struct Touched {
  std::vector<std::vector<int>> cells;
  std::vector<std::size_t> count;
};
Touched touchedOf(const std::vector<float>& low, int parts, std::mt19937* rng = nullptr) {
  std::vector<int> all;
  for (std::size_t k = 0; k < low.size(); ++k)
    if (low[k] != FLT_MAX) all.push_back(static_cast<int>(k));
  if (rng) std::shuffle(all.begin(), all.end(), *rng);
  Touched t;
  for (int p = 0; p < parts; ++p) {
    const std::size_t lo = all.size() * p / parts, hi = all.size() * (p + 1) / parts;
    t.cells.emplace_back(all.begin() + static_cast<std::ptrdiff_t>(lo),
                         all.begin() + static_cast<std::ptrdiff_t>(hi));
    t.count.push_back(hi - lo);
  }
  return t;
}

// The ray's height and the far ground of a cell's codes (RayShadows::cells), base z_S − kBelow.
float rayOver(std::uint16_t code, float base) {
  return base + static_cast<float>(code >> 8) * RayShadows::kStep;
}
float farGround(std::uint16_t code, float base) {
  return base + static_cast<float>(code & 255) * RayShadows::kStep;
}

// A row of ground seen far ahead along +x and nothing between: the lowest ray over the unseen
// cells is the one to the nearest far cell (the least slope beyond them, from far to near). Where
// it stands more than depth above the far ground the cell is a shadow, with the ray's code
// rounded down and the ground's up; nearer the far cells, and behind the sensor, it is none.
TEST(RayShadows, AnUnseenCellBeforeGrazingGroundLiesInItsRaysShadow) {
  constexpr int kN = 91;  // 30 m at 0.33 m
  constexpr double kRes = 0.33;
  SlidingGrid grid(kN, kRes);
  grid.place(0.0, 0.0);
  RayShadows shadows(kN, kN * kRes, shadowConfig());
  ThreadPool pool(1);
  std::vector<float> low(static_cast<std::size_t>(kN) * kN, FLT_MAX);
  const Eigen::Vector3d sensor(0.1, 0.0, 0.0);  // on the column's line: one azimuth bin
  // Logical rows run along −x (SlidingGrid::cellCentre): row r's centre is at x = 15 − (r + ½)
  // · 0.33 m. The column of y ≈ 0 seen at z = −0.5 from x ≈ 13 m on (grazing: t ≈ −0.038).
  const int col = kN / 2;
  int far_row = -1;
  for (int r = 0; r < kN; ++r) {
    const double x = grid.cellCentre(r, col).x();
    if (x >= 13.0) low[static_cast<std::size_t>(r) * kN + col] = -0.5f, far_row = r;
  }
  ASSERT_GT(far_row, 0);
  Touched touched = touchedOf(low, 1);
  shadows.cast(pool, 1, sensor, grid, low.data(), touched.cells, touched.count, 3.0);
  const std::uint16_t* cells = shadows.cells();
  const float base = shadows.base();
  EXPECT_FLOAT_EQ(base, -RayShadows::kBelow);
  int shadowed = 0;
  for (int r = 0; r < kN; ++r) {
    const Eigen::Vector2d centre = grid.cellCentre(r, col);
    const std::uint16_t code = cells[static_cast<std::size_t>(r) * kN + col];
    const double d = std::hypot(centre.x() - sensor.x(), centre.y() - sensor.y());
    SCOPED_TRACE(centre.x());
    if (r <= far_row) {
      EXPECT_EQ(code, RayShadows::kNoShadow) << "a seen cell is no shadow";
      continue;
    }
    if (centre.x() <= sensor.x()) {
      EXPECT_EQ(code, RayShadows::kNoShadow) << "no ray passed over it";
      continue;
    }
    // The ray to the nearest far cell at ≈ 13.2 m, −0.5 m: over the cell at d · t.
    const double t = -0.5 / std::hypot(grid.cellCentre(far_row, col).x() - sensor.x(),
                                       grid.cellCentre(far_row, col).y() - sensor.y());
    const double over = d * t;
    if (over - (-0.5) > 0.2 + 0.05) {
      ASSERT_NE(code, RayShadows::kNoShadow);
      ++shadowed;
      EXPECT_LE(rayOver(code, base), over + 1e-4);
      EXPECT_GT(rayOver(code, base), over - RayShadows::kStep - 1e-4);
      EXPECT_GE(farGround(code, base), -0.5f - 1e-4f);
      EXPECT_LT(farGround(code, base), -0.5f + RayShadows::kStep);
    } else if (over - (-0.5) < 0.2 - 0.05) {
      EXPECT_EQ(code, RayShadows::kNoShadow) << "the ray ends within depth below it";
    }
  }
  EXPECT_GT(shadowed, 10);
  // A ray that is not grazing (the far ground at −2 m: t ≈ −0.15) casts no shadow.
  for (float& z : low)
    if (z != FLT_MAX) z = -2.f;
  shadows.cast(pool, 1, sensor, grid, low.data(), touched.cells, touched.count, 3.0);
  for (std::size_t k = 0; k < low.size(); ++k) EXPECT_EQ(shadows.cells()[k], RayShadows::kNoShadow);
}

// The rule one cell at a time (ray_shadows.hpp), in the float operations of the scalar lane:
// what the vector lanes must give bit for bit.
std::vector<std::uint16_t> oneCellAtATime(int n, double res, const Eigen::Vector3d& origin,
                                          const SlidingGrid& grid, const float* low,
                                          double min_distance, const SegmentationConfig& seg) {
  const int bins = static_cast<int>(std::ceil(0.5 * std::sqrt(2.0) * n * res / 1.0)) + 2;
  const float last = static_cast<float>(bins - 1);
  const float oz = static_cast<float>(origin.z());
  const float base = oz - RayShadows::kBelow;
  const auto nn = static_cast<std::size_t>(n);
  std::vector<float> slope(static_cast<std::size_t>(RayShadows::kAzimuths) * bins, FLT_MAX);
  std::vector<std::uint8_t> far(slope.size(), 0);
  const Eigen::Vector2d corner = grid.cellCentre(0, 0);
  auto geometry = [&](int r, int c, float& d, int& az, int& own, int& beyond) {
    const float dx = static_cast<float>(corner.x() - r * res - origin.x());
    const float dy = static_cast<float>(corner.y() - c * res - origin.y());
    d = std::sqrt(dx * dx + dy * dy);
    if (!(d > 0.f)) return false;
    az = RayShadows::azimuthOf(dx, dy);
    own = static_cast<int>(std::min(d * 1.f, last));
    beyond = static_cast<int>(std::min(d * 1.f + 1.f, last));
    return true;
  };
  for (int r = 0; r < n; ++r) {
    for (int c = 0; c < n; ++c) {
      const float z = low[static_cast<std::size_t>(r) * nn + c];
      float d;
      int az, own, beyond;
      if (z == FLT_MAX || !std::isfinite(z) || !geometry(r, c, d, az, own, beyond)) continue;
      if (!(d >= static_cast<float>(min_distance))) continue;
      const std::size_t at = static_cast<std::size_t>(az) * bins + own;
      const float t = (z - oz) / d;
      const auto code = static_cast<std::uint8_t>(
          std::clamp(std::ceil((z - base) * (1.f / RayShadows::kStep)), 0.f, 255.f));
      // The least slope, the lower far ground on a tie.
      if (t < slope[at] || (t == slope[at] && code < far[at])) slope[at] = t, far[at] = code;
    }
  }
  for (int a = 0; a < RayShadows::kAzimuths; ++a) {
    for (int b = bins - 2; b >= 0; --b) {
      const std::size_t at = static_cast<std::size_t>(a) * bins + b;
      if (slope[at + 1] < slope[at]) slope[at] = slope[at + 1], far[at] = far[at + 1];
    }
  }
  std::vector<std::uint16_t> cells(nn * nn, RayShadows::kNoShadow);
  for (int r = 0; r < n; ++r) {
    for (int c = 0; c < n; ++c) {
      const std::size_t k = static_cast<std::size_t>(r) * nn + c;
      float d;
      int az, own, beyond;
      if (low[k] != FLT_MAX || !geometry(r, c, d, az, own, beyond)) continue;
      const std::size_t at = static_cast<std::size_t>(az) * bins + beyond;
      const float t = slope[at];
      if (!(t < FLT_MAX) || !(t > -static_cast<float>(seg.terrain_shadow_ray_slope))) continue;
      const float over = oz + d * t;
      const float far_ground = base + static_cast<float>(far[at]) * RayShadows::kStep;
      if (far[at] == 255 || !(over - far_ground > static_cast<float>(seg.terrain_shadow_depth_m)))
        continue;
      const float steps = std::floor((over - base) * (1.f / RayShadows::kStep));
      if (steps < 0.f) continue;
      cells[k] = static_cast<std::uint16_t>(
          static_cast<std::uint16_t>(std::min(steps, 255.f)) << 8 | far[at]);
    }
  }
  return cells;
}

// The cells whose code `shadows` gives otherwise than one cell at a time (oneCellAtATime, the
// sensor's self-hit radius 3.46 m); the shadows among the expected codes are added to `marked`.
int cellsNotAsOneAtATime(const RayShadows& shadows, int n, double res,
                         const Eigen::Vector3d& origin, const SlidingGrid& grid,
                         const std::vector<float>& low, const SegmentationConfig& seg,
                         int& marked) {
  const std::vector<std::uint16_t> expected =
      oneCellAtATime(n, res, origin, grid, low.data(), 3.46, seg);
  int differ = 0;
  for (std::size_t k = 0; k < expected.size(); ++k) {
    differ += shadows.cells()[k] != expected[k];
    marked += expected[k] != RayShadows::kNoShadow;
  }
  return differ;
}

// Grids whose rows are not a multiple of the lanes or the blocks (the scalar tails), the sensor
// on a cell corner and off it, some low points not finite, the touched cells in any order and
// parts, some slopes alike (0, the sensor's height): the same codes in every cell. The grids' range
// bins (11 … 100) cross the sixteen-lane look-up's registers of candidate words (16, 32, 48, 64
// bins), fill the 96 it keeps in registers (400 cells) and pass them (420: gathered). (It fails
// with the third register's words taken from bin 72 on instead of 64.)
TEST(RayShadows, VectorLanesGiveTheCodesOfOneCellAtATime) {
  const SegmentationConfig seg = shadowConfig();
  std::mt19937 rng(13);
  std::uniform_real_distribution<float> ground(-2.2f, -1.2f), raised(-0.9f, 0.4f);
  std::uniform_real_distribution<double> offset(-0.3, 0.3);
  std::bernoulli_distribution seen(0.12), top(0.1), odd(0.002), tie(0.05);
  int marked = 0;
  ThreadPool pool(2);
  for (int n : {37, 67, 130, 201, 270, 400, 420}) {
    for (int trial = 0; trial < 3; ++trial) {
      SCOPED_TRACE(testing::Message() << n << " cells, trial " << trial);
      const double res = 0.33;
      SlidingGrid grid(n, res);
      grid.place(5.0, -3.0);
      RayShadows shadows(n, n * res, seg);
      // Trial 0: the sensor on the corner between the centre cells; else off it.
      const Eigen::Vector3d origin(5.0 + (trial ? offset(rng) : 0.0),
                                   -3.0 + (trial ? offset(rng) : 0.0), 1.7);
      std::vector<float> low(static_cast<std::size_t>(n) * n, FLT_MAX);
      for (float& z : low) {
        if (!seen(rng)) continue;
        z = 1.7f + (top(rng) ? raised(rng) : ground(rng));
        if (tie(rng)) z = 1.7f;  // slope 0: alike in cells at any distance
        if (odd(rng)) z = std::numeric_limits<float>::quiet_NaN();
      }
      // The touched cells in any order, in one part or in three (the thread count's bands), the
      // cells' codes on one task or on 1 + trial of two threads.
      const Touched touched = touchedOf(low, 1 + 2 * (trial % 2), &rng);
      shadows.cast(pool, 1 + trial, origin, grid, low.data(), touched.cells, touched.count, 3.46);
      EXPECT_EQ(cellsNotAsOneAtATime(shadows, n, res, origin, grid, low, seg, marked), 0);
    }
  }
  EXPECT_GT(marked, 100) << "some cells must be shadows for the comparison to mean anything";
}

// Two threads and two bands (the segmenter's two-thread table: each task writes the bins of its
// half of the azimuths from its band's cells, the cells of the other half's bins afterwards): the
// bands split by rows at the grid's middle as the segmenter's, with a few cells of the other side
// (deferred), swapped (nearly every cell deferred: more than fit, the band read again) and in
// random halves: the same codes in every cell as one cell at a time.
TEST(RayShadows, TwoThreadsHalvesOfTheAzimuthsGiveTheCodesOfOneCellAtATime) {
  const SegmentationConfig seg = shadowConfig();
  std::mt19937 rng(29);
  std::uniform_real_distribution<float> ground(-2.2f, -1.2f), raised(-0.9f, 0.4f);
  std::uniform_real_distribution<double> offset(-0.3, 0.3);
  std::bernoulli_distribution seen(0.12), top(0.1), tie(0.05);
  ThreadPool pool(2);
  int marked = 0;
  for (int n : {67, 130, 201}) {
    for (int split = 0; split < 4; ++split) {
      SCOPED_TRACE(testing::Message() << n << " cells, split " << split);
      const double res = 0.33;
      SlidingGrid grid(n, res);
      grid.place(5.0, -3.0);
      RayShadows shadows(n, n * res, seg);
      const Eigen::Vector3d origin(5.0 + offset(rng), -3.0 + offset(rng), 1.7);
      std::vector<float> low(static_cast<std::size_t>(n) * n, FLT_MAX);
      for (float& z : low) {
        if (!seen(rng)) continue;
        z = 1.7f + (top(rng) ? raised(rng) : ground(rng));
        if (tie(rng)) z = 1.7f;
      }
      Touched touched = touchedOf(low, 1, &rng);
      const std::vector<int> all = touched.cells[0];
      std::vector<int> bands[2];
      const int middle = n / 2 * n;  // the segmenter's bands: rows [0, N / 2) and the rest
      for (std::size_t j = 0; j < all.size(); ++j) {
        const int k = all[j];
        int band = k < middle ? 0 : 1;
        if (split == 1 && j % 97 == 0) band = 1 - band;  // a few of the other side
        if (split == 2) band = 1 - band;                 // swapped: nearly all deferred
        if (split == 3) band = static_cast<int>(j % 2);  // random halves
        bands[band].push_back(k);
      }
      touched.cells.assign({bands[0], bands[1]});
      touched.count = {bands[0].size(), bands[1].size()};
      shadows.cast(pool, 2, origin, grid, low.data(), touched.cells, touched.count, 3.46);
      EXPECT_EQ(cellsNotAsOneAtATime(shadows, n, res, origin, grid, low, seg, marked), 0);
    }
  }
  EXPECT_GT(marked, 100) << "some cells must be shadows for the comparison to mean anything";
}

}  // namespace
}  // namespace terragrid
