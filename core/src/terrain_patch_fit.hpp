#pragma once
// TerrainPatchFit: the parts of segmentation.mode = "terragrid" that differ from GroundGrid
// (ALGORITHM 3), kept out of the reference pipeline. GroundSegmenter calls it at four points:
//
// - seedGrid: a new grid starts at the vehicle base plane (not the sensor height), with a prior
//   confidence that the ground near the vehicle is that plane, decaying with distance.
// - accumulate + detect (instead of ALGORITHM 3.2): per cell a least-squares plane through its
//   points; a patch is flat when the residual variance of those planes (not the variance of z,
//   which a tilted or wavy but smooth surface fails) is below τ and the planes are no steeper
//   than the slope limit. Its ground level is the lowest point of each cell with the slope
//   taken out. A flat patch that stands more than a step above the lowest ground around it
//   (a cone of the slope limit from every cell's low point and from confident old terrain) is
//   an elevated surface — a car roof, a bonnet, a loading platform — and does not become terrain.
// (Tried and dropped, measured: holding the cells within the self-hit radius to the base plane
// on every scan; KITTI run a F1 0.9899 with it, 0.9929 without; wavyslope 0.982 / 0.998.)
// Classification is the reference's (its tolerance from the variance of z: measured, the plane
// residual there made the wavy slope and KITTI worse).
//
// Every step either writes disjoint cells per task or accumulates points in input order, so the
// result is the same for every thread count; all buffers are sized at construction.
#include <cstdint>
#include <vector>

#include "terragrid/config.hpp"
#include "terragrid/pose.hpp"
#include "terragrid/sliding_grid.hpp"
#include "thread_pool.hpp"

namespace terragrid {

// What detect() reads of the reference pipeline's per-scan layers and tables (logical
// row-major, N × N).
struct PatchTables {
  const float* count = nullptr;  // points per touched cell this scan
  const float* mean = nullptr;   // mean of z − sensor z per cell, every `stride` floats
  const float* min_z = nullptr;  // lowest point per cell, every `stride` floats
  std::size_t stride = 1;
  const float* variance = nullptr;          // variance of z per touched cell
  const float* expected = nullptr;          // E(r, c)
  const float* min_patch_points = nullptr;  // skip threshold
  const float* var_threshold_sq = nullptr;  // τ²
  const std::uint8_t* patch5 = nullptr;     // 5 × 5 patch (else 3 × 3)
  float* row_sum3 = nullptr;                // scratch N × N (the reference's row sums, unused
  float* row_sum5 = nullptr;                // by it in this mode)
  // This scan's cells with points, per band of rows (disjoint), and how many in each.
  const std::vector<std::vector<int>>* touched = nullptr;
  const std::vector<std::size_t>* touched_count = nullptr;
};

class TerrainPatchFit {
 public:
  TerrainPatchFit(const Config& config, int cells);

  // A new grid: heights on the base plane, confidence = the vehicle prior.
  void seedGrid(SlidingGrid& grid, int height_layer, int confidence_layer,
                const Pose& base_pose) const;

  // Per-cell plane moments of this scan's statistics points (kind == `statistics_kind`), read
  // in input order, then the plane fit of every touched cell.
  void accumulate(ThreadPool& pool, const PatchTables& tables, const SlidingGrid& grid,
                  float origin_z, const Eigen::Vector3f* points, const std::int32_t* cells,
                  const std::uint8_t* kinds, std::size_t count, std::uint8_t statistics_kind);

  // Ground patch detection (replaces ALGORITHM 3.2) on the grid's height and confidence.
  void detect(ThreadPool& pool, int tasks, const PatchTables& tables, const SlidingGrid& grid,
              float* height, float* confidence);

  std::size_t memoryBytes() const;

 private:
  // The prior confidence that the ground at horizontal distance d (m) is the base plane.
  float prior(double d) const;

  // Sums over a cell's points of x, y (from the cell centre) and z (from the sensor height).
  struct Moments {
    float sx, sy, sxx, sxy, syy, sxz, syz;
  };
  // What a patch sums of a cell: {count, count · residual variance, count · low, low}; a cell
  // whose plane is steeper than the limit carries a residual variance no patch passes with.
  typedef float CellVec __attribute__((vector_size(16)));

  int n_;
  double resolution_;
  double max_slope_tan_;
  double max_step_m_;
  double prior_confidence_;
  double prior_radius_m_;
  double point_count_cell_variance_threshold_;
  float object_variance_;  // terrain_object_spread_m²
  SegmentationConfig seg_;
  std::vector<Moments> moments_;
  std::vector<CellVec> patch_input_;
  std::vector<float> cone_;           // lowest ground reachable within the slope limit
};

}  // namespace terragrid
