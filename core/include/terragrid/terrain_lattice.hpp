#pragma once
// TerrainLattice: the global square lattice every grid cell of one map lies on, so that a cell
// has the same integer index (ix, iy) wherever the sliding window is when it sees it.
//
// The sliding grid moves by whole cells from where it was first placed (ALGORITHM 2), so its
// cells lie on a lattice fixed by that first placement: corners at corner + k · resolution. Cell
// (ix, iy) covers map x ∈ [corner.x + ix·res, corner.x + (ix+1)·res), likewise y. A map that
// outlives the window (the store) keeps this lattice, and a grid placed later (a restart, a reset
// of the live window) is snapped to it, so old and new cells coincide exactly.
//
// TerrainCell: the layers of one cell that outlive the window — what the live grid held when the
// cell left it, and what a warm start needs back (height and confidence feed the segmenter;
// observed and obstacles are what tiles show).
#include <Eigen/Core>
#include <cmath>
#include <cstdint>

namespace terragrid {

struct TerrainCell {
  float height = 0.f;      // terrain z (m, map frame)
  float confidence = 0.f;  // [0, 1]
  float observed = 0.f;    // 1 where a classified point fell while the cell was in the window
  float obstacles = 0.f;   // obstacle points in the cell in the last scan that saw it
  bool operator==(const TerrainCell&) const = default;
};

struct CellIndex {
  std::int64_t ix = 0;
  std::int64_t iy = 0;
  bool operator==(const CellIndex&) const = default;
};

struct TerrainLattice {
  Eigen::Vector2d corner = Eigen::Vector2d::Zero();  // corner of cell (0, 0), map frame
  double resolution = 0.0;

  bool operator==(const TerrainLattice& o) const {
    return corner.x() == o.corner.x() && corner.y() == o.corner.y() && resolution == o.resolution;
  }

  // The cell whose square holds (x, y) (floor).
  CellIndex cellOf(double x, double y) const {
    return {static_cast<std::int64_t>(std::floor((x - corner.x()) / resolution)),
            static_cast<std::int64_t>(std::floor((y - corner.y()) / resolution))};
  }
  // The cell whose centre is (x, y) up to rounding (robust to the drift of a position summed
  // from many whole-cell moves).
  CellIndex cellOfCentre(double x, double y) const {
    return {std::llround((x - corner.x()) / resolution - 0.5),
            std::llround((y - corner.y()) / resolution - 0.5)};
  }
  Eigen::Vector2d centre(const CellIndex& i) const {
    return {corner.x() + (static_cast<double>(i.ix) + 0.5) * resolution,
            corner.y() + (static_cast<double>(i.iy) + 0.5) * resolution};
  }
  // The position of a grid of `length` metres per side nearest to (x, y) whose cells lie on
  // this lattice (the grid position is its centre corner: corner + length/2 + k · resolution).
  Eigen::Vector2d snapGrid(double x, double y, double length) const {
    const Eigen::Vector2d base = corner + Eigen::Vector2d::Constant(0.5 * length);
    return {base.x() + std::round((x - base.x()) / resolution) * resolution,
            base.y() + std::round((y - base.y()) / resolution) * resolution};
  }
};

// Floor division for chunk and region keys (negative indices round down).
inline std::int64_t floorDiv(std::int64_t a, std::int64_t b) {
  const std::int64_t q = a / b;
  return (a % b != 0 && ((a < 0) != (b < 0))) ? q - 1 : q;
}

}  // namespace terragrid
