#pragma once
// MapKeeper::FleetLink: the MapLink of one more vehicle on the keeper's store (see map_keeper.hpp,
// "Fleet"). Its window state is the vehicle's own; the cache, store and octree are the keeper's.
#include "terragrid/store/map_keeper.hpp"

namespace terragrid::store {

class MapKeeper::FleetLink final : public MapLink {
 public:
  FleetLink(MapKeeper& keeper, TerrainMapper& mapper, std::string vehicle,
            std::shared_ptr<ChunkCache> own)
      : cache(std::move(own)), id(std::move(vehicle)), keeper_(keeper), mapper_(mapper) {}

  void windowPlaced(double x, double y, double half_size_m) override;
  std::optional<TerrainLattice> claimLattice(const TerrainLattice& proposed) override {
    return keeper_.claimLattice(proposed);  // the map's one lattice, whichever vehicle is first
  }
  bool storedCell(const CellIndex& index, TerrainCell& out) override;
  void storedCells(const std::vector<CellIndex>& cells, std::vector<TerrainCell>& out,
                   std::vector<std::uint8_t>& found) override {
    keeper_.storedCellsIn(*cache, cells, out, found);  // its own row only
  }
  void cellsLeft(std::vector<DepartedCell>& cells, std::uint64_t scan,
                 const Eigen::Vector2d& window_position) override;
  void scanPublished(std::uint64_t scan, const Eigen::Vector3d& vehicle) override;

  TerrainMapper& mapper() { return mapper_; }

  const std::shared_ptr<ChunkCache> cache;  // its own rows
  const std::string id;                     // its vehicle ID: names its rows
  // Under the keeper's cache_.mutex() (written on the ingest thread, read by the keeper's).
  Eigen::Vector2d window_position = Eigen::Vector2d::Zero();
  double window_half = 0.0;
  Eigen::Vector2d vehicle = Eigen::Vector2d::Zero();
  bool any_scan = false;
  bool window_placed = false;  // its window read from the store (its first scan may not be out)
  // The keeper thread's own: where it last read ahead for this vehicle.
  Eigen::Vector2d last_prefetch = Eigen::Vector2d::Constant(1e300);

 private:
  MapKeeper& keeper_;
  TerrainMapper& mapper_;
};

}  // namespace terragrid::store
