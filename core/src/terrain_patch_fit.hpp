#pragma once
// TerrainPatchFit: the parts of segmentation.mode = "terragrid" that differ from GroundGrid
// (ALGORITHM 3), kept out of the reference pipeline. GroundSegmenter calls it at four points:
//
// - seedGrid: a new grid starts at the vehicle base plane (not the sensor height), with a prior
//   confidence that the ground near the vehicle is that plane, decaying with distance.
// - accumulate: per cell a least-squares plane through its points, written into the reference's
//   patch planes in place of its statistics: count · residual variance (not the variance of z,
//   which a tilted or wavy but smooth surface fails; a cell steeper than the slope limit gets a
//   variance no patch passes with) and the low point with the slope taken out. The reference's
//   patch step (GroundSegmenter::detectGroundPatches, ALGORITHM 3.2) then sums them as its own.
// - buildCone: the lowest ground reachable from every cell's low point and from confident old
//   terrain, rising at the slope limit, lowered to the ground reached a cell at a time from the
//   confident old terrain and the vehicle (an elevated surface does not lift it; through unseen
//   cells it follows the trend of the ground seen before the gap). A flat patch
//   more than a step above it is an elevated surface — a car roof, a bonnet, a loading platform
//   — and does not become terrain.
// (Tried and dropped, measured: holding the cells within the self-hit radius to the base plane
// on every scan; KITTI run a F1 0.9899 with it, 0.9929 without; wavyslope 0.982 / 0.998.)
// Classification is the reference's (its tolerance from the variance of z: measured, the plane
// residual there made the wavy slope and KITTI worse).
//
// Every step either writes disjoint cells per task or accumulates points in input order, so the
// result is the same for every thread count; all buffers are sized at construction.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "cell_fit_lanes.hpp"
#include "ray_shadows.hpp"
#include "terragrid/config.hpp"
#include "terragrid/pose.hpp"
#include "terragrid/sliding_grid.hpp"
#include "thread_pool.hpp"

namespace terragrid {

// Sums over a cell's points of x, y (from the cell centre) and z (from the sensor height): the
// plane fit's input, accumulated by the reference's statistics pass (GroundSegmenter::rasterize)
// point by point in input order, so every thread count gives the same floats. In this order
// the first factor of each sum is x, y, x, y, ... (the statistics pass's lanes).
struct PlaneMoments {
  float sx, sy, sxx, syy, sxy, syz, sxz;
};

// Where a map point sits in its cell. Offsets from the cell centre come from the point
// coordinates (Appendix A.1: r grows towards −x, c towards −y): with u = (X + L/2 − x) / res,
// r = ⌊u⌋ and x − centre = res · (r + ½ − u); no division by N, no table.
struct PlaneFrame {
  float edge_x = 0.f, edge_y = 0.f;  // grid position + L/2
  float res = 0.f, inv_res = 0.f;
  float origin_z = 0.f;  // the sensor height

  void add(PlaneMoments& m, const Eigen::Vector3f& p) const {
    const float u = (edge_x - p.x()) * inv_res;
    const float v = (edge_y - p.y()) * inv_res;
    const float x = res * (std::floor(u) + 0.5f - u);
    const float y = res * (std::floor(v) + 0.5f - v);
    const float z = p.z() - origin_z;
    m.sx += x, m.sy += y;
    m.sxx += x * x, m.sxy += x * y, m.syy += y * y;
    m.sxz += x * z, m.syz += y * z;
  }
};

// What the fit reads of the reference pipeline's per-scan layers and writes into its patch
// planes (logical row-major, N × N).
struct PatchTables {
  const float* count = nullptr;  // points per touched cell this scan
  const float* mean = nullptr;   // mean of z − sensor z per cell, every `stride` floats
  const float* min_z = nullptr;  // lowest point per cell, every `stride` floats
  std::size_t stride = 1;
  const float* variance = nullptr;  // variance of z per touched cell
  float* weighted_var = nullptr;    // out: count · residual variance of the cell's plane
  float* weighted_low = nullptr;    // out: count · low point
  float* low = nullptr;             // out: low point (float max for an untouched cell)
  // This scan's cells with points, per band of rows (disjoint), and how many in each.
  const std::vector<std::vector<int>>* touched = nullptr;
  const std::vector<std::size_t>* touched_count = nullptr;
  // Per touched cell: 1 if its points spread like an object's side (ConeSweepInput::wall).
  const std::uint8_t* wall = nullptr;
};

class TerrainPatchFit {
 public:
  // `tasks`: at most how many tasks buildCone runs at once (each has its own scratch).
  // `arena`: where the cone's four planes are allocated (nullptr: the heap).
  TerrainPatchFit(const Config& config, int cells, int tasks, PlaneArena* arena = nullptr);

