#pragma once
// FleetTerrain: the terrain where several vehicles' live windows are (MapService::liveWindows()),
// for tiles, heights, the DEM and tiles.json. The rule where windows overlap is the store's for
// vehicles' rows, the one accumulator store::CellFusion (writer_fusion.hpp): over the windows
// that observed the cell, the confidence-weighted height, the largest confidence and the most
// confident observer's obstacle count, so a place answers the same while windows cover it and
// after it left them. Every live window comes before the store. No HTTP.
#include <array>
#include <memory>
#include <optional>
#include <vector>

#include "terragrid/terrain_lattice.hpp"
#include "terragrid/tile_renderer.hpp"

namespace terragrid::server {

using LiveWindows = std::vector<std::shared_ptr<const TerrainView>>;

// The cell at (x, y) by the rule; false when no window holds it.
bool fleetCell(const LiveWindows& windows, double x, double y, TerrainCell& out);

// TileRenderer::sample over the windows by the rule (inside = some window holds it).
TerrainSample fleetSample(const LiveWindows& windows, double x, double y, double min_confidence);

// A size × size view of `pixel`-metre cells whose west and north edges are `west`, `north`: each
// cell is sampled at its centre from the windows, else taken from `base` (a view of the same
// shape, e.g. the store's MapKeeper::sampledView; null: unknown there).
std::shared_ptr<const TerrainView> fleetTileView(const LiveWindows& windows,
                                                 const std::shared_ptr<const TerrainView>& base,
                                                 double west, double north, double pixel, int size);

// West, south, east, north of all the windows (none: nullopt).
std::optional<std::array<double, 4>> fleetExtent(const LiveWindows& windows);

}  // namespace terragrid::server
