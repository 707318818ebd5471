#pragma once
// SlidingGrid: a square grid of named float layers that slides with the vehicle.
//
// Geometry (ALGORITHM 2, Appendix A.1): N × N cells of side `resolution`, L = N · resolution.
// The grid position (X, Y) is the corner shared by the two centre cells on each axis. Logical
// index (r, c): r grows towards −x (r = 0 is the +x edge), c grows towards −y;
// r = ⌊(X + L/2 − x) / res⌋, c = ⌊(Y + L/2 − y) / res⌋.
//
// Invariants:
// - Storage is a ring buffer: logical (r, c) lives at physical ((r + r0) mod N, (c + c0) mod N).
//   A move changes (r0, c0) and the position; it copies no cell.
// - A move shifts the position by the displacement rounded to whole cells (halves away from
//   zero). Cells that stay keep every layer; cells that enter are handed to the caller's
//   `onEnter(r, c)` (which resets them), after the shift.
// - Layers are addressed by id (fast) or by name; every layer has the same geometry.
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "terragrid/plane_arena.hpp"

namespace terragrid {

// A copy of the grid in logical order (row-major, r·N + c), for readers (tiles, status): it
// never changes under them.
struct GridSnapshot {
  int cells = 0;
  double resolution = 0.0;
  Eigen::Vector2d position = Eigen::Vector2d::Zero();  // corner between the centre cells
  bool initialized = false;
  std::uint64_t scan_count = 0;   // scans the grid has seen when the copy was taken
  std::vector<float> height;      // terrain z (m, map frame)
  std::vector<float> confidence;  // [0, 1]
  std::vector<float> obstacles;   // obstacle points in the cell in the last scan
  std::vector<float> observed;    // 1 where a classified point fell since the cell entered

  // Map (x, y) of the centre of logical cell (r, c).
  Eigen::Vector2d cellCentre(int r, int c) const;
  // Logical cell of a map position; false outside.
  bool cellOf(double x, double y, int& r, int& c) const;
  double length() const { return cells * resolution; }
};

class SlidingGrid {
 public:
  // `arena`: where the layers are allocated (nullptr: the heap); it must outlive the grid.
  SlidingGrid(int cells, double resolution, PlaneArena* arena = nullptr);

  // Adds a layer with every cell at `initial`; returns its id. Names are unique.
  int addLayer(const std::string& name, float initial = 0.f);
  // The id of a layer, or -1.
  int layerId(const std::string& name) const;
  const std::vector<std::string>& layerNames() const { return names_; }

  int cells() const { return cells_; }
  double resolution() const { return resolution_; }
  double length() const { return length_; }
  bool initialized() const { return initialized_; }
  Eigen::Vector2d position() const { return position_; }

  // Back to the state of a new grid with the same layers (not placed, every cell at its layer's
  // initial value), in the same memory.
  void forget();
  // Places the grid at (x, y) and sets every cell of every layer to its initial value.
  void place(double x, double y);
  // Sets one layer to a constant everywhere.
  void fill(int layer, float value);

  // Slides the grid to (x, y) (Appendix A.2). Calls onLeave(r, c) once for every cell about to
  // leave (logical indices before the move, its layers still intact), then onEnter(r, c) once for
  // every cell that entered (logical indices after the move). Returns the shift in whole cells
  // along (x, y), clamped to ±cells: a move of a whole side or more (a teleport) replaces every
  // cell, and is computed in double so that no jump, however far, overflows an integer. A
  // non-finite target does not move the grid.
  template <typename OnEnter, typename OnLeave>
  Eigen::Vector2i moveTo(double x, double y, OnEnter&& onEnter, OnLeave&& onLeave);
  // Whether moveTo(x, y) would replace every cell (a teleport: a whole side or more).
  bool replacesEveryCell(double x, double y) const {
    const Eigen::Vector2d whole = shiftFor(x, y);
    return whole.allFinite() && (std::abs(whole.x()) >= cells_ || std::abs(whole.y()) >= cells_);
  }
  template <typename OnEnter>
  Eigen::Vector2i moveTo(double x, double y, OnEnter&& onEnter) {
    return moveTo(x, y, onEnter, [](int, int) {});
  }