  // A new grid: heights on the base plane, confidence = the vehicle prior.
  void seedGrid(SlidingGrid& grid, int height_layer, int confidence_layer,
                const Pose& base_pose) const;

  // The frame of this grid placement in which the statistics pass adds each point's plane
  // moments (into the cell's PlaneCellStats record, all zero between scans).
  PlaneFrame frame(const SlidingGrid& grid, float origin_z) const;

  // The plane fit of a touched cell (its moments m, its count, mean of z − sensor z, variance of
  // z and minimum from the reference's statistics) into the patch planes: count · residual
  // variance, count · low point and the low point. Clears the moments for the next scan.
  void fitCell(PlaneMoments& m, float count, float mean, float variance, float min_z,
               float origin_z, float& weighted_var, float& weighted_low, float& low) const {
    const float inv = 1.f / count;
    const float mx = m.sx * inv, my = m.sy * inv;
    const float mz = mean;
    const float czz = variance;
    float var = czz, plane_low = -kPlaneless;  // no plane: the minimum decides
    if (count >= 3.f) {
      const float cxx = m.sxx * inv - mx * mx + kRidge;
      const float cyy = m.syy * inv - my * my + kRidge;
      const float cxy = m.sxy * inv - mx * my;
      const float cxz = m.sxz * inv - mx * mz;
      const float cyz = m.syz * inv - my * mz;
      const float det = cxx * cyy - cxy * cxy;
      const float b = (cyy * cxz - cxy * cyz) / det;
      const float g = (cxx * cyz - cxy * cxz) / det;
      // Residual variance of z about the plane (the ridge terms are not data).
      const float fit = b * b * (cxx - kRidge) + 2.f * b * g * cxy + g * g * (cyy - kRidge);
      var = std::max(czz - 2.f * (b * cxz + g * cyz) + fit, 0.f);
      if (b * b + g * g > steep_sq_) var = kSteepVariance;
      // The plane at the cell centre, lowered by the noise.
      plane_low = origin_z + mz - b * mx - g * my - kLowSigmas * std::sqrt(var);
    }
    m = PlaneMoments{};
    // The low point: the cell's minimum, raised to the plane's noise band (so a slope does not
    // drag it down).
    low = std::max(min_z, plane_low);
    weighted_var = count * var;
    weighted_low = count * low;
  }

  // fitCell's constants, for the eight-lane loop over the touched cells (cell_fit_wide.cpp).
  void fitConstants(CellFitLanes& lanes) const {
    lanes.ridge = kRidge;
    lanes.low_sigmas = kLowSigmas;
    lanes.steep_sq = steep_sq_;
    lanes.steep_variance = kSteepVariance;
    lanes.planeless = kPlaneless;
  }

  // The cone over the patch planes' low points and the grid's confident old terrain, bounded by
  // the reach from that terrain and the vehicle's base height base_z (map frame).
  // This scan's shadows for the reach (ray_shadows.hpp), before buildCone: `origin` the sensor;
  // the tables' low points and touched cells after the statistics.
  void castShadows(ThreadPool& pool, int tasks, const Eigen::Vector3d& origin,
                   const SlidingGrid& grid, const PatchTables& tables, double min_distance) {
    shadows_.cast(pool, tasks, origin, grid, tables.low, *tables.touched, *tables.touched_count,
                  min_distance);
  }
  void buildCone(ThreadPool& pool, int tasks, const PatchTables& tables, const SlidingGrid& grid,
                 const float* height, const float* confidence, float base_z);

