#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include "spiral_interpolation.hpp"  // core/src: internal to terragrid_core

using terragrid::SpiralGrid;

namespace {

// A grid of random heights and confidences (some cells with none, as in a real window) in a
// ring-buffer layout shifted by (shift_r, shift_c), as SlidingGrid stores a moved window.
struct RandomGrid {
  RandomGrid(int n, unsigned seed, int shift_r, int shift_c) : n(n) {
    std::mt19937 random(seed);
    std::uniform_real_distribution<float> h(-2.f, 3.f), c(0.f, 1.f);
    const std::size_t total = static_cast<std::size_t>(n) * n;
    height.resize(total);
    confidence.resize(total);
    for (std::size_t i = 0; i < total; ++i) {
      height[i] = h(random);
      confidence[i] = random() % 4 == 0 ? 0.f : c(random);
    }
    for (int i = 0; i < n; ++i) {
      row_offset.push_back(((i + shift_r) % n) * n);
      col_index.push_back((i + shift_c) % n);
    }
  }
  SpiralGrid spiral() {
    SpiralGrid g;
    g.height = height.data();
    g.confidence = confidence.data();
    g.row_offset = row_offset.data();
    g.col_index = col_index.data();
    g.cells = n;
    // Rings 1 … 6 hold cells that do not decay (radius 6.2 cells), the rest decay everywhere.
    g.resolution = 0.5;
    g.min_distance_sq = 3.1 * 3.1;
    g.decrease = 5.0;
    g.floor = 0.1;
    return g;
  }
  bool sameBits(const RandomGrid& o) const {
    return std::memcmp(height.data(), o.height.data(), height.size() * sizeof(float)) == 0 &&
           std::memcmp(confidence.data(), o.confidence.data(), confidence.size() * sizeof(float)) ==
               0;
  }
  int n;
  std::vector<float> height, confidence;
  std::vector<int> row_offset, col_index;
};

// The serial in-place pass by its definition: sides 1, 2, 3, 4 of each ring, every cell reading
// its 3 × 3 block from the grid as the step finds it (nothing carried from the cell before), in the
// float order of spiral_interpolation.cpp.
template <int DX, int DY>
void serialSide(const SpiralGrid& g, int x0, int y0, int length) {
  const int centre = g.cells / 2 - 1;
  auto at = [&](int x, int y) {
    return static_cast<std::size_t>(g.row_offset[x] + g.col_index[y]);
  };
  auto sectionC = [&](int x, int y) {
    const std::size_t a = DX == 0 ? at(x - 1, y) : at(x, y - 1);
    const std::size_t b = DX == 0 ? at(x + 1, y) : at(x, y + 1);
    return g.confidence[a] + g.confidence[b];
  };
  auto sectionW = [&](int x, int y) {
    const std::size_t a = DX == 0 ? at(x - 1, y) : at(x, y - 1);
    const std::size_t b = DX == 0 ? at(x + 1, y) : at(x, y + 1);
    return g.confidence[a] * g.height[a] + g.confidence[b] * g.height[b];
  };
  for (int j = 0; j < length; ++j) {
    const int x = x0 + j * DX, y = y0 + j * DY;
    const std::size_t prev = at(x - DX, y - DY), own = at(x, y), next = at(x + DX, y + DY);
    const float c_own = g.confidence[own], h_own = g.height[own];
    const float c_next = g.confidence[next], h_next = g.height[next];
    const float c_prev = g.confidence[prev], h_prev = g.height[prev];
    const float rest_c =
        sectionC(x - DX, y - DY) + sectionC(x, y) + sectionC(x + DX, y + DY) + c_own + c_next;
    const float rest_w = sectionW(x - DX, y - DY) + sectionW(x, y) + sectionW(x + DX, y + DY) +
                         c_own * h_own + c_next * h_next;
    const float scale = (1.0f - c_own) / (rest_c + c_prev + std::numeric_limits<float>::min());
    g.height[own] = scale * rest_w + c_own * h_own + scale * c_prev * h_prev;
    const double dr = x - centre, dc = y - centre;
    const bool decays = (dr * dr + dc * dc) * g.resolution * g.resolution > g.min_distance_sq;
    if (decays)
      g.confidence[own] = static_cast<float>(std::max(c_own - c_own / g.decrease, g.floor));
  }
}

void serialSpiral(const SpiralGrid& g) {
  const int centre = g.cells / 2 - 1;
  for (int k = 1; k <= centre - 1; ++k) {
    const int a = centre - k, b = centre + k, len = b - a;
    serialSide<0, 1>(g, a, a, len);
    serialSide<1, 0>(g, a, a, len);
    serialSide<0, -1>(g, b, b, len + 1);
    serialSide<-1, 0>(g, b, b, len + 1);
  }
}

}  // namespace

