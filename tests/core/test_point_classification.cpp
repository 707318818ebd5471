#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <vector>

#include "point_classification.hpp"  // core/src: internal to terragrid_core
#include "point_indexing.hpp"        // core/src: PointKind

// classifyPoints' lanes give the labels of its scalar reference (a range shorter than the lanes'
// width is all scalar tail), point by point, for points at every distance from the sensor (the
// tolerance's square root and division on the lanes), cells whose variance is 0 (0/0: ground)
// or tiny, ground heights around the points' and points outside the grid.
TEST(PointClassification, LanesGiveTheScalarLabels) {
  constexpr int n = 365;
  const terragrid::CellOffset grid(n, 17, 300);
  std::mt19937 random(5);
  std::uniform_int_distribution<int> any_cell(0, n * n - 1);
  std::uniform_real_distribution<float> any_xy(-60.f, 60.f), any_z(-0.6f, 0.6f),
      any_variance(0.f, 0.02f);
  const std::size_t cells_total = static_cast<std::size_t>(n) * n;
  std::vector<float> variance(cells_total), height(cells_total);
  for (std::size_t k = 0; k < cells_total; ++k) {
    variance[k] = k % 17 == 0 ? 0.f : any_variance(random);
    height[k] = any_z(random) * 0.5f;
  }
  constexpr std::size_t kPoints = 4099;
  std::vector<std::int32_t> cells(kPoints);
  std::vector<std::uint8_t> kinds(kPoints);
  std::vector<Eigen::Vector3f> points(kPoints);
  for (std::size_t i = 0; i < kPoints; ++i) {
    const bool outside = i % 23 == 3;
    cells[i] = outside ? -1 : any_cell(random);
    kinds[i] = outside ? terragrid::kOutside
                       : (i % 29 == 5 ? terragrid::kOutlier : terragrid::kStatistics);
    points[i] = Eigen::Vector3f(any_xy(random), any_xy(random), any_z(random));
    if (i % 31 == 7) points[i].x() = std::numeric_limits<float>::quiet_NaN();
  }
  terragrid::PointClassification in;
  in.kind = kinds.data();
  in.cell = cells.data();
  in.grid = grid;
  in.points = points.data();
  in.origin_x = 3.25f, in.origin_y = -1.5f;
  in.variance = variance.data();
  in.height = height.data();
  in.slope = 0.0001;
  in.max_tolerance = 0.3;
  in.min_tolerance = 0.05;
  std::vector<std::uint8_t> lanes(kPoints, 255), scalar(kPoints, 255);
  std::size_t lane_counts[4] = {}, scalar_counts[4] = {};
  constexpr std::size_t lo = 1;
  terragrid::classifyPoints(in, lo, kPoints, lanes.data(), lane_counts, nullptr, nullptr);
  for (std::size_t i = lo; i < kPoints; ++i) {
    terragrid::classifyPoints(in, i, i + 1, scalar.data(), scalar_counts, nullptr, nullptr);
  }
  std::size_t between = 0;  // points whose tolerance is neither bound: the square root decides
  for (std::size_t i = lo; i < kPoints; ++i) {
    ASSERT_EQ(lanes[i], scalar[i]) << "point " << i;
    if (kinds[i] != terragrid::kStatistics || !(variance[static_cast<std::size_t>(cells[i])] > 0.f))
      continue;
    const float dx = points[i].x() - in.origin_x, dy = points[i].y() - in.origin_y;
    const double t = in.slope * std::sqrt(dx * dx + dy * dy) /
                     variance[static_cast<std::size_t>(cells[i])] * in.max_tolerance;
    between += t > in.min_tolerance && t < in.max_tolerance;
  }
  for (int k = 0; k < 4; ++k) EXPECT_EQ(lane_counts[k], scalar_counts[k]) << "label " << k;
  EXPECT_GT(between, kPoints / 10);
  EXPECT_GT(lane_counts[1], 0u);
  EXPECT_GT(lane_counts[2], 0u);
}
