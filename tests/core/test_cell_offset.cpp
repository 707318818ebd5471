#include <gtest/gtest.h>

#include <cstdint>
#include <random>
#include <vector>

#include "cell_offset.hpp"           // core/src: internal to terragrid_core
#include "point_classification.hpp"  // core/src
#include "point_indexing.hpp"        // core/src: PointKind
#include "terragrid/label.hpp"

using terragrid::CellOffset;

namespace {

// The ring buffer's offset of logical (r, c), as SlidingGrid's row and column tables give it.
std::int32_t physical(int n, int row0, int col0, int r, int c) {
  return ((r + row0) % n) * n + (c + col0) % n;
}

}  // namespace

// Every cell of small and odd grids, with the ring buffer's start anywhere (0, inside, last).
TEST(CellOffset, EveryCellOfSmallGrids) {
  for (const int n : {16, 17, 364, 365}) {
    for (const auto& [row0, col0] : {std::pair{0, 0}, {n - 1, 0}, {0, n - 1}, {n / 3, n / 2 + 1}}) {
      const CellOffset grid(n, row0, col0);
      for (int r = 0; r < n; ++r) {
        for (int c = 0; c < n; ++c) {
          ASSERT_EQ(grid.of(r * n + c), physical(n, row0, col0, r, c))
              << "n " << n << " row0 " << row0 << " col0 " << col0 << " cell " << r << "," << c;
        }
      }
    }
  }
}

// The first and last cell of every row of the largest grid the configuration allows (8192: the
// quotient's rounding is tightest there and at a row's first cell).
TEST(CellOffset, RowEdgesOfTheLargestGrid) {
  constexpr int n = 8192;
  const CellOffset grid(n, 4097, 8191);
  for (int r = 0; r < n; ++r) {
    for (const int c : {0, 1, n - 2, n - 1}) {
      ASSERT_EQ(grid.of(r * n + c), physical(n, 4097, 8191, r, c)) << r << "," << c;
    }
  }
}

// classifyPoints writes each point's offset from its cell, on the vector lanes and on the
// scalar tail alike (a range whose length is not a multiple of four, starting off a multiple);
// points outside the grid (cell −1) are unclassified whatever offset they get. With the layers'
// marks instead, the observed and obstacle layers are those of the labels at those offsets.
TEST(CellOffset, ClassificationWritesTheOffsets) {
  constexpr int n = 365;
  const CellOffset grid(n, 200, 364);
  std::mt19937 random(7);
  std::uniform_int_distribution<int> any_cell(0, n * n - 1);
  constexpr std::size_t kPoints = 1003;
  std::vector<std::int32_t> cells(kPoints);
  std::vector<std::uint8_t> kinds(kPoints);
  std::vector<Eigen::Vector3f> points(kPoints, Eigen::Vector3f(1.f, 2.f, 0.5f));
  for (std::size_t i = 0; i < kPoints; ++i) {
    const bool outside = i % 7 == 3;
    cells[i] = outside ? -1 : any_cell(random);
    kinds[i] = outside ? terragrid::kOutside
                       : (i % 11 == 5 ? terragrid::kOutlier : terragrid::kStatistics);
  }
  std::vector<float> variance(static_cast<std::size_t>(n) * n, 0.01f);
  // Ground at 0 except at one physical offset per point's cell (odd points): 1 m there, so a
  // point at 0.5 m is ground only if classification reads the height at the right offset.
  std::vector<float> height(static_cast<std::size_t>(n) * n, 0.f);
  for (std::size_t i = 1; i < kPoints; i += 2) {
    if (cells[i] >= 0) height[static_cast<std::size_t>(grid.of(cells[i]))] = 1.f;
  }
  terragrid::PointClassification in;
  in.kind = kinds.data();
  in.cell = cells.data();
  in.grid = grid;
  in.points = points.data();
  in.variance = variance.data();
  in.height = height.data();
  in.slope = 0.5;
  in.max_tolerance = 0.3;
  in.min_tolerance = 0.1;
  constexpr std::size_t lo = 2, hi = kPoints;
  std::vector<std::uint8_t> labels(kPoints, 255);
  std::vector<std::int32_t> offsets(hi - lo, -5);
  std::size_t counts[4] = {0, 0, 0, 0};
  terragrid::classifyPoints(in, lo, hi, labels.data(), counts, offsets.data(), nullptr);
  using terragrid::Label;
  for (std::size_t i = lo; i < hi; ++i) {
    if (kinds[i] == terragrid::kOutside) {
      EXPECT_EQ(labels[i], static_cast<std::uint8_t>(Label::kUnclassified)) << i;
      continue;
    }
    EXPECT_EQ(offsets[i - lo], grid.of(cells[i])) << "point " << i;
    if (kinds[i] == terragrid::kOutlier) continue;
    const bool raised = height[static_cast<std::size_t>(grid.of(cells[i]))] == 1.f;
    EXPECT_EQ(labels[i], static_cast<std::uint8_t>(raised ? Label::kGround : Label::kObstacle))
        << "point " << i;
  }

  std::vector<float> observed(height.size(), 0.f), obstacles(height.size(), 0.f);
  std::vector<float> want_observed(height.size(), 0.f), want_obstacles(height.size(), 0.f);
  std::vector<int> first(height.size(), -1);
  terragrid::LayerMarks marks{observed.data(), obstacles.data(), first.data()};
  std::vector<std::uint8_t> again(kPoints, 255);
  std::size_t counts_again[4] = {0, 0, 0, 0};
  terragrid::classifyPoints(in, lo, hi, again.data(), counts_again, nullptr, &marks);
  std::size_t distinct = 0;
  for (std::size_t i = lo; i < hi; ++i) {
    EXPECT_EQ(again[i], labels[i]) << i;
    if (kinds[i] == terragrid::kOutside) continue;
    const auto o = static_cast<std::size_t>(offsets[i - lo]);
    want_observed[o] = 1.f;
    if (labels[i] == static_cast<std::uint8_t>(Label::kObstacle)) {
      distinct += want_obstacles[o] == 0.f;
      want_obstacles[o] += 1.f;
    }
  }
  EXPECT_EQ(observed, want_observed);
  EXPECT_EQ(obstacles, want_obstacles);
  EXPECT_EQ(static_cast<std::size_t>(marks.first - first.data()), distinct);
  for (int* f = first.data(); f != marks.first; ++f) EXPECT_GT(want_obstacles[*f], 0.f);
}
