#pragma once
// OccupancyGrid: the obstacle map projected to 2-D for navigation (Nav2, move_base).
//
// A sample of the grid is
// - occupied when an occupied octree voxel reaches into the band [min, max] of heights above the
//   terrain under it (occupancy.min/max_height_above_ground_m): the voxel's vertical extent
//   (z ± size/2) minus the terrain height overlaps the band. Height above the terrain, not
//   absolute z: on a hill a car is still a car and the slope ahead no wall;
// - free when the terrain under it is known (ground was seen) and no voxel reaches into the band;
// - unknown otherwise.
// The voxels come from the accumulated octree, not from the last scan: a parked car that one scan
// sees and the next does not (occluded) stays occupied until rays pass through where it was.
// A voxel covers every sample whose centre lies under its footprint (a pruned leaf covers many);
// where the terrain under a voxel is unknown (under a car the ground is rarely seen), the nearest
// known terrain within 3 samples stands in, else the voxel is not placed.
#include <cstdint>
#include <vector>

#include "terragrid/config.hpp"
#include "terragrid/height_raster.hpp"

namespace terragrid {

enum class CellOccupancy : std::uint8_t { kUnknown = 0, kFree = 1, kOccupied = 2 };

struct OccupancyRaster {
  RasterGrid grid;
  std::vector<CellOccupancy> cells;  // grid.size(), row 0 north
};

// `voxels`: occupied leaves as x, y, z (centre) and edge length, four floats each (the layout of
// ObstacleOctree::occupiedVoxels()).
OccupancyRaster occupancyGrid(const HeightRaster& terrain, const std::vector<float>& voxels,
                              const OccupancyConfig& config);

}  // namespace terragrid