  // Logical cell of a map position; false outside the square.
  bool cellOf(double x, double y, int& r, int& c) const;
  // Map (x, y) of the centre of logical cell (r, c).
  Eigen::Vector2d cellCentre(int r, int c) const;

  // Physical offset of logical (r, c) in every layer: rowOffset(r) + colIndex(c).
  std::size_t offset(int r, int c) const {
    return static_cast<std::size_t>(row_offset_[r] + col_index_[c]);
  }
  // Lookup tables behind offset(), for hot loops (length N each).
  const int* rowOffsets() const { return row_offset_.data(); }
  const int* colIndices() const { return col_index_.data(); }

  float* layer(int id) { return layers_[static_cast<std::size_t>(id)].data(); }
  const float* layer(int id) const { return layers_[static_cast<std::size_t>(id)].data(); }
  float& at(int id, int r, int c) { return layer(id)[offset(r, c)]; }
  float at(int id, int r, int c) const { return layer(id)[offset(r, c)]; }

  // The named layers in logical order (missing names give empty vectors).
  GridSnapshot snapshot(const std::string& height_layer, const std::string& confidence_layer,
                        const std::string& obstacle_layer,
                        const std::string& observed_layer = "") const;

  // Bytes held (layers in an arena are left to the arena's owner to count).
  std::size_t memoryBytes() const;

 private:
  // Whole cells (as doubles: a teleport may be more cells than an int holds).
  Eigen::Vector2d shiftFor(double x, double y) const;
  void applyShift(const Eigen::Vector2d& shift);
  void rebuildLookup();

  int cells_;
  double resolution_;
  double length_;
  bool initialized_ = false;
  Eigen::Vector2d position_ = Eigen::Vector2d::Zero();
  int r0_ = 0;  // physical row of logical row 0
  int c0_ = 0;  // physical column of logical column 0
  std::vector<std::string> names_;
  std::vector<float> initial_;
  PlaneArena* arena_ = nullptr;
  std::vector<Plane<float>> layers_;
  std::vector<int> row_offset_;
  std::vector<int> col_index_;
};

template <typename OnEnter, typename OnLeave>
Eigen::Vector2i SlidingGrid::moveTo(double x, double y, OnEnter&& onEnter, OnLeave&& onLeave) {
  const Eigen::Vector2d whole = shiftFor(x, y);
  if (!whole.allFinite() || (whole.x() == 0 && whole.y() == 0)) return Eigen::Vector2i::Zero();
  const double n = cells_;
  const Eigen::Vector2i shift(static_cast<int>(std::clamp(whole.x(), -n, n)),
                              static_cast<int>(std::clamp(whole.y(), -n, n)));
  // Moving towards +x by k cells brings in logical rows [0, k); towards −x rows [N − k, N).
  // A map point moves from row r to r + k, so the rows that leave are the mirror band.
  auto entering = [this](int k, int& lo, int& hi) {
    if (k >= cells_ || -k >= cells_) {
      lo = 0, hi = cells_;
    } else if (k > 0) {
      lo = 0, hi = k;
    } else {
      lo = cells_ + k, hi = cells_;
    }
  };
  auto band = [&](const Eigen::Vector2i& s, auto&& visit) {
    int rlo = 0, rhi = 0, clo = 0, chi = 0;
    if (s.x() != 0) entering(s.x(), rlo, rhi);
    if (s.y() != 0) entering(s.y(), clo, chi);
    for (int r = 0; r < cells_; ++r) {
      if (r >= rlo && r < rhi) {
        for (int c = 0; c < cells_; ++c) visit(r, c);
      } else {
        for (int c = clo; c < chi; ++c) visit(r, c);
      }
    }
  };
  band(Eigen::Vector2i(-shift.x(), -shift.y()), onLeave);
  applyShift(whole);
  band(shift, onEnter);
  return shift;
}

}  // namespace terragrid
