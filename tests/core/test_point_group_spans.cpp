#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cstdint>
#include <random>
#include <vector>

#include "point_group_spans.hpp"  // core/src: internal to terragrid_core

using terragrid::CellSpan;
using terragrid::forEachBandRun;
using terragrid::kGroupPoints;
using terragrid::pointGroups;
using terragrid::spanGroups;

namespace {

// Cells as a scan gives them: runs along a ring that stay in one band for a while, with points
// outside the grid (−1) among them, and runs that end or start right at a band's edge (2, 3 or 8
// bands); the last group is partial.
std::vector<std::int32_t> ringLikeCells(std::size_t points, int cells, unsigned seed) {
  std::mt19937 random(seed);
  std::uniform_int_distribution<int> any(0, cells - 1), run(1, 300), outside(0, 9), near(0, 6),
      edge(0, 3), bands(0, 2), band(1, 7);
  std::vector<std::int32_t> out;
  while (out.size() < points) {
    int base = any(random);
    if (edge(random) == 0) {
      const int of = std::array<int, 3>{2, 3, 8}[static_cast<std::size_t>(bands(random))];
      base = std::max(0, cells / of * std::min(band(random), of - 1) - near(random));
    }
    for (int k = run(random); k > 0 && out.size() < points; --k) {
      out.push_back(outside(random) == 0 ? -1 : std::min(cells - 1, base + k % 7));
    }
  }
  return out;
}

}  // namespace

// A band's runs hold every point of the band, in input order, each once; the groups they leave
// out hold none of its points (so a band's pass over its runs does what a pass over every point
// did).
TEST(PointGroupSpans, BandRunsHoldEveryPointOfTheBandInOrder) {
  const int cells = 364 * 364;
  for (unsigned seed = 1; seed <= 5; ++seed) {
    const std::size_t points = 20000 + 37 * seed;  // not a multiple of the group size
    const std::vector<std::int32_t> cell = ringLikeCells(points, cells, seed);
    std::vector<CellSpan> spans(pointGroups(points));
    // As the index tasks write them: ranges starting at a group's first point.
    for (std::size_t lo = 0; lo < points; lo += 10 * kGroupPoints) {
      spanGroups(cell.data(), lo, std::min(lo + 10 * kGroupPoints, points), spans.data());
    }
    for (int bands : {2, 3, 8}) {
      for (int band = 0; band < bands; ++band) {
        const int cell_lo = cells / bands * band;
        const int cell_hi = band + 1 == bands ? cells : cells / bands * (band + 1);
        std::vector<std::size_t> visited;
        std::size_t last_hi = 0;
        forEachBandRun(spans.data(), points, cell_lo, cell_hi, [&](std::size_t lo, std::size_t hi) {
          ASSERT_LT(lo, hi);
          ASSERT_LE(hi, points);
          ASSERT_TRUE(visited.empty() || lo > last_hi) << "runs are maximal and in order";
          for (std::size_t i = lo; i < hi; ++i) visited.push_back(i);
          last_hi = hi;
        });
        std::vector<std::size_t> expected, in_runs;
        for (std::size_t i = 0; i < points; ++i) {
          if (cell[i] >= cell_lo && cell[i] < cell_hi) expected.push_back(i);
        }
        for (std::size_t i : visited) {
          if (cell[i] >= cell_lo && cell[i] < cell_hi) in_runs.push_back(i);
        }
        EXPECT_EQ(in_runs, expected) << "seed " << seed << ", band " << band << " of " << bands;
        // The runs skip something: a band does not read every point.
        EXPECT_LT(visited.size(), points) << "seed " << seed << ", band " << band;
      }
    }
  }
}

// A group of points outside the grid only meets no band; an empty scan has no runs.
TEST(PointGroupSpans, OutsidePointsAndEmptyScans) {
  const std::vector<std::int32_t> cell(3 * kGroupPoints, -1);
  std::vector<CellSpan> spans(pointGroups(cell.size()));
  spanGroups(cell.data(), 0, cell.size(), spans.data());
  int runs = 0;
  forEachBandRun(spans.data(), cell.size(), 0, 1000, [&](std::size_t, std::size_t) { ++runs; });
  EXPECT_EQ(runs, 0);
  forEachBandRun(spans.data(), 0, 0, 1000, [&](std::size_t, std::size_t) { ++runs; });
  EXPECT_EQ(runs, 0);
}
