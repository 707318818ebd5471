#include "terragrid/view_raster.hpp"

namespace terragrid {

HeightRaster sampleHeights(const TerrainView& view, const RasterGrid& grid, double min_confidence) {
  HeightRaster out;
  out.grid = grid;
  out.height.assign(grid.size(), 0.f);
  out.known.assign(grid.size(), 0);
  for (int j = 0; j < grid.rows; ++j)
    for (int i = 0; i < grid.columns; ++i) {
      const TerrainSample s = TileRenderer::sample(view, grid.x(i), grid.y(j), min_confidence);
      if (!s.known) continue;
      out.height[grid.index(i, j)] = s.height;
      out.known[grid.index(i, j)] = 1;
    }
  return out;
}

}  // namespace terragrid
