#pragma once
// SeenLowBound (segmentation.mode = "terragrid"): ground cannot stand above a point that was seen
// on it. Per cell the lowest low point any scan put in it since the cell entered the grid (the
// patch planes' low point: the cell's minimum, raised to its plane's noise band); after the
// spiral, a far cell's height (beyond patch_size_change_distance, the 5 × 5 patches) is lowered
// to the lowest of these bounds in its 5 × 5 block, rising at the slope limit per cell of
// Chebyshev distance, plus segmentation.terrain_seen_low_margin_m.
//
// Why more than one scan: a far flat 5 × 5 patch whose whole block lies on a bush top one
// HDL-32E line grazes (1-3 points at 27-40 m) looks like ground in that scan; the scans before
// it, from further away, put points lower in the same cells or beside them (the bush's front
// face, the ground before it) that one scan's block does not hold. Only the height moves; the
// confidence stays (lowering far confidence relabels by the neighbours: session 7).
//
// State: one int16 per cell (cm above the height of the grid's first placement, rounded up, so a
// decoded bound is never below the point; a point more than 327 m above it is not kept, one more
// than 327 m below is kept at −327.68 m: both only loosen the bound). A cell that enters the grid
// (also one a store brings back) starts with nothing seen. The pass reads this scan's low points
// and writes heights of cells in its own row only: the same floats for every thread count. On
// more threads in bands of rows: the bounds first (each band adds its rows' low points, beside
// the spiral), then the heights (each band decodes the bounds of its rows and the two on either
// side into its own ring).
#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

namespace terragrid {

class ThreadPool;

class SeenLowBound {
 public:
  // `cells`: the grid side N; `rise`: the slope limit's rise per cell (m); `margin` (m); `tasks`:
  // the most bands apply() splits into (a ring of decoded rows each).
  SeenLowBound(int cells, float rise, float margin, int tasks = 1);

  // A new grid placement at the vehicle base height `z_ref`: nothing seen anywhere.
  void reset(float z_ref);
  // The cell at storage offset `offset` entered the grid: nothing seen there.
  void forget(std::size_t offset) { seen_[offset] = kNone; }

  // After the spiral: adds this scan's low points (`low`, logical row-major, float max where a
  // cell has none) and lowers the height (storage layout: row_offset[r] + col_index[c]) of every
  // cell in rows and columns [2, N − 3] outside the 3 × 3 disc (per row: columns [disc_lo[r],
  // disc_hi[r]) are inside it) to the bound.
  void apply(const float* low, float* height, const int* row_offset, const int* col_index,
             const int* disc_lo, const int* disc_hi);
  // The same on more threads, in two steps with the same heights. addLowPoints(part, parts, …)
  // adds the low points of band `part` of `parts` bands of rows (every band once, on any
  // thread; the segmenter's workers run it beside the spiral, which reads none of this state),
  // then clamp(pool, tasks, …) lowers the heights in `tasks` bands of rows (at most the
  // constructor's), each decoding its rows and the two on either side into its own ring.
  void addLowPoints(int part, int parts, const float* low, const int* row_offset,
                    const int* col_index);
  void clamp(ThreadPool& pool, int tasks, float* height, const int* row_offset,
             const int* col_index, const int* disc_lo, const int* disc_hi);

  std::size_t memoryBytes() const;

 private:
  static constexpr std::int16_t kNone = std::numeric_limits<std::int16_t>::max();
  static constexpr float kFloatMax = std::numeric_limits<float>::max();
  static constexpr int kRing = 5;  // rows r − 2 … r + 2

  // Adds row q's low points (`low`: the row's, logical; nullptr: added already) and puts its
  // bounds in logical columns into slot q % 5 of `ring`: own, min over 3 and over 5 columns.
  void decodeRow(int q, const float* low, const int* row_offset, const int* col_index, float* ring);
  // Adds row q's low points alone.
  void addRow(int q, const float* low, const int* row_offset, const int* col_index);
  // Lowers the heights of rows [r_lo, r_hi) (within [2, N − 3]), decoding rows r_lo − 2 …
  // r_hi + 1 into `ring` (adding their low points first unless `low` is nullptr).
  void clampRows(int r_lo, int r_hi, const float* low, float* height, const int* row_offset,
                 const int* col_index, const int* disc_lo, const int* disc_hi, float* ring);
  float* own(float* ring, int q) const {
    return ring + static_cast<std::size_t>(q % kRing) * 3 * n_;
  }
  float* min3(float* ring, int q) const { return own(ring, q) + n_; }
  float* min5(float* ring, int q) const { return own(ring, q) + 2 * n_; }

  int n_;
  float rise_;
  float margin_;
  float z_ref_ = 0.f;
  std::vector<std::int16_t> seen_;  // per cell (storage layout): the lowest low point seen, cm
  int tasks_;
  std::vector<float> rows_;  // per band: kRing rows × (own, min3, min5) × N, logical columns
};

}  // namespace terragrid
