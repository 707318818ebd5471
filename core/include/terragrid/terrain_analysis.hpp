#pragma once
// Terrain analysis: the layers a planner reads off the terrain heights, as elevation_mapping
// users know them, computed per sample of a HeightRaster from its neighbours within
// traversability.radius_m (at least the 4 adjacent samples):
//
// - slope (degrees): of the least-squares plane z = a + b·dx + c·dy through the known
//   neighbours, atan(√(b² + c²));
// - roughness (m): the RMS of the heights about that plane;
// - step height (m): along the row and the column through the cell, ±step_radius_m: the jumps
//   between consecutive known samples less their median (what a steady slope gives every jump),
//   summed over the run of same-sign excess that contains a jump next to the cell; the larger of
//   the two. A sharp curb is one jump; a curb the terrain grid spreads over a few cells (the
//   grid's patches smooth a 15 cm curb over ~1.5 m) is a run of them, found as long as the line
//   is longer than twice the spread; a slope of any angle sums to nothing, noise to little;
// - traversability (0 … 1): the worst of the three against its limit, min over k of
//   (1 − value_k / max_k), and 0 where any value reaches its limit (max_slope_deg, max_step_m,
//   max_roughness_m).
//
// A sample is known when it is known in the heights and at least half of the neighbourhood (and
// at least 4 samples) is known, so a lone cell at the edge of what was seen says nothing.
// Deterministic (one thread, a fixed order).
#include <cstdint>
#include <vector>

#include "terragrid/config.hpp"
#include "terragrid/height_raster.hpp"

namespace terragrid {

struct TerrainAnalysis {
  RasterGrid grid;
  std::vector<float> slope_deg;
  std::vector<float> roughness_m;
  std::vector<float> step_m;
  std::vector<float> traversability;
  std::vector<std::uint8_t> known;
};

// The neighbourhood radius in samples at `spacing` (≥ 1): how far a raster must reach beyond the
// samples one wants analysed.
int analysisMargin(double spacing, const TraversabilityConfig& config);

// The analysis of the inner samples of `heights`: its grid shrunk by `margin` samples on every
// side (pass analysisMargin(), having grown the wanted grid by it).
TerrainAnalysis analyseTerrain(const HeightRaster& heights, const TraversabilityConfig& config,
                               int margin);

// Traversability from the three values (see above).
float traversabilityOf(float slope_deg, float step_m, float roughness_m,
                       const TraversabilityConfig& config);

}  // namespace terragrid
