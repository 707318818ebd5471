// The one cell fusion rule (store::CellFusion) on both of its paths: the rows of several vehicles
// read back fused from a real SQLite store, and the same cells as those vehicles' live windows
// fused by server/fleet_terrain.cpp. Where the most confident row is not the most recently
// written one, both give the most confident observer's obstacle count, bit for bit the same cell.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <memory>

#include "fleet_terrain.hpp"
#include "terragrid/store/map_store.hpp"
#include "terragrid/store/writer_fusion.hpp"

namespace terragrid::store {
namespace {

constexpr int kCells = 4;
constexpr double kResolution = 0.5;

// A vehicle's live window with the chunk's cells as its layers, over the same place for every
// vehicle (logical cell k = r · N + c is the chunk's cell k).
std::shared_ptr<const TerrainView> windowOf(const TerrainChunk& chunk) {
  auto v = std::make_shared<TerrainView>();
  GridSnapshot& g = v->grid;
  g.cells = kCells;
  g.resolution = kResolution;
  g.position = {10.0, -4.0};
  g.initialized = true;
  for (const TerrainCell& c : chunk.cells) {
    g.height.push_back(c.height);
    g.confidence.push_back(c.confidence);
    g.observed.push_back(c.observed);
    g.obstacles.push_back(c.obstacles);
  }
  return v;
}

TEST(CellFusion, TheMostConfidentObserverNotTheNewestRowGivesTheCellOnBothPaths) {
  char name[] = "/tmp/terragrid_fusion_XXXXXX";
  ASSERT_NE(mkdtemp(name), nullptr);
  const std::string dir = name;
  StoreOptions o;
  o.backend = "sqlite";
  o.path = dir + "/map.sqlite";
  auto store = openMapStore(o);

  const TerrainCell unseen{0.f, 0.f, 0.f, 0.f};
  TerrainChunk a, b;  // a: the default vehicle, written first; b: "bravo", written later
  a.key = b.key = {1, 2};
  a.updated_s = 100.0;
  b.updated_s = 200.0;
  a.cells.assign(kCells * kCells, unseen);
  b.cells.assign(kCells * kCells, unseen);
  b.vehicle = "bravo";
  // Both observed, a the more confident: the mean height, a's obstacles.
  a.cells[0] = {1.0f, 0.9f, 1.f, 3.f};
  b.cells[0] = {2.0f, 0.4f, 1.f, 7.f};
  // Both observed with no weight: a tie in confidence goes to the first (writer/window order).
  a.cells[1] = {1.0f, 0.f, 1.f, 3.f};
  b.cells[1] = {2.0f, 0.f, 1.f, 7.f};
  // b alone observed it (a's more confident cell is its base plane): b's cell.
  a.cells[2] = {5.0f, 0.95f, 0.f, 2.f};
  b.cells[2] = {2.0f, 0.4f, 1.f, 7.f};
  // Neither observed it: the more confident cell, b's.
  a.cells[3] = {1.0f, 0.2f, 0.f, 1.f};
  b.cells[3] = {2.0f, 0.6f, 0.f, 4.f};

  StoreBatch first;
  MapLayout layout;
  layout.lattice.resolution = kResolution;
  layout.chunk_cells = kCells;
  layout.region_size_m = 51.2;
  layout.octree_resolution_m = 0.2;
  first.layout = layout;
  first.chunks = {a};
  store->write(first);
  StoreBatch later;
  later.chunks = {b};
  store->write(later);

  const auto stored = store->chunk({1, 2});
  ASSERT_TRUE(stored);
  EXPECT_DOUBLE_EQ(stored->updated_s, 200.0);  // the chunk's time is still the newest row's
  const TerrainCell& both = stored->cells[0];
  EXPECT_FLOAT_EQ(both.height, static_cast<float>((0.9 * 1.0 + 0.4 * 2.0) / (0.9f + 0.4f)));
  EXPECT_FLOAT_EQ(both.confidence, 0.9f);
  EXPECT_FLOAT_EQ(both.obstacles, 3.f);  // the most confident row's, not the newest's (7)
  EXPECT_EQ(stored->cells[1], a.cells[1]);
  EXPECT_EQ(stored->cells[2], b.cells[2]);
  EXPECT_EQ(stored->cells[3], b.cells[3]);

  // The same cells as live windows, in window order (the default vehicle, then by ID).
  const server::LiveWindows windows{windowOf(a), windowOf(b)};
  const GridSnapshot& g = windows.front()->grid;
  for (int r = 0; r < kCells; ++r)
    for (int c = 0; c < kCells; ++c) {
      const Eigen::Vector2d p = g.cellCentre(r, c);
      TerrainCell live;
      ASSERT_TRUE(server::fleetCell(windows, p.x(), p.y(), live));
      const TerrainCell& want = stored->cells[static_cast<std::size_t>(r) * kCells + c];
      EXPECT_EQ(live, want) << "cell (" << r << ", " << c << "): live " << live.height << " "
                            << live.confidence << " " << live.obstacles << ", stored "
                            << want.height << " " << want.confidence << " " << want.obstacles;
    }

  store.reset();
  std::error_code ec;
  std::filesystem::remove_all(dir, ec);
}

}  // namespace
}  // namespace terragrid::store
