#include "fleet_terrain.hpp"

#include <algorithm>

#include "terragrid/store/writer_fusion.hpp"

namespace terragrid::server {

// Over every window that holds (x, y), by the store's rule for vehicles' rows (CellFusion,
// store/writer_fusion.hpp), so a place answers the same while windows cover it and after they
// left it (the obstacle count too: the most confident observer's on both paths). The cells are
// added in window order (the default vehicle, then by ID), so every request gets the same bits.
bool fleetCell(const LiveWindows& windows, double x, double y, TerrainCell& out) {
  store::CellFusion fusion;
  for (const auto& window : windows) {
    const GridSnapshot& g = window->grid;
    int r = 0, c = 0;
    if (!g.initialized || !g.cellOf(x, y, r, c)) continue;
    const std::size_t k = static_cast<std::size_t>(r) * g.cells + c;
    fusion.add({g.height[k], g.confidence[k], g.observed.empty() ? 1.f : g.observed[k],
                g.obstacles.empty() ? 0.f : g.obstacles[k]});
  }
  if (!fusion.any()) return false;
  out = fusion.result();
  return true;
}

TerrainSample fleetSample(const LiveWindows& windows, double x, double y, double min_confidence) {
  TerrainCell cell;
  if (!fleetCell(windows, x, y, cell)) return {};
  if (windows.size() == 1) return TileRenderer::sample(*windows.front(), x, y, min_confidence);
  TerrainSample s;
  s.inside = true;
  s.known = cell.observed > 0.f && cell.confidence >= min_confidence;  // TileRenderer's rule
  s.height = cell.height;
  s.confidence = cell.confidence;
  s.obstacles = cell.obstacles;
  return s;
}

std::shared_ptr<const TerrainView> fleetTileView(const LiveWindows& windows,
                                                 const std::shared_ptr<const TerrainView>& base,
                                                 double west, double north, double pixel,
                                                 int size) {
  std::shared_ptr<TerrainView> out;
  const std::size_t total = static_cast<std::size_t>(size) * size;
  if (base && base->grid.cells == size && base->grid.height.size() == total) {
    out = std::make_shared<TerrainView>(*base);
  } else {
    out = std::make_shared<TerrainView>();
    GridSnapshot& g = out->grid;
    g.cells = size;
    g.resolution = pixel;
    g.position = {west + 0.5 * size * pixel, north - 0.5 * size * pixel};
    g.initialized = true;
    g.height.assign(total, 0.f);
    g.confidence.assign(total, 0.f);
    g.obstacles.assign(total, 0.f);
    g.observed.assign(total, 0.f);
    if (!windows.empty()) out->lattice = windows.front()->lattice;
  }
  GridSnapshot& g = out->grid;
  std::uint64_t scans = 0;
  for (const auto& w : windows) scans += w->grid.scan_count;
  g.scan_count = std::max(g.scan_count, scans);
  for (int r = 0; r < size; ++r)
    for (int c = 0; c < size; ++c) {
      const Eigen::Vector2d p = g.cellCentre(r, c);
      TerrainCell cell;
      if (!fleetCell(windows, p.x(), p.y(), cell)) continue;
      const std::size_t k = static_cast<std::size_t>(r) * size + c;
      g.height[k] = cell.height;
      g.confidence[k] = cell.confidence;
      g.observed[k] = cell.observed;
      g.obstacles[k] = cell.obstacles;
    }
  return out;
}

std::optional<std::array<double, 4>> fleetExtent(const LiveWindows& windows) {
  std::optional<std::array<double, 4>> b;
  for (const auto& w : windows) {
    const GridSnapshot& g = w->grid;
    if (!g.initialized) continue;
    const double half = 0.5 * g.length();
    const std::array<double, 4> e{g.position.x() - half, g.position.y() - half,
                                  g.position.x() + half, g.position.y() + half};
    if (!b) {
      b = e;
      continue;
    }
    (*b)[0] = std::min((*b)[0], e[0]);
    (*b)[1] = std::min((*b)[1], e[1]);
    (*b)[2] = std::max((*b)[2], e[2]);
    (*b)[3] = std::max((*b)[3], e[3]);
  }
  return b;
}

}  // namespace terragrid::server
