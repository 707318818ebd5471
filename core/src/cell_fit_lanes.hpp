#pragma once
// The terragrid mode's per-touched-cell step of the statistics pass on eight lanes
// (cell_fit_wide.cpp, compiled for AVX-512: this header includes nothing that file should compile
// for it, so no Eigen and no record types; the records are plain floats).
#include <cstddef>
#include <cstdint>

namespace terragrid {

// What GroundSegmenter::rasterize's touched loop reads and writes for a terragrid cell, and
// TerrainPatchFit::fitCell's constants.
struct CellFitLanes {
  // The cells' PlaneCellStats records as floats, 12 a record: count, mean, m2, min_z, the seven
  // plane moments (sx, sy, sxx, syy, sxy, syz, sxz), max_z. The moments are cleared.
  float* records;
  const int* touched;  // the cells to fit
  float origin_z, overhang_layers, object_variance;
  float float_min;                                               // the variance's guard (FLT_MIN)
  float ridge, low_sigmas, steep_sq, steep_variance, planeless;  // TerrainPatchFit's
  // Out, per cell: count, variance, wall flag, count · residual variance, count · low, low.
  float *count, *variance;
  std::uint8_t* wall;
  float *patch_var, *patch_min, *patch_low;
};

// The cells touched[lo, e) with the IEEE operations of the scalar loop (the variance, the wall
// flag, TerrainPatchFit::fitCell), eight at a time; e is lo plus the largest multiple of eight
// cells in [lo, hi). Returns e, or lo (nothing done) where cell_fit_wide.cpp was built without
// AVX-512. Call only on a CPU with AVX-512 F, BW, DQ and VL (cpuHasWideLanes).
std::size_t wideFitCells(const CellFitLanes& in, std::size_t lo, std::size_t hi);

}  // namespace terragrid
