#pragma once
// The cone's and the reach's min-plus sweeps (TerrainPatchFit::buildCone): rows both ways, then
// columns both ways, over the N × N grid, the cone and the reach side by side. On vector lanes
// (compiled also for AVX2, chosen at load time): a row sweep runs eight rows at once on the lanes
// of one vector, read into a transposed block (column-major, eight floats per column) so each
// step along the row is one vector operation; a column sweep runs along the row's contiguous
// cells. Every lane does the per-cell float operations of the scalar rule in the same order
// (min and add only, no contraction), so the result is bit for bit that of one cell at a time,
// for every thread count.
#include <cstddef>
#include <cstdint>

namespace terragrid {

struct ConeSweepInput {
  int n = 0;                      // N
  const float* low = nullptr;     // per cell (logical row-major): the low point, float max if none
  const float* height = nullptr;  // the grid's height layer (ring buffer)
  const float* confidence = nullptr;  // the grid's confidence layer (ring buffer)
  const int* row_offset = nullptr;    // ring buffer offset of logical row r
  int col0 = 0;                       // ring buffer column of logical column 0
  float rise = 0.f;                   // the slope limit's rise over one cell
  float accept = 0.f;     // rise + the step limit: how far above the reach a low point is walked to
  float confident = 0.f;  // old terrain above this confidence seeds both
  float base_z = 0.f;     // the vehicle's base height: seeds the reach under the vehicle
  // The reach through unseen cells (TerrainPatchFit::buildCone): at most gap_rise above the
  // trend of the ground before the gap, in gaps up to gap_cells; the trend leaves out
  // trend_noise per cell.
  float gap_rise = 0.f;
  float gap_cells = 0.f;
  float trend_noise = 0.f;
  // 1 where a cell is a wall (its points spread like an object's side: variance above the step 8
  // spread test's terrain_object_spread_m², not two layers by terrain_overhang_layers' test), else
  // 0. A wall walked into as ground starts no trend: a gap after it rises at most gap_rise,
  // however long (a dock top is entered over a wall, a slope is not). One byte per cell, not a
  // float: the segmenter's state stays within issue 15's 20 MB.
  const std::uint8_t* wall =
      nullptr;  // per cell (logical row-major); read only where low is finite
  // Per cell (logical row-major; RayShadows::cells): the lowest ray over the cell (high byte) and
  // the ground it ends on (low byte), heights shadow_base + code · shadow_step. Read where low
  // is float max: the reach into such a cell takes no long-gap rise (the gap keeps following its
  // trend until the path stands on ground again) if the ray stands more than shadow_over above
  // the path's anchor and its ground is at most gap_rise above it (ray_shadows.hpp).
  const std::uint16_t* shadow = nullptr;
  float shadow_base = 0.f;
  float shadow_step = 1.f;
  float shadow_over = 0.f;
};

// Rows on the lanes of one vector, and groups of them in a transposed block: a row sweep's step
// along the block depends on its last (through the reach's division), so the groups' chains run
// side by side: four groups (two chains on sixteen lanes), or six on one task (three chains: its
// row sweeps 0.24 -> 0.21 ms a KITTI scan, docs/benchmarks.md, eighteenth session; its scratch,
// 140 KB, is less than two tasks' of four groups each, so the state stays within 20 MB).
inline constexpr std::size_t kConeLaneRows = 8;
inline constexpr std::size_t kConeBlockGroups = 4;
inline constexpr std::size_t kConeMaxBlockGroups = 6;
// Floats of scratch a call of coneRowSweeps needs with blocks of `block_groups` groups (1 …
// kConeMaxBlockGroups): two transposed blocks, the reach's and the wall flags' with the shadows'
// codes (one 32-bit integer per cell; the other four live in the rows of cone, reach, trend and
// gap that the block is about to write).
inline std::size_t coneRowScratch(int n, std::size_t block_groups) {
  return 2 * kConeLaneRows * block_groups * static_cast<std::size_t>(n);
}
// Floats each of cone, reach, trend and gap holds: N rows rounded up to the eight lanes (the last
// rows' block, with lanes without a row, runs into the rounding).
inline std::size_t coneArrayFloats(int n) {
  const std::size_t rows = (static_cast<std::size_t>(n) + kConeLaneRows - 1) / kConeLaneRows;
  return rows * kConeLaneRows * static_cast<std::size_t>(n);
}

// The reach's quiet chunks: eight cells of a row (columns [8j, 8j + 8)) without a low point,
// without a shadow code other than kConeNoShadow (RayShadows::kNoShadow) and without a seed
// (confident old terrain, the cell under the vehicle). Into such cells the reach's rule needs
// neither the low point, the wall, the shadow nor the trends' divisions (no cell of them is ground
// or stands), and the sweeps take the shorter form with the same floats. Per row, coneActiveWords
// words of bits, bit j set where chunk j is not quiet; n ≤ 8192 (the configuration's bound) fits
// kConeMaxActiveWords, a larger grid sweeps every chunk in full.
inline constexpr std::size_t kConeChunkCells = 8;
inline constexpr std::size_t kConeMaxActiveWords = 16;
inline constexpr std::uint16_t kConeNoShadow = 0x00ff;
inline std::size_t coneChunks(int n) {
  return (static_cast<std::size_t>(n) + kConeChunkCells - 1) / kConeChunkCells;
}
inline std::size_t coneActiveWords(int n) { return (coneChunks(n) + 63) / 64; }

// Rows [r_lo, r_hi): the seeds (the cone from the low point and confident old terrain, the reach
// from that terrain and the cell under the vehicle) swept along each row both ways; written to
// cone and reach (logical row-major), with the reach's trend and gap length per cell.
// r_lo is a multiple of kConeLaneRows, and so is r_hi unless it is N; cone, reach, trend and gap
// hold coneArrayFloats(n) floats, `scratch` coneRowScratch(n, block_groups): blocks of
// `block_groups` groups of kConeLaneRows rows (the floats do not depend on it). The rows' active
// bits are written to `active` (N · coneActiveWords(n) words; rows r_lo … at
// r · coneActiveWords(n)) for the column sweeps, and `first_seen` (coneChunks(n) integers) gets
// per chunk the first row of [r_lo, r_hi) with a low point within two columns of the chunk's
// cells, [8j − 2, 8j + 10), or N where none has one (N > 8192: r_lo). Rows outside [r_lo, r_hi)
// are not touched.
void coneRowSweeps(const ConeSweepInput& in, std::size_t r_lo, std::size_t r_hi, float* cone,
                   float* reach, float* trend, float* gap, float* scratch, std::uint64_t* active,
                   std::int32_t* first_seen, std::size_t block_groups);

// Columns [c_lo, c_hi) of the row-swept cone and reach: both swept along the columns both ways,
// then the cone is the lower of the two. `pure` holds N floats (columns [c_lo, c_hi) are this
// call's): the cone's own value of the row below during the backward sweep. `active`: every row's
// bits, as coneRowSweeps wrote them; `first_seen`: `parts` arrays of coneChunks(n) integers one
// after the other, the first rows coneRowSweeps wrote for rows split into `parts` calls. c_lo is a
// multiple of kConeChunkCells.
// The cone (and the reach) are final at every cell within two rows and two columns of a cell with
// a low point: the cells the patch step reads (its 3 × 3 and 5 × 5 blocks must hold a point,
// GroundSegmenter::detectGroundPatches). Elsewhere they hold what the sweeps left there: columns
// of eight cells with no low point within two columns are not swept down, and no column is swept
// back up above two rows before its first such cell (what those cells would take is read by
// nothing after them). With `first_seen` nullptr every cell is final.
void coneColumnSweeps(const ConeSweepInput& in, std::size_t c_lo, std::size_t c_hi, float* cone,
                      float* reach, float* trend, float* gap, float* pure,
                      const std::uint64_t* active, const std::int32_t* first_seen,
                      std::size_t parts);

}  // namespace terragrid
