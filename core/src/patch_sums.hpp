#pragma once
// Patch block sums (ALGORITHM 3.2 steps 3 and 4): for the cells of one grid row, the sums of
// count·variance and count·minimum and the minimum of the minima over each cell's S × S block.
// Eight cells at a time on vector lanes (compiled also for AVX2, chosen at load time): each
// lane adds its block's cells one by one in row-major order from 0, exactly as a per-cell loop
// does, so the floats do not depend on the lanes.
#include <cstddef>

namespace terragrid {

// Per-cell planes of this scan's statistics, logical row-major (r·N + c), N × N each.
struct PatchPlanes {
  const float* weighted_var = nullptr;  // count · variance (0 for an empty cell)
  const float* weighted_min = nullptr;  // count · minimum z (0 for an empty cell)
  const float* min_z = nullptr;         // minimum z (float max for an empty cell)
  int cells = 0;                        // N
};

// Block sums of the (2·half + 1)² blocks around (r, c) for c in [c_lo, c_hi), written to
// out_var[c], out_min[c], out_low[c]. The blocks must lie inside the grid.
void patchBlockSums(const PatchPlanes& planes, int half, int r, int c_lo, int c_hi, float* out_var,
                    float* out_min, float* out_low);

}  // namespace terragrid
