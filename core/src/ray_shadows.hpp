#pragma once
// Where an unseen cell lies in a shadow cast by something standing above the reach's path, from
// the scan's own rays (TerrainPatchFit::buildCone, cone_sweeps.cpp's reach through unseen cells).
//
// Per azimuth and range bin the least ray slope t = (z_L − z_S) / d_L among this scan's seen
// cells (S the sensor, L the cell's low point at its centre, d_L the centre's horizontal distance)
// and the height of the low point that has it, as a suffix minimum from far to near: over a cell
// at distance d the lowest ray of its azimuth that passed over it (to a cell beyond it), at height
// z_S + d · t, and the ground it ends on. (The cells' low points, about 10 k a KITTI scan, stand
// for the scan's ~120 k points: a cell's lowest point is its least slope within the cell's extent,
// and the pass over every point was most of the rule's cost: docs/benchmarks.md, ninth session.)
// A cell without points is a shadow where that ray is grazing (t > −slope) and ends more
// than `depth` below the ray over the cell: the ray passed over the cell without touching it and
// came down only behind it. The reach takes no long-gap rise through such a cell when the ray
// stands more than terrain_shadow_over_m above the path's anchor and ends on ground no higher
// than the anchor + terrain_gap_rise_m (cone_sweeps.cpp): a dock top's far edge casts such a
// shadow (its ray 1.3 m above the ground the path walked), a crest's is cast by the ground the
// path walked over (its ray just above the anchor), and uphill ground behind a gap is higher
// than the anchor + gap_rise. (Measured on the 40-scan drives, docs/simulator.md "Session 8,
// second part".)
//
// Per bin a float slope and a byte for the far ground; per cell two bytes, the ray's height over it
// and its far ground relative to the sensor height in steps of kStep (the state stays within issue
// 15's 20 MB); the table and the cells are allocated once (the same bytes for every thread count);
// on two threads the table in the east and the west halves of the azimuths, one task each; the
// cells' codes in bands of rows on the pool's threads.
#include <cstddef>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "ray_shadow_row.hpp"
#include "terragrid/config.hpp"

namespace terragrid {

class SlidingGrid;
class ThreadPool;

// A cast's range bins, for its blocks on vector lanes (ray_shadows.cpp).
struct RayShadowsFrame {
  float last;       // the last range bin
  float range_bin;  // m per range bin
};

class RayShadows {
 public:
  // Height steps of the per-cell codes (m) and the codes' range below the sensor: codes
  // 0 … 255 are the heights z_S − kBelow + code · kStep, z_S − 6 m … z_S + 4.2 m (a grazing ray
  // over the grid, t > −0.06 within 85 m, is at most 5.1 m below the sensor).
  static constexpr float kStep = 0.04f;
  static constexpr float kBelow = 6.0f;
  // A cell that is no shadow: its ray at the lowest code, its far ground at the highest. No
  // anchor a passes both tests (a < ray − over and far ground ≤ a + gap_rise need
  // 255 · kStep = 10.2 m < gap_rise − over, and gap_rise ≤ 5, over ≥ 0).
  static constexpr std::uint16_t kNoShadow = 0x00ff;  // ray code 0 (high byte), far ground 255

  // The table's bins: 256 azimuths (by the pseudo-angle |dy| / (|dx| + |dy|) per quadrant, no
  // atan2) × 1 m of range (kRangeBin). Measured against 1024 × 0.33 m, 512 × 0.66 m and
  // 360 / 720 × 1 m: the same targets met (docs/simulator.md, session 8).
  static constexpr int kAzimuths = 256;
  static_assert(kAzimuths % 32 == 0, "the look-up's candidates: 32 groups of azimuths");
  // The azimuth bin of (dx, dy) (dx, dy not both 0).
  static int azimuthOf(float dx, float dy);

  RayShadows(int cells, double grid_length, const SegmentationConfig& seg);

  // Whether the rule is on (segmentation.terrain_shadow_over_m > 0); off, every cell stays
  // kNoShadow and cast() does nothing.
  bool enabled() const { return over_m_ > 0.f; }
  // This scan's shadows: `origin` the sensor, `low` the cells' low points (logical row-major,
  // float max for a cell without points), `touched[p][0 … touched_count[p])` the cells with points
  // (logical indices, in any order). Cells nearer than `min_distance` (horizontally, from their
  // centres) are left out of the table. With two tasks and two parts (the segmenter's bands of
  // rows above and below the grid's middle: their cells lie in the east and the west azimuths)
  // each task writes the bins of one half from its part's cells, the few of the other half's bins
  // after (a deferred list of N per part, the part again if more), then that half's suffix minimum
  // and candidates; otherwise the table is built on the calling thread. The cells' codes in `tasks`
  // bands of rows on `pool`. The same bytes for every count (a bin's entry is the least of its
  // cells' (slope, code) in any order).
  void cast(ThreadPool& pool, int tasks, const Eigen::Vector3d& origin, const SlidingGrid& grid,
            const float* low, const std::vector<std::vector<int>>& touched,
            const std::vector<std::size_t>& touched_count, double min_distance);

  // Per cell (logical row-major): the ray's code in the high byte, the far ground's in the low.
  const std::uint16_t* cells() const { return cells_.data(); }
  // The height of code 0 (z_S − kBelow) of the last cast.
  float base() const { return base_; }
  float overM() const { return over_m_; }
  std::size_t memoryBytes() const;

 private:
  static constexpr float kRangeBin = 1.f;  // m per range bin (see kAzimuths)

  int n_;
  int bins_;         // range bins: the last is the look-up of the grid's farthest cell
  float ray_slope_;  // terrain_shadow_ray_slope: a grazing ray has t > −this
  float depth_m_;    // terrain_shadow_depth_m
  float over_m_;     // terrain_shadow_over_m
  float base_ = 0.f;
  // Per bin (range-major: range bin b's azimuths at b · kAzimuths) the least ray slope (a suffix
  // minimum after cast) and the height of the low point with it, a code.
  std::vector<float> slope_;
  std::vector<std::uint8_t> far_code_;
  // Per range bin one bit per group of kAzimuths / 32 azimuths: a bin of the group whose ray may
  // shadow a cell that reads it (cast; the look-up skips a run of cells that reads none). Two
  // sets of bins_ words, the east and the west azimuths' bits (two threads write one each), or-ed.
  std::vector<std::uint32_t> candidates_;
  std::vector<std::uint16_t> cells_;
  std::vector<float> column_dy_;  // per column: the cells' y − the sensor's (cast's scratch)
  std::vector<float> run_ends_;   // per run of the look-up: its first and last column's dy
  // The table on two threads: per half, the cells of the other half's azimuth bins (N each).
  std::vector<int> deferred_;
};

}  // namespace terragrid
