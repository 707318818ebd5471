#pragma once
// MapLink: how the live map talks to a map that outlives it (the store), without knowing what
// that is (core has no database code). The TerrainMapper calls it on the ingest thread; every
// call must return at once — no I/O, no waiting for a writer — so that a scan's labels never
// wait for the store (ARCHITECTURE "Data flow", step 5).
//
// Per scan, in this order:
//   1. once the grid has moved: storedCells() with every cell that entered the window (a cell the
//      link has at hand takes its stored height and confidence instead of the base plane);
//   2. after the labels: cellsLeft() with every cell that left the window in this scan's move,
//      with the values it had when it left;
//   3. after the reader copies are published: scanPublished() with the vehicle position.
#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <vector>

#include "terragrid/terrain_lattice.hpp"

namespace terragrid {

struct DepartedCell {
  CellIndex index;
  TerrainCell value;
};

class MapLink {
 public:
  virtual ~MapLink() = default;

  // A new window is about to be placed around (x, y) (the first scan, after a reset or a
  // teleport): the link may make the cells of that square ready now. This is the one call that
  // may wait for storage (once per placement; bounded by the window's chunks).
  virtual void windowPlaced(double x, double y, double half_size_m) = 0;
  // The first window of a map without a fixed lattice is about to be placed with `proposed` as
  // its lattice: a link shared with other servers may claim it for the whole map, or answer the
  // lattice another server claimed first (the window then snaps to that). May wait for storage
  // (once per map). Nothing: the proposed lattice, as without a link.
  virtual std::optional<TerrainLattice> claimLattice(const TerrainLattice& proposed) {
    (void)proposed;
    return std::nullopt;
  }
  // The stored cell at `index`, if the link has it at hand (never waits).
  virtual bool storedCell(const CellIndex& index, TerrainCell& out) = 0;
  // The same for many cells at once (a scan's entering cells: ~1100 at 1 m per scan): found[i]
  // is 1 where out[i] is the stored cell of cells[i]; both resized to cells.size(). A link
  // behind a lock takes it once for all of them (the grid move is on the labelling path).
  virtual void storedCells(const std::vector<CellIndex>& cells, std::vector<TerrainCell>& out,
                           std::vector<std::uint8_t>& found) {
    out.resize(cells.size());
    found.resize(cells.size());
    for (std::size_t i = 0; i < cells.size(); ++i) found[i] = storedCell(cells[i], out[i]) ? 1 : 0;
  }
  // The cells that left the window in this scan's move (the link may take them by swap); the
  // window is now centred at `window_position` (the grid position, see SlidingGrid).
  virtual void cellsLeft(std::vector<DepartedCell>& cells, std::uint64_t scan,
                         const Eigen::Vector2d& window_position) = 0;
  // The reader copies of `scan` are published; the vehicle is at `vehicle` (map frame).
  virtual void scanPublished(std::uint64_t scan, const Eigen::Vector3d& vehicle) = 0;
};

}  // namespace terragrid
