// What only the PostgreSQL store has (the MapStore contract runs in test_map_store.cpp): several
// writers on one database fusing instead of overwriting, re-writes that do not count twice, the
// schema check naming the database, and the database going away and coming back. A real
// PostgreSQL (pg_test_cluster.hpp), real connections, real pg_ctl stops.
#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <cmath>
#include <sstream>
#include <thread>

#include "pg_test_cluster.hpp"
#include "terragrid/store/map_store.hpp"
#include "terragrid/store/postgres_map_store.hpp"
#include "terragrid/store/writer_fusion.hpp"

namespace terragrid::store {
namespace {

MapLayout layoutOf(int n, double corner_x = -60.165) {
  MapLayout l;
  l.lattice.corner = {corner_x, 12.5};
  l.lattice.resolution = 0.33000001311302185;
  l.chunk_cells = n;
  l.region_size_m = 51.2;
  l.octree_resolution_m = 0.2;
  return l;
}

TerrainChunk uniformChunk(ChunkKey key, int n, TerrainCell cell, double updated = 1.7e9) {
  TerrainChunk c;
  c.key = key;
  c.updated_s = updated;
  c.cells.assign(static_cast<std::size_t>(n) * n, cell);
  return c;
}

std::unique_ptr<PostgresMapStore> openAs(const std::string& url, const std::string& writer) {
  return std::make_unique<PostgresMapStore>(url, writer);
}

std::int64_t number(const std::string& url, const std::string& query) {
  return std::stoll(test::PgCluster::value(url, query));
}

// One batch of chunks (and regions).
StoreBatch batchOf(std::vector<TerrainChunk> chunks, std::vector<ObstacleRegion> regions = {}) {
  StoreBatch b;
  b.chunks = std::move(chunks);
  b.regions = std::move(regions);
  return b;
}

// A fresh database, two servers' stores on it ("a" and "b"), the layout (n cells a chunk side)
// written by a.
struct TwoWriters {
  explicit TwoWriters(int n = 4, bool write_layout = true) {
    if (!write_layout) return;
    StoreBatch layout;
    layout.layout = layoutOf(n);
    a->write(layout);
  }
  std::string url = test::PgCluster::shared().freshDatabase();
  std::unique_ptr<PostgresMapStore> a = openAs(url, "a");
  std::unique_ptr<PostgresMapStore> b = openAs(url, "b");
};

TEST(PostgresMapStore, TwoWritersOfOneChunkAreFusedByConfidence) {
  TwoWriters w;
  auto& [url, a, b] = w;
  a->write(batchOf({uniformChunk({2, -1}, 4, {1.0f, 0.5f, 1.f, 0.f}, 100.0)}));
  b->write(batchOf({uniformChunk({2, -1}, 4, {2.0f, 1.0f, 1.f, 3.f}, 200.0)}));
  for (MapStore* s : {static_cast<MapStore*>(a.get()), static_cast<MapStore*>(b.get())}) {
    const auto got = s->chunk({2, -1});
    ASSERT_TRUE(got);
    // (1.0 · 0.5 + 2.0 · 1.0) / 1.5; the more confident and the newer row's obstacles.
    EXPECT_NEAR(got->cells[5].height, 2.5 / 1.5, 1e-6);
    EXPECT_FLOAT_EQ(got->cells[5].confidence, 1.0f);
    EXPECT_FLOAT_EQ(got->cells[5].obstacles, 3.f);
    EXPECT_EQ(got->updated_s, 200.0);
  }
  EXPECT_EQ(a->extent().chunks, 1u);  // one chunk of the map, kept by two writers
  EXPECT_EQ(a->chunkKeys().size(), 1u);
  EXPECT_EQ(b->chunks({0, -5}, {5, 5}).size(), 1u);
}

TEST(PostgresMapStore, AWriterReWritingItsWindowReplacesItsRowAndCountsEveryWrite) {
  TwoWriters w;
  auto& [url, a, b] = w;
  b->write(batchOf({uniformChunk({0, 0}, 4, {2.0f, 0.5f, 1.f, 0.f})}));
  // Server a checkpoints the same live window ten times: its observations count once.
  const StoreBatch from_a = batchOf({uniformChunk({0, 0}, 4, {1.0f, 0.5f, 1.f, 0.f})});
  for (int i = 0; i < 10; ++i) a->write(from_a);
  EXPECT_NEAR(a->chunk({0, 0})->cells[0].height, 1.5, 1e-6);
  EXPECT_EQ(number(url, "SELECT count(*) FROM terrain_chunk"), 2);
  EXPECT_EQ(number(url, "SELECT sum(writes) FROM terrain_chunk"), 11);
  EXPECT_EQ(number(url, "SELECT writes FROM terrain_chunk WHERE writer = 'a'"), 10);
}

TEST(PostgresMapStore, AWriterThatDidNotObserveACellDoesNotPullItsHeight) {
  TwoWriters w;
  auto& [url, a, b] = w;
  a->write(batchOf({uniformChunk({0, 0}, 4, {0.3f, 0.8f, 1.f, 0.f})}));
  // b's window covered the chunk, no point fell there: its base plane
  b->write(batchOf({uniformChunk({0, 0}, 4, {-1.7f, 0.9f, 0.f, 0.f})}));
  const auto got = a->chunk({0, 0});
  EXPECT_FLOAT_EQ(got->cells[3].height, 0.3f);
  EXPECT_FLOAT_EQ(got->cells[3].confidence, 0.8f);
  EXPECT_FLOAT_EQ(got->cells[3].observed, 1.f);
}

TEST(PostgresMapStore, FourWritersAtOnceLoseNoUpdate) {
  const std::string url = test::PgCluster::shared().freshDatabase();
  {
    StoreBatch layout;
    layout.layout = layoutOf(8);
    openAs(url, "w0")->write(layout);
  }
  constexpr int kWriters = 4, kBatches = 15, kChunks = 12;
  std::atomic<int> failures{0};
  std::vector<std::thread> threads;
  for (int w = 0; w < kWriters; ++w)
    threads.emplace_back([&, w] {
      auto store = openAs(url, "w" + std::to_string(w));
      for (int i = 0; i < kBatches; ++i) {
        StoreBatch b;
        for (int k = 0; k < kChunks; ++k)  // every writer writes the same chunks
          b.chunks.push_back(
              uniformChunk({k, 0}, 8, {static_cast<float>(w), 1.f, 1.f, 0.f}, 1.0 + i));
        try {
          store->write(b);
        } catch (const StoreError&) {
          ++failures;
        }
      }
    });
  for (auto& t : threads) t.join();
  EXPECT_EQ(failures.load(), 0);
  EXPECT_EQ(number(url, "SELECT sum(writes) FROM terrain_chunk"), kWriters * kBatches * kChunks);
  EXPECT_EQ(number(url, "SELECT count(*) FROM terrain_chunk"), kWriters * kChunks);
  // Equal confidence: the mean of the four writers' heights (0 + 1 + 2 + 3) / 4.
  auto reader = openAs(url, "reader");
  for (const TerrainChunk& c : reader->chunks({0, 0}, {kChunks - 1, 0}))
    EXPECT_FLOAT_EQ(c.cells[7].height, 1.5f);
}

// A checkpoint's upserts go through libpq's pipeline in groups (64 rows per sync): a batch of
// several groups, a key twice in it (the later row wins, both writes counted), and a row the
// database refuses in a later group (the whole batch rolled back, the connection usable after).
TEST(PostgresMapStore, ABatchOfManyGroupsIsOneTransaction) {
  TwoWriters w;
  auto& [url, a, b] = w;
  std::vector<TerrainChunk> many;
  for (int k = 0; k < 300; ++k)
    many.push_back(uniformChunk({k, 0}, 4, {static_cast<float>(k), 0.5f, 1.f, 0.f}));
  many.push_back(uniformChunk({7, 0}, 4, {-3.f, 0.5f, 1.f, 0.f}));
  a->write(batchOf(many));
  EXPECT_EQ(number(url, "SELECT count(*) FROM terrain_chunk"), 300);
  EXPECT_EQ(number(url, "SELECT sum(writes) FROM terrain_chunk"), 301);
  EXPECT_FLOAT_EQ(b->chunk({7, 0})->cells[0].height, -3.f);
  EXPECT_FLOAT_EQ(b->chunk({299, 0})->cells[0].height, 299.f);
  // The blobs are LZ4-compressed (Debian's server has LZ4).
  EXPECT_EQ(test::PgCluster::value(url,
                                   "SELECT attcompression FROM pg_attribute WHERE attrelid = "
                                   "'terrain_chunk'::regclass AND attname = 'cells'"),
            "l");

  test::PgCluster::sql(url,
                       "ALTER TABLE terrain_chunk ADD CONSTRAINT below CHECK (cy = 0 OR cx < 250)");
  std::vector<TerrainChunk> refused;
  for (int k = 0; k < 300; ++k) refused.push_back(uniformChunk({k, 1}, 4, {1.f, 0.5f, 1.f, 0.f}));
  EXPECT_THROW(b->write(batchOf(refused)), StoreError);
  EXPECT_EQ(number(url, "SELECT count(*) FROM terrain_chunk WHERE cy = 1"), 0);
  refused.resize(200);
  b->write(batchOf(refused));
  EXPECT_EQ(number(url, "SELECT count(*) FROM terrain_chunk WHERE cy = 1"), 200);
}

std::string treeWith(const std::vector<std::pair<octomap::point3d, bool>>& voxels,
                     int repeats = 1) {
  octomap::OcTree tree(0.2);
  for (int r = 0; r < repeats; ++r)
    for (const auto& [p, occupied] : voxels) tree.updateNode(p, occupied);
  std::ostringstream out;
  tree.write(out);
  return out.str();
}

std::unique_ptr<octomap::OcTree> readTree(const std::string& blob) {
  std::istringstream in(blob);
  return std::unique_ptr<octomap::OcTree>(
      dynamic_cast<octomap::OcTree*>(octomap::AbstractOcTree::read(in)));
}

TEST(PostgresMapStore, RegionsOfTwoWritersMergeTheirVoxels) {
  TwoWriters w(4, false);
  auto& [url, a, b] = w;
  const octomap::point3d only_a(1.1f, 1.1f, 0.5f), only_b(3.1f, 2.1f, 0.7f), both(5.1f, 5.1f, 0.3f);
  ObstacleRegion ra;
  ra.key = {1, -2};
  ra.origin = {51.2, -102.4, 0.0};
  ra.octree = treeWith({{only_a, true}, {both, true}}, 5);  // a saw `both` occupied 5 times
  ObstacleRegion rb = ra;
  rb.octree = treeWith({{only_b, true}, {both, false}}, 1);  // b saw it free once
  const StoreBatch ba = batchOf({}, {ra});
  a->write(ba);
  b->write(batchOf({}, {rb}));
  const auto got = b->region({1, -2});
  ASSERT_TRUE(got);
  EXPECT_EQ(got->origin, ra.origin);
  auto tree = readTree(got->octree);
  ASSERT_TRUE(tree);
  for (const auto& p : {only_a, only_b, both}) {
    const octomap::OcTreeNode* n = tree->search(p);
    ASSERT_NE(n, nullptr) << p;
    EXPECT_TRUE(tree->isNodeOccupied(n)) << p;  // `both`: five hits outweigh one miss
  }
  // Re-writing a's region (its next checkpoint) changes nothing: no evidence counted twice.
  a->write(ba);
  auto again = readTree(b->region({1, -2})->octree);
  EXPECT_FLOAT_EQ(again->search(both)->getLogOdds(), tree->search(both)->getLogOdds());
  EXPECT_EQ(b->regionKeys().size(), 1u);
  EXPECT_EQ(b->regions({0, -3}, {2, 0}).size(), 1u);
}

TEST(PostgresMapStore, ASecondLayoutFromAnotherServerIsRefusedNamingBoth) {
  TwoWriters w(8);
  auto& [url, a, b] = w;
  StoreBatch lb;
  lb.layout = layoutOf(8, -61.0);
  lb.chunks = {uniformChunk({0, 0}, 8, {1.f, 1.f, 1.f, 0.f})};
  try {
    b->write(lb);
    FAIL() << "two layouts in one database";
  } catch (const StoreError& e) {
    EXPECT_EQ(e.kind(), StoreError::Kind::kSchema);
    EXPECT_NE(std::string(e.what()).find("-61"), std::string::npos) << e.what();
  }
  EXPECT_EQ(a->extent().chunks, 0u);  // the failed batch left nothing
  EXPECT_EQ(*b->layout(), layoutOf(8));
  lb.layout = layoutOf(8);  // the same layout is confirmed, not refused
  b->write(lb);
  EXPECT_EQ(b->extent().chunks, 1u);  // kept by b's own commit
  // a learns other servers' keys from its next listing (the keeper lists them every interval).
  EXPECT_EQ(a->extent().chunks, 0u);
  EXPECT_EQ(a->chunkKeys().size(), 1u);
  EXPECT_EQ(a->extent().chunks, 1u);
}

TEST(PostgresMapStore, AnOlderOrNewerSchemaStopsTheOpenNamingTheDatabaseAndBothVersions) {
  for (int version : {MapStore::kSchemaVersion - 1, MapStore::kSchemaVersion + 1}) {
    const std::string url = test::PgCluster::shared().freshDatabase();
    {
      auto s = openAs(url, "a");
      StoreBatch b;
      b.layout = layoutOf(4);
      b.chunks = {uniformChunk({0, 0}, 4, {1.f, 1.f, 1.f, 0.f})};
      s->write(b);
    }
    test::PgCluster::sql(url, "UPDATE terragrid_schema SET version = " + std::to_string(version));
    const std::string db = url.substr(url.find("///") + 3, url.find('?') - url.find("///") - 3);
    try {
      openAs(url, "a");
      FAIL() << "opened schema " << version;
    } catch (const StoreError& e) {
      EXPECT_EQ(e.kind(), StoreError::Kind::kSchema);
      const std::string m = e.what();
      EXPECT_NE(m.find(db), std::string::npos) << m;
      EXPECT_NE(m.find("schema version " + std::to_string(version)), std::string::npos) << m;
      EXPECT_NE(m.find("version " + std::to_string(MapStore::kSchemaVersion)), std::string::npos)
          << m;
      EXPECT_NE(m.find(version < MapStore::kSchemaVersion ? "older" : "newer"), std::string::npos)
          << m;
    }
    test::PgCluster::sql(
        url, "UPDATE terragrid_schema SET version = " + std::to_string(MapStore::kSchemaVersion));
    EXPECT_TRUE(openAs(url, "a")->chunk({0, 0}));  // nothing was wiped
  }
}

TEST(PostgresMapStore, ADatabaseWithOtherTablesOfTheseNamesIsRefused) {
  const std::string url = test::PgCluster::shared().freshDatabase();
  test::PgCluster::sql(url,
                       "CREATE TABLE terrain_chunk(x integer); INSERT INTO terrain_chunk "
                       "VALUES (7)");
  EXPECT_THROW(openAs(url, "a"), StoreError);
  EXPECT_EQ(number(url, "SELECT x FROM terrain_chunk"), 7);
}

TEST(PostgresMapStore, AnUnreachableDatabaseOrABadUrlIsAClearOpenError) {
  const std::string missing = test::PgCluster::shared().url("no_such_database");
  try {
    openAs(missing, "a");
    FAIL();
  } catch (const StoreError& e) {
    EXPECT_EQ(e.kind(), StoreError::Kind::kOpen);
    EXPECT_NE(std::string(e.what()).find("no_such_database"), std::string::npos) << e.what();
  }
  EXPECT_THROW(openAs("postgresql://[::1", "a"), StoreError);
  EXPECT_THROW(openAs(test::PgCluster::shared().url(), ""), StoreError);
  // The password never shows in messages.
  try {
    openAs("postgresql://u:secret@127.0.0.1:1/db?connect_timeout=2", "a");
    FAIL();
  } catch (const StoreError& e) {
    EXPECT_EQ(std::string(e.what()).find("secret"), std::string::npos) << e.what();
  }
}

// The database stopped (pg_ctl stop) and started again: writes and reads fail while it is away,
// change nothing, and work again once it is back, on the same store object.
TEST(PostgresMapStore, TheDatabaseGoingAwayFailsCallsAndItsReturnIsUsedAgain) {
  test::PgCluster own;
  const std::string url = own.freshDatabase();
  auto s = openAs(url, "a");
  StoreBatch b;
  b.layout = layoutOf(4);
  b.chunks = {uniformChunk({0, 0}, 4, {1.f, 1.f, 1.f, 0.f})};
  s->write(b);
  ASSERT_TRUE(own.pause());
  StoreBatch later;
  later.chunks = {uniformChunk({1, 0}, 4, {2.f, 1.f, 1.f, 0.f})};
  EXPECT_THROW(s->write(later), StoreError);
  EXPECT_THROW(s->chunk({0, 0}), StoreError);
  EXPECT_THROW(s->write(later), StoreError);  // at once (no connect storm), still failing
  ASSERT_TRUE(own.resume());
  bool written = false;
  for (int i = 0; i < 40 && !written; ++i) {  // the next attempt after the 1 s back-off
    try {
      s->write(later);
      written = true;
    } catch (const StoreError&) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  }
  EXPECT_TRUE(written);
  // The read connection retries on its own 1 s back-off after its failed call above.
  StoreExtent e;
  for (int i = 0; i < 40; ++i) {
    try {
      e = s->extent();
      break;
    } catch (const StoreError&) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  }
  EXPECT_EQ(e.chunks, 2u);
  EXPECT_FLOAT_EQ(s->chunk({0, 0})->cells[0].height, 1.f);
}

TEST(WriterFusion, IsIdempotentCommutativeAndDeterministic) {
  auto cell = [](float h, float c) { return TerrainCell{h, c, 1.f, 0.f}; };
  const WriterChunk x{"x", uniformChunk({0, 0}, 4, cell(0.1f, 0.3f))};
  const WriterChunk y{"y", uniformChunk({0, 0}, 4, cell(0.7f, 0.9f))};
  const WriterChunk z{"z", uniformChunk({0, 0}, 4, cell(-0.2f, 0.6f))};
  const TerrainChunk xyz = fuseWriterChunks({x, y, z});
  const TerrainChunk zyx = fuseWriterChunks({z, y, x});
  EXPECT_EQ(std::memcmp(xyz.cells.data(), zyx.cells.data(), xyz.cells.size() * sizeof(TerrainCell)),
            0);
  // A writer holding a copy of the fused value changes nothing beyond its weight's direction:
  // fusing a value with itself gives the value.
  const WriterChunk copy{"w", xyz};
  const TerrainChunk self = fuseWriterChunks({copy, WriterChunk{"v", xyz}});
  EXPECT_FLOAT_EQ(self.cells[0].height, xyz.cells[0].height);
  EXPECT_FLOAT_EQ(self.cells[0].confidence, xyz.cells[0].confidence);
}

}  // namespace
}  // namespace terragrid::store
