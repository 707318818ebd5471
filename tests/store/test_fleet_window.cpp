// A vehicle's first window on a store, in process: MapKeeper, a real SQLite file, two
// TerrainMappers (the default vehicle and one more of the fleet) fed the analytic scene of
// tests/core/synthetic_scene.hpp. The window reads its stored chunks into the vehicle's cache
// before its first scan is published; a checkpoint in between (the keeper's own thread, any
// moment) trims the cache to the vehicles' positions, and must count this vehicle there.
#include <gtest/gtest.h>
#include <unistd.h>

#include <string>
#include <utility>
#include <vector>

#include "../core/synthetic_scene.hpp"
#include "temp_dir.hpp"
#include "terragrid/config.hpp"
#include "terragrid/map_link.hpp"
#include "terragrid/pose.hpp"
#include "terragrid/store/map_keeper.hpp"
#include "terragrid/store/sqlite_map_store.hpp"
#include "terragrid/terrain_mapper.hpp"

namespace terragrid {
namespace {

struct TempDir : test::TempDir {
  TempDir() : test::TempDir("terragrid_fleet_window") {}
};

Config smallConfig() {
  Config c;
  c.grid.size_m = 40.0;  // a 200 x 200 window: quick
  c.segmentation.thread_count = 1;
  c.octree.enabled = false;  // terrain chunks only
  return c;
}

store::KeeperOptions keeperOptions() {
  store::KeeperOptions o;
  o.checkpoint_interval_s = 3600.0;  // checkpoints only when the test asks
  return o;
}

// The scene's ground under the sensor at (x, 0).
void scanAt(TerrainMapper& mapper, const test::SyntheticScene& scene, float x) {
  Pose pose = Pose::Identity();
  pose.translation() = Eigen::Vector3d(x, 0.0, scene.groundAt(x) + scene.sensor_height);
  std::vector<std::uint8_t> labels;
  mapper.process(scene.scan(x, 0.f), pose, labels);
}

// One vehicle maps the place around x = 0 while the other is 1 km away; after a restart the other
// scans first (1 km away), then the first one's window is placed at x = 0 (what its first scan
// does before it looks the entering cells up), then a checkpoint runs. Returns how many of the
// place's observed cells the window found in the store before and after that checkpoint.
// `fleet_vehicle_maps`: the vehicle at x = 0 is a fleet vehicle ("b"), else the default one.
std::pair<int, int> storedCellsThroughACheckpoint(bool fleet_vehicle_maps) {
  TempDir dir;
  const std::string path = dir.path() + "/map.sqlite";
  const Config config = smallConfig();
  test::SyntheticScene scene;
  scene.azimuth_steps = 600;
  scene.max_range = 18.f;  // inside the 40 m window
  {
    store::SqliteMapStore store(path);
    TerrainMapper first(config);
    TerrainMapper b(config, first.sharedOctree(), 1);
    store::MapKeeper keeper(store, first, keeperOptions());
    keeper.attach(b, "b");
    TerrainMapper& here = fleet_vehicle_maps ? b : first;
    TerrainMapper& away = fleet_vehicle_maps ? first : b;
    for (int i = 0; i < 3; ++i) scanAt(here, scene, 0.f);
    scanAt(away, scene, 1000.f);
    EXPECT_TRUE(keeper.checkpointNow());
    keeper.detach(b, false);
  }
  store::SqliteMapStore store(path);
  TerrainMapper first(config);
  TerrainMapper b(config, first.sharedOctree(), 1);
  store::MapKeeper keeper(store, first, keeperOptions());
  MapLink& fleet_link = keeper.attach(b, "b");
  MapLink& link = fleet_vehicle_maps ? fleet_link : keeper;
  scanAt(fleet_vehicle_maps ? first : b, scene, 1000.f);
  const auto layout = store.layout();
  EXPECT_TRUE(layout.has_value());
  if (!layout) return {0, 0};
  link.windowPlaced(0.0, 0.0, 0.5 * config.grid.size_m);
  std::vector<CellIndex> cells;
  for (double x = -6.0; x <= 6.0; x += 2.0)
    for (double y = -6.0; y <= 6.0; y += 2.0) cells.push_back(layout->lattice.cellOf(x, y));
  auto found = [&] {
    int n = 0;
    for (const CellIndex& c : cells) {
      TerrainCell cell;
      if (link.storedCell(c, cell)) n += 1;
    }
    return n;
  };
  const int before = found();
  EXPECT_TRUE(keeper.checkpointNow());  // trims the caches to the vehicles' positions
  const int after = found();
  keeper.detach(b, false);
  return {before, after};
}

TEST(FleetWindow, AFleetVehiclesFirstWindowKeepsWhatItReadThroughACheckpoint) {
  const auto [before, after] = storedCellsThroughACheckpoint(true);
  ASSERT_GT(before, 0) << "the place's stored cells did not come into b's cache";
  EXPECT_EQ(after, before) << "the checkpoint dropped the chunks b's first window had read";
}

TEST(FleetWindow, TheDefaultVehiclesFirstWindowKeepsWhatItReadWhenAnotherScannedFirst) {
  const auto [before, after] = storedCellsThroughACheckpoint(false);
  ASSERT_GT(before, 0) << "the place's stored cells did not come into the default cache";
  EXPECT_EQ(after, before) << "the checkpoint dropped the chunks the first window had read";
}

}  // namespace
}  // namespace terragrid
