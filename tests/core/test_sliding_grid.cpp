#include <gtest/gtest.h>

#include <cmath>

#include <set>

#include "terragrid/sliding_grid.hpp"

using terragrid::SlidingGrid;

namespace {

SlidingGrid makeGrid() {
  SlidingGrid g(364, 0.33);
  g.addLayer("height", 0.f);
  g.place(10.0, -5.0);
  return g;
}

}  // namespace

TEST(SlidingGrid, IndexingFollowsTheSpec) {
  SlidingGrid g = makeGrid();
  // The grid position is the corner between cells 181 and 182; r grows towards -x.
  int r = -1, c = -1;
  ASSERT_TRUE(g.cellOf(10.0 + 0.01, -5.0 + 0.01, r, c));
  EXPECT_EQ(r, 181);
  EXPECT_EQ(c, 181);
  ASSERT_TRUE(g.cellOf(10.0 - 0.01, -5.0 - 0.01, r, c));
  EXPECT_EQ(r, 182);
  EXPECT_EQ(c, 182);
  ASSERT_TRUE(g.cellOf(10.0 + 60.0, -5.0 + 60.0, r, c));
  EXPECT_EQ(r, 0);
  EXPECT_EQ(c, 0);
  EXPECT_FALSE(g.cellOf(10.0 + 60.1, -5.0, r, c));
  EXPECT_FALSE(g.cellOf(10.0 - 60.07, -5.0, r, c));
  const Eigen::Vector2d centre = g.cellCentre(181, 181);
  EXPECT_NEAR(centre.x(), 10.0 + 0.165, 1e-9);
  EXPECT_NEAR(centre.y(), -5.0 + 0.165, 1e-9);
  for (int rr : {0, 17, 181, 363}) {
    for (int cc : {0, 200, 363}) {
      const Eigen::Vector2d p = g.cellCentre(rr, cc);
      ASSERT_TRUE(g.cellOf(p.x(), p.y(), r, c));
      EXPECT_EQ(r, rr);
      EXPECT_EQ(c, cc);
    }
  }
}

TEST(SlidingGrid, ACellThatStaysKeepsItsValueAndStorage) {
  SlidingGrid g = makeGrid();
  const int h = g.layerId("height");
  const float* storage = g.layer(h);
  int r, c;
  ASSERT_TRUE(g.cellOf(20.0, 0.0, r, c));
  g.at(h, r, c) = 7.5f;
  g.moveTo(10.0 + 3 * 0.33, -5.0 - 2 * 0.33, [](int, int) {});
  EXPECT_EQ(g.layer(h), storage) << "a move must not reallocate or copy the layers";
  int r2, c2;
  ASSERT_TRUE(g.cellOf(20.0, 0.0, r2, c2));
  EXPECT_EQ(r2, r + 3);
  EXPECT_EQ(c2, c - 2);
  EXPECT_FLOAT_EQ(g.at(h, r2, c2), 7.5f);
}

TEST(SlidingGrid, EnteringCellsAreHandedOutExactlyOnce) {
  SlidingGrid g = makeGrid();
  std::set<std::pair<int, int>> entered;
  int calls = 0;
  const Eigen::Vector2i shift = g.moveTo(10.0 + 3 * 0.33, -5.0 - 2 * 0.33, [&](int r, int c) {
    entered.insert({r, c});
    ++calls;
  });
  EXPECT_EQ(shift, Eigen::Vector2i(3, -2));
  // Moving +x by 3 brings in rows 0..2; moving -y by 2 brings in columns 362, 363.
  EXPECT_EQ(calls, static_cast<int>(entered.size()));
  EXPECT_EQ(calls, 3 * 364 + 2 * 364 - 3 * 2);
  for (const auto& [r, c] : entered) EXPECT_TRUE(r < 3 || c >= 362) << r << "," << c;
}

