#include "spiral_interpolation.hpp"

#include <algorithm>
#include <cstddef>
#include <limits>

namespace terragrid {

namespace {

constexpr float kFloatMin = std::numeric_limits<float>::min();

// One side of a ring: `length` cells from (x0, y0) in direction (DX, DY). Within a side a cell's
// only neighbour updated earlier in the same side is the previous one, so the new height is
// A + B · h_prev, where A and B depend only on cells not touched in this side and on the previous
// cell's (already known) decayed confidence: the serial chain of the in-place pass is one
// multiply-add per cell. The 3 × 3 block is kept as three cross-sections (the two cells beside
// the side's line, summed), so each step loads only the cross-section ahead. Every value is read
// from the grid at the start, so a side run as two calls (a head, then its tail) computes the
// same floats as one call. kAllDecay: every cell of the side decays (ringDecays), else the
// rule is asked per cell.
template <int DX, int DY, bool kAllDecay>
void sideOf(const SpiralGrid& g, int x0, int y0, int length) {
  float* const height = g.height;
  float* const confidence = g.confidence;
  const int* const row_offset = g.row_offset;
  const int* const col_index = g.col_index;
  const int n = g.cells;
  const double decrease = g.decrease;
  const double floor = g.floor;
  const int centre = n / 2 - 1;
  // The segmenter's former table, (float(r) − centre)² + (float(c) − centre)²: exact integers.
  auto decays = [&](int x, int y) {
    if constexpr (kAllDecay) {
      return true;
    } else {
      const double dr = x - centre, dc = y - centre;
      return (dr * dr + dc * dc) * g.resolution * g.resolution > g.min_distance_sq;
    }
  };
  // Cell (x, y) → storage; `beside` cells are ±1 across the direction of travel.
  auto at = [&](int x, int y) { return static_cast<std::size_t>(row_offset[x] + col_index[y]); };
  struct Section {
    float c, w;  // confidence sum and confidence-weighted height sum of the two side cells
  };
  auto section = [&](int x, int y) {
    const std::size_t a = DX == 0 ? at(x - 1, y) : at(x, y - 1);
    const std::size_t b = DX == 0 ? at(x + 1, y) : at(x, y + 1);
    return Section{confidence[a] + confidence[b],
                   confidence[a] * height[a] + confidence[b] * height[b]};
  };
  Section behind = section(x0 - DX, y0 - DY), here = section(x0, y0);
  const std::size_t p0 = at(x0 - DX, y0 - DY);
  float h_prev = height[p0], c_prev = confidence[p0];
  std::size_t o = at(x0, y0);
  float h_own = height[o], c_own = confidence[o];
  for (int j = 0; j < length; ++j) {
    const int x = x0 + j * DX, y = y0 + j * DY;
    const Section ahead = section(x + DX, y + DY);
    const std::size_t next = at(x + DX, y + DY);
    const float c_next = confidence[next], h_next = height[next];
    const float rest_c = behind.c + here.c + ahead.c + c_own + c_next;
    const float rest_w = behind.w + here.w + ahead.w + c_own * h_own + c_next * h_next;
    const float scale = (1.0f - c_own) / (rest_c + c_prev + kFloatMin);
    const float h_new = scale * rest_w + c_own * h_own + scale * c_prev * h_prev;
    const float c_new =
        decays(x, y) ? static_cast<float>(std::max(c_own - c_own / decrease, floor)) : c_own;
    height[o] = h_new;
    confidence[o] = c_new;
    behind = here;
    here = ahead;
    h_prev = h_new;
    c_prev = c_new;
    h_own = h_next;
    c_own = c_next;
    o = next;
  }
}

// Whether every cell of ring k decays: its nearest cells are the sides' middles, (k, 0) from the
// centre, and the rule's ((d² · res) · res) rounds monotonically in d², so the rest decay too.
bool ringDecays(const SpiralGrid& g, int k) {
  const double d2 = static_cast<double>(k) * k;
  return d2 * g.resolution * g.resolution > g.min_distance_sq;
}

// One side of ring k (see sideOf).
template <int DX, int DY>
void side(const SpiralGrid& g, int k, int x0, int y0, int length) {
  if (ringDecays(g, k)) {
    sideOf<DX, DY, true>(g, x0, y0, length);
  } else {
    sideOf<DX, DY, false>(g, x0, y0, length);
  }
}

// Ring k around the centre (a = centre − k, b = centre + k, side length b − a), in the serial
// order: sides 1, 2, 3, 4. Corners (a, a) and (b, b) are updated twice, as the reference does.
void ring(const SpiralGrid& g, int centre, int k) {
  const int a = centre - k, b = centre + k, len = b - a;
  side<0, 1>(g, k, a, a, len);       // side 1: (a, a … b−1)
  side<1, 0>(g, k, a, a, len);       // side 2: (a … b−1, a)
  side<0, -1>(g, k, b, b, len + 1);  // side 3: (b, b … a)
  side<-1, 0>(g, k, b, b, len + 1);  // side 4: (b … a, b)
}

}  // namespace

void interpolateRing(const SpiralGrid& grid, int k) { ring(grid, grid.cells / 2 - 1, k); }

void interpolateSpiral(const SpiralGrid& grid) {
  const int centre = grid.cells / 2 - 1;
  for (int k = 1; k <= centre - 1; ++k) ring(grid, centre, k);
}

}  // namespace terragrid