// The spiral (its cross-sections carried from cell to cell, a ring's decay asked once) gives the
// bits of the in-place pass by its definition, on grids of 12 to 700 cells a side, with rings
// inside the no-decay radius and with every cell decaying, in a shifted ring-buffer layout. A
// faster spiral must too (the twelfth session's two passes, terms on lanes and sides side by
// side, docs/benchmarks.md, did): a cell read before another side wrote it (or after), or one
// sum in another order, changes the heights around it and the comparison fails.
TEST(SpiralInterpolation, SameBitsAsTheSerialPass) {
  for (int n : {12, 41, 300, 364, 700}) {
    for (double min_distance_sq : {3.1 * 3.1, -1.0}) {
      RandomGrid fast(n, 17u + static_cast<unsigned>(n), 5, n / 3);
      RandomGrid slow = fast;
      const RandomGrid input = fast;
      SpiralGrid f = fast.spiral(), s = slow.spiral();
      f.min_distance_sq = s.min_distance_sq = min_distance_sq;
      terragrid::interpolateSpiral(f);
      serialSpiral(s);
      ASSERT_FALSE(slow.sameBits(input)) << "the pass changed nothing: no test";
      EXPECT_TRUE(fast.sameBits(slow)) << "n " << n << " min_distance_sq " << min_distance_sq;
    }
  }
}

// Which cells' confidence decays is the rule the segmenter's per-cell table held (its centre
// cell N/2 − 1, its float offsets, its double products): with every confidence 1 a pass leaves
// 1 − 1/5 where the table said "decays" (twice at the corners (a, a) and (b, b), which a ring
// updates twice) and 1 elsewhere, on the default 0.33 m grid and sqrt(12) m. A ring's "every
// cell decays" that took in one cell too many fails here.
TEST(SpiralInterpolation, DecayFollowsTheSegmentersTable) {
  for (int n : {364, 41}) {
    RandomGrid grid(n, 5u, 3, 7);
    std::fill(grid.confidence.begin(), grid.confidence.end(), 1.f);
    SpiralGrid g = grid.spiral();
    g.resolution = static_cast<double>(0.33f);
    g.min_distance_sq = 3.4641016151377544 * 3.4641016151377544;
    terragrid::interpolateSpiral(g);
    const int centre = n / 2 - 1;
    int kept = 0, decayed = 0;
    for (int r = 0; r < n; ++r) {
      for (int c = 0; c < n; ++c) {
        const int ring = std::max(std::abs(r - centre), std::abs(c - centre));
        if (ring < 1 || ring > centre - 1) continue;
        const double dr = static_cast<float>(r) - centre;
        const double dc = static_cast<float>(c) - centre;
        const bool decays = (dr * dr + dc * dc) * g.resolution * g.resolution > g.min_distance_sq;
        float want = 1.f;
        for (int times = r == c ? 2 : 1; decays && times > 0; --times)
          want = static_cast<float>(std::max(want - want / 5.0, 0.1));
        ASSERT_EQ(grid.confidence[static_cast<std::size_t>(grid.row_offset[r] + grid.col_index[c])],
                  want)
            << "n " << n << " cell " << r << ", " << c;
        ++(decays ? decayed : kept);
      }
    }
    EXPECT_GT(kept, 300);  // the disc of radius 10.5 cells, but its centre
    EXPECT_GT(decayed, 1000);
  }
}

// The segmenter's pipeline runs the rings one call at a time: the same bits as the whole pass.
TEST(SpiralInterpolation, RingByRingIsTheWholePass) {
  for (int n : {364, 41, 12}) {
    RandomGrid whole(n, 9u + static_cast<unsigned>(n), 4, n / 2);
    RandomGrid rings = whole;
    const RandomGrid input = whole;
    terragrid::interpolateSpiral(whole.spiral());
    ASSERT_FALSE(whole.sameBits(input)) << "the pass changed nothing: no test";
    for (int k = 1; k <= n / 2 - 2; ++k) terragrid::interpolateRing(rings.spiral(), k);
    EXPECT_TRUE(rings.sameBits(whole)) << "n " << n;
  }
}