TEST(SlidingGrid, ACellThatLeavesAndComesBackIsReset) {
  SlidingGrid g = makeGrid();
  const int h = g.layerId("height");
  int r, c;
  ASSERT_TRUE(g.cellOf(10.0 + 50.0, -5.0, r, c));
  g.at(h, r, c) = 3.f;
  // Drive 40 m towards -x: the cell at x = 60 leaves the window ...
  g.moveTo(10.0 - 40.0, -5.0, [&](int rr, int cc) { g.at(h, rr, cc) = -1.f; });
  EXPECT_FALSE(g.cellOf(10.0 + 50.0, -5.0, r, c));
  // ... and comes back reset when we return.
  g.moveTo(10.0, -5.0, [&](int rr, int cc) { g.at(h, rr, cc) = -2.f; });
  ASSERT_TRUE(g.cellOf(10.0 + 50.0, -5.0, r, c));
  EXPECT_FLOAT_EQ(g.at(h, r, c), -2.f);
}

TEST(SlidingGrid, MovesRoundHalvesAwayFromZero) {
  SlidingGrid g = makeGrid();
  EXPECT_EQ(g.moveTo(10.0 + 0.33 * 0.49, -5.0, [](int, int) {}), Eigen::Vector2i(0, 0));
  EXPECT_EQ(g.moveTo(10.0 + 0.33 * 0.51, -5.0 - 0.33 * 1.6, [](int, int) {}),
            Eigen::Vector2i(1, -2));
  EXPECT_NEAR(g.position().x(), 10.33, 1e-9);
  EXPECT_NEAR(g.position().y(), -5.66, 1e-9);
}

TEST(SlidingGrid, AJumpLargerThanTheGridResetsEverything) {
  SlidingGrid g = makeGrid();
  int calls = 0;
  g.moveTo(10.0 + 500.0, -5.0, [&](int, int) { ++calls; });
  EXPECT_EQ(calls, 364 * 364);
}

// Issue 11 item 4: a jump of more cells than an int holds (1e12 m at 0.33 m) used to overflow
// the shift; it re-seats the grid, and a non-finite target does not move it.
TEST(SlidingGrid, AnyJumpReseatsWithoutOverflow) {
  SlidingGrid g = makeGrid();
  int calls = 0;
  const Eigen::Vector2i shift = g.moveTo(1e12, -1e12, [&](int, int) { ++calls; });
  EXPECT_EQ(calls, 364 * 364);
  EXPECT_EQ(shift, Eigen::Vector2i(364, -364));  // clamped to ±cells
  EXPECT_NEAR(g.position().x(), 1e12, 0.33);
  EXPECT_NEAR(g.position().y(), -1e12, 0.33);
  calls = 0;
  g.moveTo(1e12 + 1.0, -1e12, [&](int, int) { ++calls; });  // and slides on normally
  EXPECT_EQ(calls, 3 * 364);
  calls = 0;
  const Eigen::Vector2d before = g.position();
  EXPECT_EQ(g.moveTo(std::nan(""), 0.0, [&](int, int) { ++calls; }), Eigen::Vector2i(0, 0));
  EXPECT_EQ(calls, 0);
  EXPECT_EQ(g.position(), before);
}

TEST(SlidingGrid, SnapshotIsInLogicalOrder) {
  SlidingGrid g = makeGrid();
  g.addLayer("confidence", 0.f);
  const int h = g.layerId("height");
  g.moveTo(10.0 + 7 * 0.33, -5.0 + 11 * 0.33, [](int, int) {});
  for (int r = 0; r < 364; r += 37) {
    for (int c = 0; c < 364; c += 41) g.at(h, r, c) = static_cast<float>(r * 1000 + c);
  }
  const auto snap = g.snapshot("height", "confidence", "missing");
  EXPECT_TRUE(snap.obstacles.empty());
  for (int r = 0; r < 364; r += 37) {
    for (int c = 0; c < 364; c += 41) {
      EXPECT_EQ(snap.height[static_cast<std::size_t>(r) * 364 + c], r * 1000 + c);
    }
  }
  int r, c;
  const Eigen::Vector2d p = g.cellCentre(40, 300);
  ASSERT_TRUE(snap.cellOf(p.x(), p.y(), r, c));
  EXPECT_EQ(r, 40);
  EXPECT_EQ(c, 300);
}
