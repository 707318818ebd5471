#include "fleet_link.hpp"

#include <chrono>

namespace terragrid::store {

// The same steps as the keeper's own link (map_keeper.cpp), on this vehicle's window state.

void MapKeeper::FleetLink::windowPlaced(double x, double y, double half_size_m) {
  {
    std::lock_guard lock(keeper_.cache_.mutex());
    window_position = {x, y};
    window_half = half_size_m;
    vehicle = {x, y};  // there now: a trim before its scan is published keeps these chunks
    window_placed = true;
  }
  const auto layout = keeper_.currentLayout();
  if (!layout) return;  // an empty store: nothing to read
  const TerrainLattice& l = layout->lattice;
  keeper_.loadChunks(*cache, id, cache->keyOf(l.cellOf(x - half_size_m, y - half_size_m)),
                     cache->keyOf(l.cellOf(x + half_size_m, y + half_size_m)));
}

bool MapKeeper::FleetLink::storedCell(const CellIndex& index, TerrainCell& out) {
  return keeper_.storedCellIn(*cache, index, out);  // its own row only
}

void MapKeeper::FleetLink::cellsLeft(std::vector<DepartedCell>& cells, std::uint64_t,
                                     const Eigen::Vector2d& position) {
  const double now = keeper_.nowSeconds();
  std::lock_guard lock(keeper_.cache_.mutex());
  for (const DepartedCell& d : cells) cache->put(d.index, d.value, now);
  window_position = position;
}

void MapKeeper::FleetLink::scanPublished(std::uint64_t, const Eigen::Vector3d& at) {
  {
    std::lock_guard lock(keeper_.cache_.mutex());
    vehicle = at.head<2>();
    any_scan = true;
  }
  {
    std::lock_guard lock(keeper_.wake_mutex_);
    keeper_.wake_ = true;
  }
  keeper_.wake_cv_.notify_one();
}

MapLink& MapKeeper::attach(TerrainMapper& mapper, const std::string& vehicle) {
  if (const auto layout = currentLayout()) mapper.setLattice(layout->lattice);
  std::lock_guard lock(fleet_mutex_);
  // The same vehicle back before its rows were committed: its own cache again (two caches of
  // one row would each write it).
  std::shared_ptr<ChunkCache> own;
  if (const auto it = retired_.find(vehicle); it != retired_.end()) {
    own = std::move(it->second);
    retired_.erase(it);
  } else {
    own = std::make_shared<ChunkCache>(options_.chunk_cells, cache_);
  }
  auto link = std::make_unique<FleetLink>(*this, mapper, vehicle, std::move(own));
  mapper.setLink(link.get());
  fleet_.push_back(std::move(link));
  return *fleet_.back();
}

void MapKeeper::detach(TerrainMapper& mapper, bool keep_window) {
  std::unique_ptr<FleetLink> gone;
  {
    std::lock_guard lock(fleet_mutex_);
    for (auto it = fleet_.begin(); it != fleet_.end(); ++it) {
      if (&(*it)->mapper() != &mapper) continue;
      gone = std::move(*it);
      fleet_.erase(it);
      break;
    }
  }
  if (!gone) return;
  mapper.setLink(nullptr);
  {
    // Its rows not committed yet stay until a checkpoint writes them.
    std::lock_guard lock(fleet_mutex_);
    retired_[gone->id] = gone->cache;
  }
  const auto view = mapper.terrain();
  if (!keep_window || !view->grid.initialized) return;
  auto layout = currentLayout();
  if (!layout) {
    // No checkpoint has fixed the layout yet (the first interval): this window fixes it, as a
    // checkpoint would (the one place detach() waits for the keeper's thread).
    std::lock_guard work(work_mutex_);
    std::lock_guard lock(layout_mutex_);
    if (!layout_) {
      MapLayout l;
      l.lattice = view->lattice;
      l.chunk_cells = options_.chunk_cells;
      l.region_size_m = options_.region_size_m;
      l.octree_resolution_m = mapper_.config().octree.resolution_m;
      layout_ = l;
    }
    layout = layout_;
  }
  // Under one hold of the mutex, as before putWindow went chunk by chunk: a checkpoint between
  // two chunks could find the retired rows all committed and forget them before the rest of the
  // window is in (detaching is rare; a checkpoint's own copy goes chunk by chunk).
  std::lock_guard lock(cache_.mutex());
  putWindow(
      *gone->cache, *view, layout->lattice,
      [&](Eigen::Vector2d& p, double& half) {
        p = gone->window_position;
        half = gone->window_half > 0.0 ? gone->window_half : 0.5 * view->grid.length();
      },
      nowSeconds(), true);
}

}  // namespace terragrid::store
