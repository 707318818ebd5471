// SeenLowBound: a far cell's height stands at most at the lowest point seen in it, or in its
// 5 × 5 block rising at the slope limit per cell, over every scan since the cell entered.
#include <gtest/gtest.h>

#include <cfloat>
#include <numeric>
#include <vector>

#include "seen_low_bound.hpp"  // core/src: internal to terragrid_core

namespace {

using terragrid::SeenLowBound;

constexpr int kN = 16;
constexpr float kRise = 0.2f;

// A grid in the ring buffer's layout, its columns shifted by `col0` (the wrap inside a row).
struct Grid {
  std::vector<int> row_offset, col_index;
  std::vector<float> height, low;
  // Every cell far (the 3 × 3 disc empty) unless a row's disc is set.
  std::vector<int> disc_lo = std::vector<int>(kN, kN), disc_hi = std::vector<int>(kN, kN);
  explicit Grid(int col0) : row_offset(kN), col_index(kN), height(kN * kN, 5.f) {
    for (int r = 0; r < kN; ++r) row_offset[r] = r * kN;
    for (int c = 0; c < kN; ++c) col_index[c] = (c + col0) % kN;
    clearLow();
  }
  void clearLow() { low.assign(kN * kN, FLT_MAX); }
  float& h(int r, int c) { return height[row_offset[r] + col_index[c]]; }
  float& l(int r, int c) { return low[r * kN + c]; }
  void apply(SeenLowBound& b) {
    b.apply(low.data(), height.data(), row_offset.data(), col_index.data(), disc_lo.data(),
            disc_hi.data());
  }
};

TEST(SeenLowBound, AFarHeightGoesDownToThePointsSeenInAnEarlierScan) {
  for (int col0 : {0, 5, 13}) {
    SCOPED_TRACE(col0);
    Grid g(col0);
    SeenLowBound bound(kN, kRise, 0.f);
    bound.reset(0.f);
    // Scan 1: a point at 1.00 m in (8, 8).
    g.l(8, 8) = 1.0f;
    g.apply(bound);
    EXPECT_NEAR(g.h(8, 8), 1.0f, 0.011f);
    EXPECT_GE(g.h(8, 8), 1.0f) << "rounded up: never below the point";
    EXPECT_NEAR(g.h(8, 9), 1.2f, 0.011f);   // one cell away: one rise
    EXPECT_NEAR(g.h(9, 9), 1.2f, 0.011f);   // diagonal: Chebyshev distance 1
    EXPECT_NEAR(g.h(10, 7), 1.4f, 0.011f);  // two cells
    EXPECT_FLOAT_EQ(g.h(8, 11), 5.f);       // three cells: outside the block
    EXPECT_FLOAT_EQ(g.h(1, 8), 5.f);        // the grid's edge rows are not patch rows
    // Scan 2: the spiral raised the heights again, and this scan sees only a higher point
    // there: the earlier scan's point still bounds them.
    g.height.assign(kN * kN, 5.f);
    g.clearLow();
    g.l(8, 8) = 3.0f;
    g.apply(bound);
    EXPECT_NEAR(g.h(8, 8), 1.0f, 0.011f);
    EXPECT_NEAR(g.h(7, 10), 1.4f, 0.011f);
    // A height already below the bound stays.
    g.h(8, 8) = 0.5f;
    g.apply(bound);
    EXPECT_FLOAT_EQ(g.h(8, 8), 0.5f);
  }
}

TEST(SeenLowBound, TheDiscTheMarginAndAnEnteringCell) {
  Grid g(3);
  SeenLowBound bound(kN, kRise, 0.1f);
  bound.reset(10.f);
  g.l(8, 8) = 11.0f;
  g.disc_lo[8] = 7, g.disc_hi[8] = 9;  // (8, 7) and (8, 8) are 3 × 3 patches: left alone
  g.apply(bound);
  EXPECT_FLOAT_EQ(g.h(8, 8), 5.f);
  EXPECT_FLOAT_EQ(g.h(8, 7), 5.f);
  g.height.assign(kN * kN, 20.f);
  g.apply(bound);
  EXPECT_FLOAT_EQ(g.h(8, 8), 20.f);
  EXPECT_NEAR(g.h(8, 9), 11.3f, 0.011f);  // one rise plus the margin
  EXPECT_NEAR(g.h(7, 8), 11.3f, 0.011f);
  // The cell left the grid and another entered at its storage: nothing seen there any more.
  bound.forget(static_cast<std::size_t>(g.row_offset[8] + g.col_index[8]));
  g.height.assign(kN * kN, 20.f);
  g.clearLow();
  g.apply(bound);
  EXPECT_FLOAT_EQ(g.h(8, 9), 20.f);
  EXPECT_FLOAT_EQ(g.h(7, 8), 20.f);
}

TEST(SeenLowBound, APointOutOfTheStoredRangeOnlyLoosensTheBound) {
  Grid g(0);
  SeenLowBound bound(kN, kRise, 0.f);
  bound.reset(0.f);
  g.l(8, 8) = 400.f;   // above the int16 cm range: not kept
  g.l(4, 4) = -400.f;  // below it: kept at -327.68 m, above the point
  g.height.assign(kN * kN, 500.f);
  g.apply(bound);
  EXPECT_FLOAT_EQ(g.h(8, 8), 500.f);
  EXPECT_NEAR(g.h(4, 4), -327.68f, 0.011f);
  EXPECT_GE(g.h(4, 4), -400.f);
  // A new placement forgets everything.
  bound.reset(0.f);
  g.clearLow();
  g.height.assign(kN * kN, 500.f);
  g.apply(bound);
  EXPECT_FLOAT_EQ(g.h(4, 4), 500.f);
}

}  // namespace
