#pragma once
// NavMaps: the navigation layers (issue 16) over the whole map — the 2-D occupancy grid and the
// terrain analysis — for the routes (tiles, occupancy.pgm/.yaml, /terrain/height, dem.tif).
// Computed when asked, never on the labelling path. The terrain comes from the live window first
// (several vehicles: every vehicle's window, FleetTerrain's rule where they overlap), then (with a
// store) the stored map, the obstacles from the live octree and the stored regions;
// the computing itself is core's (terrain_analysis.hpp, occupancy_grid.hpp). No HTTP here.
#include <vector>

#include "map_service.hpp"
#include "terragrid/height_raster.hpp"
#include "terragrid/occupancy_grid.hpp"
#include "terragrid/terrain_analysis.hpp"

namespace terragrid::server {

class NavMaps {
 public:
  explicit NavMaps(MapService& service) : service_(service) {}

  // The terrain heights at the samples of `grid` (the cell under each centre), known where
  // observed and confident (>= min_confidence). Throws std::length_error past `max_cells`.
  HeightRaster heights(const RasterGrid& grid, double min_confidence) const;
  // The occupied voxels (x, y, z, edge) whose footprint may touch the box (map metres).
  std::vector<float> occupiedVoxels(double west, double south, double east, double north) const;

  OccupancyRaster occupancy(const RasterGrid& grid, double min_confidence) const;
  // Slope, roughness, step and traversability at the samples of `grid` (its neighbourhood is
  // read around it).
  TerrainAnalysis analysis(const RasterGrid& grid, double min_confidence) const;

  // The grid of a live window (one sample per cell, north up), as the DEM without a box.
  static RasterGrid windowGrid(const TerrainView& view);

  // Samples per call: a DEM or occupancy box of DemExport::kMaxPixels plus the analysis margin.
  static constexpr std::size_t kMaxCells = 4160u * 4160u;

 private:
  MapService& service_;
};

}  // namespace terragrid::server
