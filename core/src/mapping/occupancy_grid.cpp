#include "terragrid/occupancy_grid.hpp"

#include <algorithm>
#include <cmath>

namespace terragrid {
namespace {

// How far (in samples) the terrain under a voxel may be borrowed from when the sample itself is
// unknown (the ground under a car body is seldom seen).
constexpr int kTerrainSearch = 3;

bool terrainNear(const HeightRaster& t, int i, int j, float& height) {
  const RasterGrid& g = t.grid;
  for (int ring = 0; ring <= kTerrainSearch; ++ring) {
    // The ring's samples in a fixed order; the nearest (squared distance) wins, ties by order.
    int best = -1;
    int best_d2 = 0;
    for (int dj = -ring; dj <= ring; ++dj)
      for (int di = -ring; di <= ring; ++di) {
        if (std::max(std::abs(di), std::abs(dj)) != ring) continue;
        const int ii = i + di, jj = j + dj;
        if (ii < 0 || jj < 0 || ii >= g.columns || jj >= g.rows) continue;
        const std::size_t idx = g.index(ii, jj);
        if (!t.known[idx]) continue;
        const int d2 = di * di + dj * dj;
        if (best < 0 || d2 < best_d2) best = static_cast<int>(idx), best_d2 = d2;
      }
    if (best >= 0) {
      height = t.height[static_cast<std::size_t>(best)];
      return true;
    }
  }
  return false;
}

}  // namespace

OccupancyRaster occupancyGrid(const HeightRaster& terrain, const std::vector<float>& voxels,
                              const OccupancyConfig& config) {
  OccupancyRaster out;
  out.grid = terrain.grid;
  const RasterGrid& g = out.grid;
  out.cells.assign(g.size(), CellOccupancy::kUnknown);
  if (g.size() == 0 || terrain.height.size() != g.size() || terrain.known.size() != g.size())
    return out;
  for (std::size_t k = 0; k < g.size(); ++k)
    if (terrain.known[k]) out.cells[k] = CellOccupancy::kFree;

  const double lo = config.min_height_above_ground_m, hi = config.max_height_above_ground_m;
  for (std::size_t v = 0; v + 3 < voxels.size(); v += 4) {
    const double x = voxels[v], y = voxels[v + 1], z = voxels[v + 2], half = 0.5 * voxels[v + 3];
    if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z) || !(half > 0.0)) continue;
    // The samples whose centres lie under the voxel's footprint; a voxel smaller than a sample
    // covers at least the sample under its centre.
    int i0 = static_cast<int>(std::ceil((x - half - g.west) / g.spacing - 0.5));
    int i1 = static_cast<int>(std::floor((x + half - g.west) / g.spacing - 0.5));
    int j0 = static_cast<int>(std::ceil((g.north - (y + half)) / g.spacing - 0.5));
    int j1 = static_cast<int>(std::floor((g.north - (y - half)) / g.spacing - 0.5));
    if (i0 > i1) i0 = i1 = static_cast<int>(std::floor((x - g.west) / g.spacing));
    if (j0 > j1) j0 = j1 = static_cast<int>(std::floor((g.north - y) / g.spacing));
    i0 = std::max(i0, 0), j0 = std::max(j0, 0);
    i1 = std::min(i1, g.columns - 1), j1 = std::min(j1, g.rows - 1);
    for (int j = j0; j <= j1; ++j)
      for (int i = i0; i <= i1; ++i) {
        const std::size_t idx = g.index(i, j);
        if (out.cells[idx] == CellOccupancy::kOccupied) continue;
        float ground = 0.f;
        if (!terrainNear(terrain, i, j, ground)) continue;
        const double bottom = z - half - ground, top = z + half - ground;
        if (top > lo && bottom < hi) out.cells[idx] = CellOccupancy::kOccupied;
      }
  }
  return out;
}

}  // namespace terragrid
