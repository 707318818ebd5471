// The reach's sweeps (cone_sweeps.cpp) on a small grid whose rows are alike: a seeded ground,
// a cell the reach walks into, a long gap of unseen cells and a top 1.3 m up behind it.
#include <gtest/gtest.h>

#include <cfloat>
#include <cstdint>
#include <vector>

#include "cone_sweeps.hpp"  // core/src: internal to terragrid_core

namespace terragrid {
namespace {

constexpr int kN = 16;
constexpr int kEntry = 2;  // the cell between the seeded ground and the gap
constexpr int kTop = 14;   // the top's cells, after 11 unseen ones

// The reach at the top after the row and column sweeps, with the entry cell a wall or not.
float reachAtTop(bool entry_wall) {
  const std::size_t cells = static_cast<std::size_t>(kN) * kN;
  std::vector<float> low(cells, FLT_MAX), height(cells, 0.f), confidence(cells, 0.f);
  std::vector<std::uint8_t> wall(cells, 0);
  std::vector<int> row_offset(kN);
  for (int r = 0; r < kN; ++r) {
    row_offset[static_cast<std::size_t>(r)] = r * kN;
    float* row = low.data() + r * kN;
    row[0] = row[1] = row[kEntry] = 0.f;
    row[kTop] = 1.3f;
    confidence[static_cast<std::size_t>(r * kN)] = 1.f;  // confident old ground at column 0
    wall[static_cast<std::size_t>(r * kN + kEntry)] = entry_wall ? 1 : 0;
  }
  ConeSweepInput in;
  in.n = kN;
  in.low = low.data();
  in.height = height.data();
  in.confidence = confidence.data();
  in.row_offset = row_offset.data();
  in.rise = 0.1f;
  in.accept = 0.4f;
  in.confident = 0.5f;
  in.base_z = FLT_MAX;  // no seed under the vehicle
  in.gap_rise = 0.4f;
  in.gap_cells = 5.f;
  in.trend_noise = 0.f;
  in.wall = wall.data();
  const std::size_t floats = coneArrayFloats(kN);
  std::vector<float> cone(floats), reach(floats), trend(floats), gap(floats),
      scratch(coneRowScratch(kN)), pure(kN);
  coneRowSweeps(in, 0, kN, cone.data(), reach.data(), trend.data(), gap.data(), scratch.data());
  coneColumnSweeps(in, 0, kN, cone.data(), reach.data(), trend.data(), gap.data(), pure.data());
  return reach[static_cast<std::size_t>(3 * kN + kTop)];
}

// Past gap_cells the reach rises at the slope limit (a slope's path that failed to climb), so
// the top is reached from compact ground: 11 cells at 0.1 m, then the top at the step: 1.1 + 0.1 m.
TEST(ConeSweeps, ALongGapAfterCompactGroundRisesAtTheSlopeLimit) {
  EXPECT_NEAR(reachAtTop(false), 1.2f, 1e-5f);
}

// Entered over a wall (the entry cell's points spread like an object's side), the gap rises only
// by its allowance: the top 1.3 m up stays above the reach, which stays level under it.
TEST(ConeSweeps, AGapEnteredOverAWallRisesOnlyByItsAllowance) {
  EXPECT_NEAR(reachAtTop(true), 0.4f, 1e-5f);
}

}  // namespace
}  // namespace terragrid
