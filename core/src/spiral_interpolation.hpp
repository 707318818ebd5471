#pragma once
// ALGORITHM 3.3 (Appendix A.4): the in-place interpolation in rings around the grid's centre
// cell, inside out. Each ring reads the updated ring inside it and the old values of the ring
// outside, so the pass is serial by definition; on two or more threads it runs as a wavefront
// of two chains that performs exactly the serial order's float operations on every cell.
//
// Two updates depend on each other only if their cells are 3 × 3 neighbours (one reads what the
// other writes). A ring's four sides (1: top row left to right, 2: left column down, 3: bottom
// row right to left, 4: right column up) touch one another only at the corners, so chain 1
// takes sides 1 and 2 of every ring, chain 2 sides 3 and 4, and each waits for the other only
// at two corners per ring: the end of side 1 and side 2 (chain 1) wait until ring k − 1's
// side 4 is done, the end of side 3 (chain 2) until ring k's side 2 is done. Everything that
// may run side by side then touches no common neighbourhood, so every cell sees the values the
// serial order gives it: heights and confidences bit-identical for every thread count.
#include <cstdint>

namespace terragrid {

class ThreadPool;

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

// The rings 1 … N/2 − 2 around (N/2 − 1, N/2 − 1) (the centre cell itself is the caller's):
// serial on a one-thread pool, the two-chain wavefront on more.
void interpolateSpiral(const SpiralGrid& grid, ThreadPool& pool);

// The segmenter's spiral, scan after scan. The wavefront pays only while a second thread runs at
// the same time as the calling one; on a loaded machine it mostly does not (the worker is
// woken late or descheduled, the calling thread runs both chains and spins where the other
// thread holds a segment: measured 10–15 % slower than the serial pass at load 9–13). So when
// the second thread ran less than kPartnerShare of a wavefront's segments, the next
// kSerialScans scans run the serial pass (no hand-off), and then the wavefront is tried again.
// Both ways give the same bits, so the labels never depend on the choice.
class SpiralInterpolation {
 public:
  static constexpr double kPartnerShare = 0.125;
  static constexpr int kSerialScans = 8;
  void run(const SpiralGrid& grid, ThreadPool& pool);

 private:
  int serial_left_ = 0;
};

// The wavefront's segments run on one thread in a random order that respects only the chains'
// waits (`seed` picks it): for tests, the result must equal the serial pass for every seed.
void interpolateSpiralShuffled(const SpiralGrid& grid, unsigned seed);

}  // namespace terragrid
