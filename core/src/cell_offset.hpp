#pragma once
// Where a logical cell (r · N + c, the window's row-major order) sits in the grid layers, which
// are a ring buffer: physical row r + row0 and column c + col0, each modulo N. Per point only the
// logical cell is kept (statistics, patches and variance are logical); the passes that read the
// layers (the pre-check, classification, the observed and obstacle layers) derive the offset
// from it, which saved a per-point array (0.64 MB for a typical scan) written by indexing and
// read twice by classification.
#include <cstdint>

namespace terragrid {

struct CellOffset {
  int cells = 0;           // N
  int row0 = 0, col0 = 0;  // physical row / column of logical row / column 0
  double inv_cells = 0.0;  // 1 / N

  CellOffset() = default;
  CellOffset(int n, int first_row, int first_col)
      : cells(n), row0(first_row), col0(first_col), inv_cells(1.0 / n) {}

  // The row of a cell in [0, N²): (cell + ½) / N lies at least ½ / N from an integer, far more
  // than the product's rounding error (below 2⁻⁵⁰ · N), so the truncation is the exact quotient.
  int row(std::int32_t cell) const {
    return static_cast<int>((static_cast<double>(cell) + 0.5) * inv_cells);
  }
  std::int32_t of(std::int32_t cell) const {
    const int r = row(cell);
    int pr = r + row0, pc = cell - r * cells + col0;
    if (pr >= cells) pr -= cells;
    if (pc >= cells) pc -= cells;
    return pr * cells + pc;
  }
};

}  // namespace terragrid
