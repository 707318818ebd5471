#pragma once
// The heights of the live terrain window (a TerrainView) at the samples of a RasterGrid, each
// sample the cell under its centre (as the tiles sample it); outside the window unknown.
#include "terragrid/height_raster.hpp"
#include "terragrid/tile_renderer.hpp"

namespace terragrid {

HeightRaster sampleHeights(const TerrainView& view, const RasterGrid& grid, double min_confidence);

}  // namespace terragrid
