#pragma once
// ALGORITHM 3.3 (Appendix A.4): the in-place interpolation in rings around the grid's centre
// cell, inside out. Each ring reads the updated ring inside it and the old values of the ring
// outside, so the pass is serial by definition. On more threads the segmenter runs the rings
// alongside its patch step (patch_frontier.hpp), ring by ring with interpolateRing, so the
// serial order's float operations are performed on every cell for every thread count.
#include <cstdint>

namespace terragrid {

struct SpiralGrid {
  float* height = nullptr;
  float* confidence = nullptr;
  const int* row_offset = nullptr;  // SlidingGrid's ring-buffer layout: storage of (r, c) is
  const int* col_index = nullptr;   // row_offset[r] + col_index[c]
  int cells = 0;                    // N: the grid is N × N
  // A cell's confidence decays where ((dr² + dc²) · resolution) · resolution > min_distance_sq,
  // (dr, dc) its offset from the centre cell (ALGORITHM 3.3: beyond sensor.min_distance_m). The
  // rule, not a per-cell table: a ring decays everywhere once its nearest cells do (132 KB less
  // state, and the column sides no longer read a table a cache line per cell).
  double resolution = 1.0;
  double min_distance_sq = -1.0;  // −1: every cell decays
  double decrease = 1.0;          // occupied_cells_decrease_factor
  double floor = 0.0;             // confidence_floor
};

// The rings 1 … N/2 − 2 around (N/2 − 1, N/2 − 1) in order (the centre cell itself is the
// caller's).
void interpolateSpiral(const SpiralGrid& grid);

// Ring k (1 … N/2 − 2) alone, for a caller that runs the rings in order itself (the segmenter,
// alongside its patch step). It reads rings k − 1 … k + 1 and writes ring k.
void interpolateRing(const SpiralGrid& grid, int k);

}  // namespace terragrid
