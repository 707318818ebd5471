#include "nav_maps.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "fleet_terrain.hpp"
#include "terragrid/octree_file_voxels.hpp"
#include "terragrid/tile_renderer.hpp"
#include "terragrid/view_raster.hpp"

namespace terragrid::server {

HeightRaster NavMaps::heights(const RasterGrid& grid, double min_confidence) const {
  if (grid.size() > kMaxCells)
    throw std::length_error("the box holds " + std::to_string(grid.size()) +
                            " samples, more than " + std::to_string(kMaxCells));
  const auto live = service_.mapper().terrain();
  // Several vehicles: every live window by FleetTerrain's rule, before the store (as the height
  // tiles read them); none when the default vehicle is alone.
  const LiveWindows windows = service_.fleetWindows();
  store::MapKeeper* keeper = service_.keeper();
  if (!keeper && windows.empty()) return sampleHeights(*live, grid, min_confidence);
  const double res = service_.config().grid.resolution_m;
  if (std::abs(grid.spacing - res) > 1e-9 * res) {
    // Coarser (or finer) than the cells: one sample per cell under each centre, read as the
    // tiles read them (MapKeeper::sampledView over the grid's square, the windows over it).
    const int size = std::max(grid.columns, grid.rows);
    auto view = keeper ? keeper->sampledView(grid.west, grid.north, grid.spacing, size) : nullptr;
    if (!windows.empty())
      view = fleetTileView(windows, view, grid.west, grid.north, grid.spacing, size);
    return view ? sampleHeights(*view, grid, min_confidence)
                : sampleHeights(*live, grid, min_confidence);
  }
  // One sample per lattice cell: the cells of the box from the live windows, then the store.
  HeightRaster out;
  out.grid = grid;
  out.height.assign(grid.size(), 0.f);
  out.known.assign(grid.size(), 0);
  const store::TerrainRaster r =
      keeper ? keeper->raster(grid.west, grid.south(), grid.east(), grid.north, kMaxCells * 2)
             : store::TerrainRaster{};
  if (r.columns == 0 && windows.empty()) return out;
  for (int j = 0; j < grid.rows; ++j)
    for (int i = 0; i < grid.columns; ++i) {
      TerrainCell cell;
      bool have = !windows.empty() && fleetCell(windows, grid.x(i), grid.y(j), cell);
      if (!have && r.columns > 0) {
        const CellIndex c = r.lattice.cellOf(grid.x(i), grid.y(j));
        const std::int64_t col = c.ix - r.ix0, row = r.iy1 - c.iy;
        if (col >= 0 && row >= 0 && col < r.columns && row < r.rows) {
          cell = r.cells[static_cast<std::size_t>(row) * r.columns + col];
          have = true;
        }
      }
      if (!have || !(cell.observed > 0.f && cell.confidence >= min_confidence)) continue;
      out.height[grid.index(i, j)] = cell.height;
      out.known[grid.index(i, j)] = 1;
    }
  return out;
}

std::vector<float> NavMaps::occupiedVoxels(double west, double south, double east,
                                           double north) const {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  // Leaves are chosen by their centre: reach one voxel beyond the box for those that overhang.
  const double pad = service_.config().octree.resolution_m;
  const Eigen::Vector3d min(west - pad, south - pad, -kInf), max(east + pad, north + pad, kInf);
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  std::string bt;
  if (store::MapKeeper* keeper = service_.keeper()) {
    bt = keeper->octreeFile(false, min, max, origin);
  } else {
    bt = service_.mapper().octree().exportLive(service_.config().store.region_size_m, min, max,
                                               false, origin);
  }
  return occupiedVoxelsInFile(bt, origin);
}

OccupancyRaster NavMaps::occupancy(const RasterGrid& grid, double min_confidence) const {
  const HeightRaster terrain = heights(grid, min_confidence);
  // No terrain known: every sample unknown whatever the octree holds (no voxel can be placed).
  if (std::find(terrain.known.begin(), terrain.known.end(), 1) == terrain.known.end())
    return occupancyGrid(terrain, {}, service_.config().occupancy);
  const std::vector<float> voxels =
      occupiedVoxels(grid.west, grid.south(), grid.east(), grid.north);
  return occupancyGrid(terrain, voxels, service_.config().occupancy);
}

TerrainAnalysis NavMaps::analysis(const RasterGrid& grid, double min_confidence) const {
  const TraversabilityConfig& config = service_.config().traversability;
  const int margin = analysisMargin(grid.spacing, config);
  return analyseTerrain(heights(grid.grown(margin), min_confidence), config, margin);
}

RasterGrid NavMaps::windowGrid(const TerrainView& view) {
  const GridSnapshot& g = view.grid;
  return {TileRenderer::windowWest(g), TileRenderer::windowNorth(g), g.resolution, g.cells,
          g.cells};
}

}  // namespace terragrid::server
