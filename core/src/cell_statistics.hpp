#pragma once
// Cell statistics (ALGORITHM 3.1 step 4): per cell the point count, Welford's running mean and
// m2 of z − sensor z, and the low point; in the terragrid mode also the cell's plane moments
// (TerrainPatchFit). Accumulated point by point in input order, so every thread count gives the
// same floats. The loop is compiled also for AVX2 (target_clones, chosen at load time; the
// plane frame's floor is then one instruction) and without FMA contraction, so every CPU gives
// the same bits.
#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <limits>

#include "terrain_patch_fit.hpp"

namespace terragrid {

// A cell's running statistics, together so a point touches one line.
struct CellStats {
  float count, mean, m2, min_z;
};
inline constexpr CellStats kNoStats = {0.f, 0.f, 0.f, std::numeric_limits<float>::max()};

// The terragrid mode's record: a cell's statistics and its plane moments side by side, so a point
// touches one line or two (a 16-byte and a 28-byte record in two arrays were two or three).
struct alignas(16) PlaneCellStats {
  CellStats stats;
  PlaneMoments moments;  // all zero between scans (TerrainPatchFit::fitCell clears them)
  float max_z;           // the highest point (map z; set by the cell's first point of each scan)
};
static_assert(sizeof(PlaneCellStats) == 48, "three records per three lines of 64 bytes");
inline constexpr PlaneCellStats kNoPlaneStats = {kNoStats, {}, 0.f};

// The accumulator over a run of points: the cells in [cell_lo, cell_hi) are its own (a band of
// rows on more threads). The open cell stays in registers while consecutive points fall into
// it (a ring sweeps through a near cell point after point); the floats are those of updating
// memory point by point. Cells seen for the first time are appended to `touched`.
struct CellStatistics {
  CellStats* stats = nullptr;             // the groundgrid mode's records, or
  PlaneCellStats* plane_stats = nullptr;  // the terragrid mode's: the plane moments too
  int* touched = nullptr;
  float origin_z = 0.f;
  int cell_lo = 0, cell_hi = 0;
  PlaneFrame frame = {};
  int current = -1;  // the open cell, or −1
  CellStats open = kNoStats;
  PlaneMoments open_moments = {};
  float open_max = 0.f;
};

// Adds the kStatistics points of [lo, hi) whose cell is the accumulator's.
void addCellStatistics(CellStatistics& acc, const std::uint8_t* kinds, const std::int32_t* cells,
                       const Eigen::Vector3f* points, std::size_t lo, std::size_t hi);

// Writes the open cell back; returns the end of the touched cells.
int* finishCellStatistics(CellStatistics& acc);

}  // namespace terragrid
