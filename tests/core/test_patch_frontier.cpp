#include <gtest/gtest.h>

#include <algorithm>
#include <random>
#include <vector>

#include "patch_frontier.hpp"  // core/src: internal to terragrid_core

using terragrid::PatchFrontier;

namespace {

struct Geometry {
  int first, last, centre;
};
// The segmenter's rows [2, N − 3] and centre N / 2 − 1 for the default grid and small ones.
const Geometry kGrids[] = {{2, 361, 181}, {2, 38, 19}, {2, 9, 5}, {2, 10, 5}, {2, 40, 30}};

}  // namespace

// Every patched row is in exactly one unit, and the units come outward from the centre.
TEST(PatchFrontier, TheUnitsHoldEveryRowOnce) {
  for (const Geometry& g : kGrids) {
    PatchFrontier f;
    f.configure(g.first, g.last, g.centre);
    f.start();
    std::vector<int> seen(static_cast<std::size_t>(g.last + 1), 0);
    int unit = 0, lo = 0, hi = 0, units = 0;
    int last_distance[2] = {-1, -1};  // above, below
    while (f.claim(unit, lo, hi)) {
      EXPECT_EQ(unit, units++);
      for (int r = lo; r < hi; ++r) ++seen[static_cast<std::size_t>(r)];
      if (lo < hi) {  // each side's units move away from the centre
        const int distance = unit % 2 == 0 ? g.centre - (hi - 1) : lo - g.centre - 1;
        EXPECT_GT(distance, last_distance[unit % 2]);
        last_distance[unit % 2] = distance;
      }
    }
    for (int r = 0; r <= g.last; ++r)
      EXPECT_EQ(seen[static_cast<std::size_t>(r)], r >= g.first ? 1 : 0) << "row " << r;
    EXPECT_FALSE(f.claim(unit, lo, hi));  // stays exhausted
  }
}

// Ring k is ready exactly when every patched row it reads (centre − k − 1 … centre + k + 1) is
// in a finished unit, whatever order the units finish in (threads finish them out of order).
// A frontier that asked one row too few (ring k reading the unpatched row centre ± (k + 1))
// fails here.
TEST(PatchFrontier, ARingIsReadyWhenItsRowsArePatched) {
  std::mt19937 random(15);
  for (const Geometry& g : kGrids) {
    for (int order = 0; order < 20; ++order) {
      PatchFrontier f;
      f.configure(g.first, g.last, g.centre);
      f.start();
      std::vector<std::pair<int, int>> rows;  // per unit
      int unit = 0, lo = 0, hi = 0;
      while (f.claim(unit, lo, hi)) rows.emplace_back(lo, hi);
      std::vector<int> finish_order(rows.size());
      for (std::size_t u = 0; u < rows.size(); ++u) finish_order[u] = static_cast<int>(u);
      std::shuffle(finish_order.begin(), finish_order.end(), random);
      std::vector<bool> patched(static_cast<std::size_t>(g.last + 1), false);
      const int rings = g.centre - 1;
      for (int u : finish_order) {
        f.finish(u);
        for (int r = rows[static_cast<std::size_t>(u)].first;
             r < rows[static_cast<std::size_t>(u)].second; ++r)
          patched[static_cast<std::size_t>(r)] = true;
        for (int k = 1; k <= rings; ++k) {
          bool want = true;
          for (int r = std::max(g.centre - k - 1, g.first); r <= std::min(g.centre + k + 1, g.last);
               ++r)
            want = want && patched[static_cast<std::size_t>(r)];
          // ringReady keeps a done prefix: once true it stays true, as the rows stay patched.
          ASSERT_EQ(f.ringReady(k), want) << "ring " << k << " centre " << g.centre;
        }
      }
    }
  }
}