  // What the patch step adds in this mode (logical row-major): a flat patch's ground level must
  // be at most cone()[i] + maxStep(); under a cell whose z variance exceeds objectVariance() a
  // patch that is not flat moves down to its block's lowest point, else to the cell's own.
  // cone()[i] is this scan's at every cell within two rows and two columns of a cell with points
  // this scan, the cells whose patch holds one (coneColumnSweeps); with
  // segmentation.minimum_patch_points 0, where a patch without a point is tested, at every cell.
  const float* cone() const { return cone_.data(); }
  float maxStep() const { return static_cast<float>(max_step_m_); }
  float objectVariance() const { return object_variance_; }
  // The exception under such a cell: its own low point lies on old ground at least this
  // confident (within outlier_tolerance above it). Its lowest points are then that ground, with a
  // bush or a rock over them; the block's lowest is the terrain's relief (a downhill neighbour, a
  // ditch), which lowered rough ground under its own points.
  float knownGroundConfidence() const { return known_ground_confidence_; }
  // And where (max − mean) · (mean − min) of the cell's z is less than this many times its
  // variance (1 for two thin layers, 3 for points spread evenly): ground under an overhang (a
  // crown, a bush top) and the overhang's points, nothing between.
  float overhangLayers() const { return overhang_layers_; }

  std::size_t memoryBytes() const;

 private:
  // Ridge term of the per-cell plane fit (m²): points of one scan line fix the slope along the
  // line only; across it the fitted slope stays near 0 instead of blowing up.
  static constexpr float kRidge = 1e-4f;
  // The low point of a flat cell is at most this many residual deviations below its plane (the
  // slope no longer drags the minimum down; on level ground the minimum itself is kept).
  static constexpr float kLowSigmas = 2.0f;
  // The residual variance given to a cell whose plane is steeper than the slope limit (m²): far
  // above any τ, so a patch with such a cell among its points is not flat.
  static constexpr float kSteepVariance = 1.0f;
  static constexpr float kPlaneless = std::numeric_limits<float>::max();
  // What the trend of the ground before a gap leaves out (m per cell): the difference of two
  // neighbours' low points on level ground. Without it the steepest of a flat yard's noisy steps
  // is its trend, and a long gap's allowance rises with it (measured: `platform` F1 −0.01).
  static constexpr float kTrendNoise = 0.03f;

  // The prior confidence that the ground at horizontal distance d (m) is the base plane.
  float prior(double d) const;

  int n_;
  double resolution_;
  double max_slope_tan_;
  double max_step_m_;
  float steep_sq_;  // tan² of the slope limit
  double prior_confidence_;
  double prior_radius_m_;
  float object_variance_;  // terrain_object_spread_m²
  float known_ground_confidence_;
  float overhang_layers_;  // terrain_overhang_layers
  double gap_rise_m_;      // the reach's rise through unseen cells above the anchor's trend
  float gap_cells_;        // longer gaps rise at the slope limit
  SegmentationConfig seg_;
  Plane<float> cone_;   // lowest ground reachable within the slope limit
  Plane<float> reach_;  // ground reached from the seeds (see buildCone)
  Plane<float> trend_;  // the reach's trend of the ground before its gap ...
  Plane<float> gap_;    // ... and the unseen cells walked since that ground
  std::vector<std::vector<float>> row_scratch_;  // per task: coneRowSweeps' transposed blocks
  std::size_t row_block_groups_ = 0;             // ... of this many groups of rows
  std::vector<float> column_scratch_;            // coneColumnSweeps' row of the cone's own values
  std::vector<std::uint64_t> active_;  // the sweeps' chunks that are not quiet (coneActiveWords)
  // Per row sweep task and chunk of eight columns: its first row near a low point (coneRowSweeps).
  std::vector<std::int32_t> first_seen_;
  RayShadows shadows_;  // this scan's shadows behind raised surfaces (the reach's shadow rule)
};

}  // namespace terragrid
