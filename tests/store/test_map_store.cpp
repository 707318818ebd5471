// The MapStore contract (store/include/terragrid/store/map_store.hpp), run against every backend
// (typed tests: a backend adds a Backend struct to `Backends`), then what only SQLite's file
// can show: a damaged file, another schema, a second server, a full disk.
#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <random>
#include <thread>
#include <type_traits>

#include "pg_test_cluster.hpp"
#include "temp_dir.hpp"
#include "terragrid/store/map_store.hpp"
#include "terragrid/store/sqlite_map_store.hpp"
#include "terragrid/store/sqlite_memory.hpp"

namespace terragrid::store {
namespace {

namespace fs = std::filesystem;

struct TempDir : test::TempDir {
  TempDir() : test::TempDir("terragrid_store") {}
};

struct SqliteBackend {
  static std::unique_ptr<MapStore> open(const std::string& dir) {
    StoreOptions o;
    o.backend = "sqlite";
    o.path = dir + "/map.sqlite";
    return openMapStore(o);
  }
};

// A database of its own per test folder (the contract reopens a store by its folder).
struct PostgresBackend {
  static std::unique_ptr<MapStore> open(const std::string& dir) {
    static std::map<std::string, std::string> databases;
    auto& url = databases[dir];
    if (url.empty()) url = test::PgCluster::shared().freshDatabase();
    StoreOptions o;
    o.backend = "postgresql";
    o.url = url;
    o.writer = "contract";
    return openMapStore(o);
  }
};

MapLayout testLayout(int n = 8) {
  MapLayout l;
  l.lattice.corner = {-60.165, 12.5};
  l.lattice.resolution = 0.33000001311302185;
  l.chunk_cells = n;
  l.region_size_m = 51.2;
  l.octree_resolution_m = 0.2;
  return l;
}

TerrainChunk testChunk(ChunkKey key, int n, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-5.f, 5.f);
  TerrainChunk c;
  c.key = key;
  c.updated_s = 1.7e9 + seed;
  c.cells.resize(static_cast<std::size_t>(n) * n);
  for (TerrainCell& cell : c.cells)
    cell = {u(rng), std::abs(u(rng)) / 5.f, 1.f, std::floor(u(rng) + 5)};
  c.cells[0].height = std::numeric_limits<float>::quiet_NaN();  // stored bit for bit
  return c;
}

ObstacleRegion testRegion(RegionKey key, std::size_t bytes) {
  ObstacleRegion r;
  r.key = key;
  r.updated_s = 1.7e9;
  r.origin = {key.rx * 51.2, key.ry * 51.2, 0.0};
  r.octree.resize(bytes);
  for (std::size_t i = 0; i < bytes; ++i) r.octree[i] = static_cast<char>(i * 7 + key.rx);
  return r;
}

bool sameBits(const std::vector<TerrainCell>& a, const std::vector<TerrainCell>& b) {
  return a.size() == b.size() &&
         std::memcmp(a.data(), b.data(), a.size() * sizeof(TerrainCell)) == 0;
}

template <typename Backend>
class MapStoreContract : public ::testing::Test {
 protected:
  std::unique_ptr<MapStore> open() { return Backend::open(dir_.path()); }
  TempDir dir_;
};

using Backends = ::testing::Types<SqliteBackend, PostgresBackend>;
TYPED_TEST_SUITE(MapStoreContract, Backends);

TYPED_TEST(MapStoreContract, NewStoreIsEmptyWithItsSchemaVersion) {
  auto store = this->open();
  EXPECT_EQ(store->schemaVersion(), MapStore::kSchemaVersion);
  EXPECT_FALSE(store->layout());
  const StoreExtent e = store->extent();
  EXPECT_EQ(e.chunks, 0u);
  EXPECT_EQ(e.regions, 0u);
  EXPECT_FALSE(store->chunk({0, 0}));
  EXPECT_FALSE(store->region({0, 0}));
  EXPECT_TRUE(store->regionKeys().empty());
}

TYPED_TEST(MapStoreContract, ChunksAndRegionsComeBackBitForBit) {
  auto store = this->open();
  StoreBatch b;
  b.layout = testLayout();
  b.chunks = {testChunk({-3, 7}, 8, 1), testChunk({0, 0}, 8, 2), testChunk({5, -2}, 8, 3)};
  b.regions = {testRegion({-1, 2}, 1000), testRegion({4, 4}, 70000)};
  store->write(b);
  ASSERT_TRUE(store->layout());
  EXPECT_EQ(*store->layout(), testLayout());
  for (const TerrainChunk& c : b.chunks) {
    const auto got = store->chunk(c.key);
    ASSERT_TRUE(got);
    EXPECT_TRUE(sameBits(got->cells, c.cells));
    EXPECT_EQ(got->updated_s, c.updated_s);
  }
  for (const ObstacleRegion& r : b.regions) {
    const auto got = store->region(r.key);
    ASSERT_TRUE(got);
    EXPECT_EQ(got->octree, r.octree);
    EXPECT_EQ(got->origin, r.origin);
  }
  const StoreExtent e = store->extent();
  EXPECT_EQ(e.chunks, 3u);
  EXPECT_EQ(e.chunk_min, (ChunkKey{-3, -2}));
  EXPECT_EQ(e.chunk_max, (ChunkKey{5, 7}));
  EXPECT_EQ(e.regions, 2u);
  EXPECT_EQ(e.region_min, (RegionKey{-1, 2}));
  EXPECT_EQ(e.region_max, (RegionKey{4, 4}));
  EXPECT_GT(e.bytes, 0u);
}

// Regions made while the transaction writes (RegionSource, the checkpoint's live regions): each
// source fills the backend's one buffer, cleared in between (a large region then a smaller one
// leaves none of the large one's tail), or lends bytes of its own; an empty one writes nothing.
// Stored as the same regions in `regions` would be. Fails when the buffer is not cleared between
// sources, when a lent or filled source is skipped, or when an empty one is written.
TYPED_TEST(MapStoreContract, RegionSourcesAreWrittenOneAtATimeAsTheirBytes) {
  auto store = this->open();
  const ObstacleRegion big = testRegion({2, 3}, 90000), small = testRegion({-4, 1}, 700),
                       lent = testRegion({0, -5}, 3000);
  StoreBatch b;
  b.layout = testLayout();
  b.regions = {testRegion({7, 7}, 50)};
  std::vector<std::size_t> sizes_seen;
  auto filling = [&](const ObstacleRegion& r) {
    return RegionSource{r.key, r.updated_s, r.origin,
                        [&, r](std::string& buffer) -> const std::string& {
                          sizes_seen.push_back(buffer.size());
                          buffer.append(r.octree);
                          return buffer;
                        }};
  };
  b.region_sources.push_back(filling(big));
  b.region_sources.push_back(filling(small));
  b.region_sources.push_back({lent.key, lent.updated_s, lent.origin,
                              [&](std::string&) -> const std::string& { return lent.octree; }});
  b.region_sources.push_back(
      {{9, 9}, 1.0, Eigen::Vector3d::Zero(), [](std::string& buffer) -> const std::string& {
         return buffer;
       }});
  store->write(b);
  EXPECT_EQ(sizes_seen, (std::vector<std::size_t>{0, 0}));  // each filled from empty
  for (const ObstacleRegion* r :
       std::vector<const ObstacleRegion*>{&big, &small, &lent, &b.regions[0]}) {
    const auto got = store->region(r->key);
    ASSERT_TRUE(got);
    EXPECT_EQ(got->octree, r->octree);
    EXPECT_EQ(got->origin, r->origin);
    EXPECT_EQ(got->updated_s, r->updated_s);
  }
  EXPECT_FALSE(store->region({9, 9}));
  EXPECT_EQ(store->extent().regions, 4u);
  EXPECT_EQ(store->regionKeys().size(), 4u);
}

// A source that streams (RegionSource::stream, the checkpoint's live regions) is stored as its
// pieces make it, wherever they land (the first bytes patched last), a new row and an update; one
// whose stream declines is written from its bytes; one whose stream gives nothing writes
// nothing. SQLite takes the pieces and never asks the bytes of a source that streamed;
// PostgreSQL asks every source's bytes. Fails when a patch of earlier bytes is lost, when a
// declining stream's bytes are skipped, or when an empty stream writes a row.
TYPED_TEST(MapStoreContract, StreamedRegionSourcesAreStoredAsTheirPieces) {
  auto store = this->open();
  const bool pieces = std::is_same_v<TypeParam, SqliteBackend>;
  const ObstacleRegion big = testRegion({2, 3}, 90001), small = testRegion({-4, 1}, 700),
                       again = testRegion({2, 3}, 5000);
  int bytes_asked = 0;
  auto streaming = [&](const ObstacleRegion& r) {
    RegionSource src{r.key, r.updated_s, r.origin, [&, r](std::string& b) -> const std::string& {
                       ++bytes_asked;
                       b = r.octree;
                       return b;
                     }};
    src.stream = [r](RegionFileSink& sink) {
      sink.begin(r.octree.size());
      const std::size_t piece = 997;
      for (std::size_t at = 4; at < r.octree.size(); at += piece)
        sink.write(at, r.octree.data() + at, std::min(piece, r.octree.size() - at));
      sink.write(0, r.octree.data(), 4);  // a value known last, at the file's start
      return true;
    };
    return src;
  };
  StoreBatch b;
  b.layout = testLayout();
  b.region_sources.push_back(streaming(big));
  RegionSource declines{small.key, small.updated_s, small.origin,
                        [&](std::string&) -> const std::string& { return small.octree; }};
  declines.stream = [](RegionFileSink&) { return false; };
  b.region_sources.push_back(declines);
  RegionSource nothing{
      {9, 9}, 1.0, Eigen::Vector3d::Zero(), [](std::string& buffer) -> const std::string& {
        return buffer;
      }};
  nothing.stream = [](RegionFileSink&) { return true; };
  b.region_sources.push_back(nothing);
  store->write(b);
  EXPECT_EQ(bytes_asked, pieces ? 0 : 1);
  for (const ObstacleRegion* r : {&big, &small}) {
    const auto got = store->region(r->key);
    ASSERT_TRUE(got);
    EXPECT_TRUE(got->octree == r->octree) << r->key.rx;
    EXPECT_EQ(got->origin, r->origin);
    EXPECT_EQ(got->updated_s, r->updated_s);
  }
  EXPECT_FALSE(store->region({9, 9}));
  EXPECT_EQ(store->extent().regions, 2u);
  StoreBatch c;  // the same row again, smaller
  c.region_sources.push_back(streaming(again));
  store->write(c);
  EXPECT_TRUE(store->region(again.key)->octree == again.octree);
  EXPECT_EQ(store->extent().regions, 2u);
}

// Chunk sources (the checkpoint's dirty chunks, encoded one at a time while the transaction
// writes): each is asked with an empty blob, written as the chunk of `chunks` it encodes would
// be (a new row, an update, another vehicle's row at a key), one that returns false writes
// nothing, and one of the wrong size fails the write, which then changes nothing.
TYPED_TEST(MapStoreContract, ChunkSourcesAreWrittenOneAtATimeAsTheirCells) {
  auto store = this->open();
  StoreBatch a;
  a.layout = testLayout();
  a.chunks = {testChunk({1, 1}, 8, 1)};
  store->write(a);
  const TerrainChunk plain = testChunk({0, 0}, 8, 2), updated = testChunk({1, 1}, 8, 3),
                     fresh = testChunk({2, -3}, 8, 4);
  TerrainChunk car = testChunk({2, -3}, 8, 5);
  car.vehicle = "car";
  std::vector<std::size_t> sizes_seen;
  auto source = [&](const TerrainChunk& c) {
    return ChunkSource{c.key, c.vehicle, [&, c](std::string& blob, double& updated_s) {
                         sizes_seen.push_back(blob.size());
                         encodeChunkCellsInto(c.cells, blob);
                         updated_s = c.updated_s;
                         return true;
                       }};
  };
  StoreBatch b;
  b.chunks = {plain};
  b.chunk_sources = {source(updated), source(fresh), source(car)};
  b.chunk_sources.push_back({{5, 5}, "", [&](std::string& blob, double&) {
                               sizes_seen.push_back(blob.size());
                               return false;  // gone since it was listed
                             }});
  store->write(b);
  EXPECT_EQ(sizes_seen, (std::vector<std::size_t>{0, 0, 0, 0}));  // each from an empty blob
  for (const TerrainChunk* c : {&plain, &updated, &fresh}) {
    const auto got = store->ownChunk(c->key, "");
    ASSERT_TRUE(got);
    EXPECT_TRUE(sameBits(got->cells, c->cells));
    EXPECT_EQ(got->updated_s, c->updated_s);
  }
  const auto got_car = store->ownChunk(car.key, "car");
  ASSERT_TRUE(got_car);
  EXPECT_TRUE(sameBits(got_car->cells, car.cells));
  EXPECT_FALSE(store->chunk({5, 5}));
  EXPECT_EQ(store->extent().chunks, 3u);  // (1, 1), (0, 0), (2, -3): two rows at the last
  EXPECT_EQ(store->chunkKeys().size(), 3u);

  StoreBatch bad;
  bad.chunk_sources = {source(testChunk({7, 7}, 8, 6)),
                       ChunkSource{{8, 8}, "", [](std::string& blob, double&) {
                                     blob.assign(100, '\0');  // not 8 × 8 cells
                                     return true;
                                   }}};
  EXPECT_THROW(store->write(bad), StoreError);
  EXPECT_FALSE(store->chunk({7, 7}));
  EXPECT_FALSE(store->chunk({8, 8}));
  EXPECT_EQ(store->extent().chunks, 3u);
}

TYPED_TEST(MapStoreContract, BoxQueriesReturnExactlyTheKeysInside) {
  auto store = this->open();
  StoreBatch b;
  b.layout = testLayout(4);
  for (int x = -3; x <= 3; ++x)
    for (int y = -3; y <= 3; ++y) b.chunks.push_back(testChunk({x, y}, 4, 100 + x * 10 + y));
  for (int x = -2; x <= 2; ++x) b.regions.push_back(testRegion({x, -x}, 10));
  store->write(b);
  const auto got = store->chunks({-1, 0}, {2, 1});
  EXPECT_EQ(got.size(), 8u);
  for (const TerrainChunk& c : got) {
    EXPECT_TRUE(c.key.cx >= -1 && c.key.cx <= 2 && c.key.cy >= 0 && c.key.cy <= 1);
    EXPECT_TRUE(sameBits(c.cells, testChunk(c.key, 4, 100 + c.key.cx * 10 + c.key.cy).cells));
  }
  EXPECT_EQ(store->regions({-2, -2}, {0, 2}).size(), 3u);
  EXPECT_EQ(store->regionKeys().size(), 5u);
  EXPECT_EQ(store->chunkKeys().size(), 49u);
}

TYPED_TEST(MapStoreContract, AWriteReplacesTheStoredChunkAndRegion) {
  auto store = this->open();
  StoreBatch a;
  a.layout = testLayout();
  a.chunks = {testChunk({1, 1}, 8, 1)};
  a.regions = {testRegion({1, 1}, 100)};
  store->write(a);
  StoreBatch b;
  b.chunks = {testChunk({1, 1}, 8, 9)};
  b.regions = {testRegion({1, 1}, 5)};
  store->write(b);
  EXPECT_TRUE(sameBits(store->chunk({1, 1})->cells, b.chunks[0].cells));
  EXPECT_EQ(store->region({1, 1})->octree.size(), 5u);
  EXPECT_EQ(store->extent().chunks, 1u);
}

TYPED_TEST(MapStoreContract, AFailedBatchLeavesNothingOfItself) {
  auto store = this->open();
  StoreBatch a;
  a.layout = testLayout();
  a.chunks = {testChunk({0, 0}, 8, 1)};
  store->write(a);
  StoreBatch bad;
  bad.chunks = {testChunk({0, 0}, 8, 2), testChunk({1, 0}, 8, 3), testChunk({2, 0}, 5, 4)};
  bad.regions = {testRegion({0, 0}, 10)};
  EXPECT_THROW(store->write(bad), StoreError);
  EXPECT_TRUE(sameBits(store->chunk({0, 0})->cells, a.chunks[0].cells));
  EXPECT_FALSE(store->chunk({1, 0}));
  EXPECT_FALSE(store->region({0, 0}));
  // And the store still takes the next batch.
  StoreBatch good;
  good.chunks = {testChunk({1, 0}, 8, 3)};
  store->write(good);
  EXPECT_TRUE(store->chunk({1, 0}));
}

TYPED_TEST(MapStoreContract, AChunkNeedsALayoutFirst) {
  auto store = this->open();
  StoreBatch b;
  b.chunks = {testChunk({0, 0}, 8, 1)};
  EXPECT_THROW(store->write(b), StoreError);
  EXPECT_EQ(store->extent().chunks, 0u);
}

TYPED_TEST(MapStoreContract, EverythingIsThereAfterReopening) {
  StoreBatch b;
  b.layout = testLayout();
  b.chunks = {testChunk({2, 3}, 8, 5)};
  b.regions = {testRegion({7, -7}, 300)};
  this->open()->write(b);
  auto store = this->open();
  ASSERT_TRUE(store->layout());
  EXPECT_EQ(*store->layout(), testLayout());
  EXPECT_TRUE(sameBits(store->chunk({2, 3})->cells, b.chunks[0].cells));
  EXPECT_EQ(store->region({7, -7})->octree, b.regions[0].octree);
}

TYPED_TEST(MapStoreContract, ClearDropsChunksRegionsAndLayout) {
  auto store = this->open();
  StoreBatch b;
  b.layout = testLayout();
  b.chunks = {testChunk({2, 3}, 8, 5)};
  b.regions = {testRegion({7, -7}, 300)};
  store->write(b);
  store->clear();
  EXPECT_FALSE(store->layout());
  EXPECT_EQ(store->extent().chunks, 0u);
  EXPECT_EQ(store->extent().regions, 0u);
  StoreBatch again;
  again.layout = testLayout(4);  // a new layout after a clear
  again.chunks = {testChunk({0, 0}, 4, 1)};
  store->write(again);
  EXPECT_EQ(store->layout()->chunk_cells, 4);
}

// The extent follows every batch (new keys, re-written keys, deleted regions) and after
// reopening is the same as what the batches made it; a deleted region is gone.
TYPED_TEST(MapStoreContract, TheExtentFollowsWritesAndDeletedRegions) {
  auto store = this->open();
  auto expectExtent = [&](MapStore& s, std::size_t chunks, ChunkKey lo, ChunkKey hi,
                          std::size_t regions, RegionKey rlo, RegionKey rhi) {
    const StoreExtent e = s.extent();
    EXPECT_EQ(e.chunks, chunks);
    EXPECT_EQ(e.regions, regions);
    if (chunks > 0) {
      EXPECT_EQ(e.chunk_min, lo);
      EXPECT_EQ(e.chunk_max, hi);
    }
    if (regions > 0) {
      EXPECT_EQ(e.region_min, rlo);
      EXPECT_EQ(e.region_max, rhi);
    }
  };
  StoreBatch b;
  b.layout = testLayout();
  b.chunks = {testChunk({2, 3}, 8, 1), testChunk({-4, 9}, 8, 2)};
  b.regions = {testRegion({1, 1}, 50), testRegion({-3, 5}, 60), testRegion({8, -2}, 70)};
  store->write(b);
  expectExtent(*store, 2, {-4, 3}, {2, 9}, 3, {-3, -2}, {8, 5});
  StoreBatch again;  // re-written keys count once; one new chunk widens the range
  again.chunks = {testChunk({2, 3}, 8, 3), testChunk({5, -1}, 8, 4)};
  again.regions = {testRegion({1, 1}, 55)};
  store->write(again);
  expectExtent(*store, 3, {-4, -1}, {5, 9}, 3, {-3, -2}, {8, 5});
  StoreBatch cleared;  // the region at the range's edge is deleted: the range shrinks
  cleared.deleted_regions = {{8, -2}};
  EXPECT_FALSE(cleared.empty());
  store->write(cleared);
  EXPECT_FALSE(store->region({8, -2}));
  EXPECT_TRUE(store->region({1, 1}));
  expectExtent(*store, 3, {-4, -1}, {5, 9}, 2, {-3, 1}, {1, 5});
  store.reset();
  auto reopened = this->open();
  expectExtent(*reopened, 3, {-4, -1}, {5, 9}, 2, {-3, 1}, {1, 5});
  EXPECT_EQ(reopened->regionKeys().size(), 2u);
}

// One row per vehicle (schema 2): two vehicles' rows of one key stay apart (each reads its own
// back bit for bit), readers get them fused by the grid's rule, and the key is one chunk of the
// map in the extent, also when the second vehicle's row comes in a later batch.
TYPED_TEST(MapStoreContract, EachVehicleKeepsItsOwnRowAndReadersGetThemFused) {
  auto store = this->open();
  StoreBatch b;
  b.layout = testLayout(4);
  TerrainChunk a = testChunk({1, 2}, 4, 5), c = testChunk({1, 2}, 4, 6);
  for (TerrainCell& cell : a.cells) cell = {1.0f, 0.25f, 1.f, 0.f};
  for (TerrainCell& cell : c.cells) cell = {2.0f, 0.75f, 1.f, 0.f};
  c.cells[3].observed = 0.f;  // seen by `a` alone: a's cell as it is
  c.vehicle = "bravo";
  b.chunks = {a};
  store->write(b);
  EXPECT_EQ(store->extent().chunks, 1u);
  StoreBatch later;
  later.chunks = {c};
  store->write(later);
  EXPECT_EQ(store->extent().chunks, 1u);  // a second row, not a second chunk
  EXPECT_EQ(store->chunkKeys().size(), 1u);
  const auto own_a = store->ownChunk({1, 2}, ""), own_c = store->ownChunk({1, 2}, "bravo");
  ASSERT_TRUE(own_a && own_c);
  EXPECT_TRUE(sameBits(own_a->cells, a.cells));
  EXPECT_TRUE(sameBits(own_c->cells, c.cells));
  EXPECT_FALSE(store->ownChunk({1, 2}, "charlie"));
  const auto rows = store->chunkRows({1, 2});
  ASSERT_EQ(rows.size(), 2u);
  EXPECT_NE(rows[0].writer, rows[1].writer);
  for (const WriterChunk& r : rows)
    EXPECT_TRUE(r.writer == store->rowName("") || r.writer == store->rowName("bravo")) << r.writer;
  const auto fused = store->chunk({1, 2});
  ASSERT_TRUE(fused);
  // Height weighted by confidence (0.25·1 + 0.75·2) / 1.0, confidence the larger.
  EXPECT_FLOAT_EQ(fused->cells[0].height, 1.75f);
  EXPECT_FLOAT_EQ(fused->cells[0].confidence, 0.75f);
  EXPECT_FLOAT_EQ(fused->cells[3].height, 1.0f);
  EXPECT_FLOAT_EQ(fused->cells[3].confidence, 0.25f);
  const auto box = store->chunks({0, 0}, {3, 3});
  ASSERT_EQ(box.size(), 1u);
  EXPECT_TRUE(sameBits(box[0].cells, fused->cells));
  // A vehicle re-writing its row replaces it: the fused value moves with it, nothing doubles.
  for (TerrainCell& cell : c.cells) cell.height = 3.0f;
  store->write(later = StoreBatch{std::nullopt, {c}, {}, {}, {}, {}});
  EXPECT_FLOAT_EQ(store->chunk({1, 2})->cells[0].height, 0.25f * 1.0f + 0.75f * 3.0f);
  EXPECT_EQ(store->chunkRows({1, 2}).size(), 2u);
}

TYPED_TEST(MapStoreContract, AReaderSeesCommittedBatchesWhileAnotherThreadWrites) {
  auto store = this->open();
  StoreBatch first;
  first.layout = testLayout(4);
  store->write(first);
  std::atomic<bool> done{false};
  std::atomic<int> bad{0};
  std::thread reader([&] {
    // Every batch writes chunks (0..9, 0) with the same seed: a reader sees all ten of one
    // batch or none, never a mixture.
    for (int i = 0; i < 2000 && !done; ++i) {
      const auto got = store->chunks({0, 0}, {9, 0});
      if (got.empty()) continue;
      if (got.size() != 10) ++bad;
      for (const TerrainChunk& c : got)
        if (c.updated_s != got[0].updated_s) ++bad;
    }
  });
  for (std::uint32_t s = 0; s < 30; ++s) {
    StoreBatch b;
    for (int x = 0; x < 10; ++x) b.chunks.push_back(testChunk({x, 0}, 4, s));
    store->write(b);
  }
  done = true;
  reader.join();
  EXPECT_EQ(bad.load(), 0);
}

// ---- SQLite's file -----------------------------------------------------------------------------

TEST(SqliteMapStore, ADamagedFileStopsTheOpenAndIsLeftAsItWas) {
  TempDir dir;
  const std::string path = dir.path() + "/map.sqlite";
  {
    std::ofstream f(path, std::ios::binary);
    for (int i = 0; i < 4096; ++i) f.put(static_cast<char>(i * 31));
  }
  const auto before = fs::file_size(path);
  try {
    SqliteMapStore store(path);
    FAIL() << "opened a damaged file";
  } catch (const StoreError& e) {
    EXPECT_EQ(e.kind(), StoreError::Kind::kCorrupt) << e.what();
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
  EXPECT_EQ(fs::file_size(path), before);
}

TEST(SqliteMapStore, ADamagedPageInsideAStoreIsAnError) {
  TempDir dir;
  const std::string path = dir.path() + "/map.sqlite";
  {
    SqliteMapStore store(path);
    StoreBatch b;
    b.layout = testLayout();
    for (int x = 0; x < 50; ++x) b.chunks.push_back(testChunk({x, 0}, 8, x));
    store.write(b);
  }
  // Overwrite the second page (the first page of the schema tree's children) with noise.
  {
    std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(4096);
    for (int i = 0; i < 4096; ++i) f.put(static_cast<char>(0xA5));
  }
  try {
    SqliteMapStore store(path);
    // Opening may pass (the header is fine): reading the damaged tables must not.
    store.chunks({0, 0}, {49, 0});
    store.extent();
    FAIL() << "read a damaged store without an error";
  } catch (const StoreError& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
}

// Between checkpoints the writer keeps no pages: SQLite's default cache (2000 KiB a connection)
// kept what the last write left in it until the next one, beside the readers' caches.
TEST(SqliteMapStore, TheWriterKeepsNoPagesBetweenWrites) {
  TempDir dir;
  SqliteMapStore store(dir.path() + "/map.sqlite");
  store.extent();
  const std::int64_t opened = sqliteMemory().used_bytes;
  for (int round = 0; round < 2; ++round) {
    StoreBatch b;
    if (round == 0) b.layout = testLayout(32);
    for (int x = 0; x < 60; ++x) b.chunks.push_back(testChunk({x, round}, 32, x + 100 * round));
    for (int x = 0; x < 8; ++x) b.regions.push_back(testRegion({x, round}, 300000));
    store.write(b);
    // What is left is the writer's statements and lookaside, not 120 chunks and 16 regions.
    EXPECT_LT(sqliteMemory().used_bytes - opened, 256 * 1024) << "after write " << round;
  }
  EXPECT_EQ(store.region({3, 1})->octree, testRegion({3, 1}, 300000).octree);
  EXPECT_EQ(store.chunks({0, 0}, {59, 1}).size(), 120u);
}

// The writer holds no copy of a region's file while it writes it: SQLite's heap at its highest
// during a write of 4 MB regions (inserted, then updated, lent as sources and as regions) stays
// below one region's bytes above what it held before (a bound blob is copied whole into the row's
// record: ~4 MB more). The rows read back equal.
TEST(SqliteMapStore, TheWriterHoldsNoCopyOfARegionsBytes) {
  TempDir dir;
  SqliteMapStore store(dir.path() + "/map.sqlite");
  store.extent();
  const std::size_t bytes = 4u << 20;
  for (int round = 0; round < 2; ++round) {
    std::vector<ObstacleRegion> sources;
    for (int x = 0; x < 3; ++x) sources.push_back(testRegion({x, 0}, bytes + round));
    StoreBatch b;
    if (round == 0) b.layout = testLayout(32);
    b.regions.push_back(testRegion({9, 9}, bytes));
    for (const ObstacleRegion& r : sources)
      b.region_sources.push_back({r.key, r.updated_s, r.origin,
                                  [&r](std::string&) -> const std::string& { return r.octree; }});
    sqlite3_int64 used = 0, highest = 0;
    sqlite3_status64(SQLITE_STATUS_MEMORY_USED, &used, &highest, 1);  // the highest from here
    const std::int64_t before = used;
    store.write(b);
    sqlite3_status64(SQLITE_STATUS_MEMORY_USED, &used, &highest, 0);
    EXPECT_LT(highest - before, static_cast<std::int64_t>(bytes)) << "round " << round;
    for (const ObstacleRegion& r : sources) EXPECT_TRUE(store.region(r.key)->octree == r.octree);
  }
  EXPECT_TRUE(store.region({9, 9})->octree == testRegion({9, 9}, bytes).octree);
}

// A region streamed into its row (RegionSource::stream) in pieces passes through the writer's
// small cache (256 KiB): SQLite's highest heap during the write stays within 1 MiB of what it held
// before, for 4 MB regions inserted and updated, where a region's bytes written at once went
// through SQLite's default cache (2000 KiB, full). Fails with the default cache, or when the
// pieces are gathered into one write.
TEST(SqliteMapStore, AStreamedRegionPassesThroughASmallCache) {
  TempDir dir;
  SqliteMapStore store(dir.path() + "/map.sqlite");
  store.extent();
  const std::size_t bytes = 4u << 20;
  for (int round = 0; round < 2; ++round) {
    std::vector<ObstacleRegion> regions;
    for (int x = 0; x < 3; ++x) regions.push_back(testRegion({x, 0}, bytes + round));
    StoreBatch b;
    if (round == 0) b.layout = testLayout(32);
    for (const ObstacleRegion& r : regions) {
      RegionSource src{r.key, r.updated_s, r.origin,
                       [](std::string& buffer) -> const std::string& { return buffer; }};
      src.stream = [&r](RegionFileSink& sink) {
        sink.begin(r.octree.size());
        for (std::size_t at = 0; at < r.octree.size(); at += 65536)
          sink.write(at, r.octree.data() + at, std::min<std::size_t>(65536, r.octree.size() - at));
        return true;
      };
      b.region_sources.push_back(std::move(src));
    }
    sqlite3_int64 used = 0, highest = 0;
    sqlite3_status64(SQLITE_STATUS_MEMORY_USED, &used, &highest, 1);  // the highest from here
    const std::int64_t before = used;
    store.write(b);
    sqlite3_status64(SQLITE_STATUS_MEMORY_USED, &used, &highest, 0);
    EXPECT_LT(highest - before, std::int64_t{1} << 20) << "round " << round;
    for (const ObstacleRegion& r : regions) EXPECT_TRUE(store.region(r.key)->octree == r.octree);
  }
}

// A loader thread's reads (the keeper's: markLoaderThread) leave no pages behind, other readers'
// keep theirs: the keeper's reader held SQLite's full default cache (2000 KiB) through a revisit.
TEST(SqliteMapStore, ALoaderThreadsReadsKeepNoPages) {
  TempDir dir;
  SqliteMapStore store(dir.path() + "/map.sqlite");
  StoreBatch b;
  b.layout = testLayout(32);
  for (int x = 0; x < 60; ++x) b.chunks.push_back(testChunk({x, 0}, 32, x));
  for (int x = 0; x < 8; ++x) b.regions.push_back(testRegion({x, 0}, 300000));
  store.write(b);
  // SQLite's heap that reading every region and chunk one by one leaves, on a thread of its own
  // (a connection opened, its statements prepared and a first read made before the count).
  auto leftByReads = [&](bool loader) {
    std::int64_t left = 0;
    bool same = true;
    std::thread t([&] {
      if (loader) store.markLoaderThread();
      same = store.chunk({0, 0}).has_value();
      const std::int64_t before = sqliteMemory().used_bytes;
      for (int x = 0; x < 8; ++x)
        same = same && store.region({x, 0})->octree == testRegion({x, 0}, 300000).octree;
      for (int x = 0; x < 60; ++x)
        same = same && sameBits(store.ownChunk({x, 0}, "")->cells, testChunk({x, 0}, 32, x).cells);
      left = sqliteMemory().used_bytes - before;
    });
    t.join();
    EXPECT_TRUE(same) << (loader ? "loader" : "reader");
    return left;
  };
  // The loader first: both take the one idle connection, the reader after the loader left it.
  const std::int64_t loader = leftByReads(true), reader = leftByReads(false);
  EXPECT_GT(reader, 1024 * 1024);  // a reader keeps what it read (up to its cache's size)
  EXPECT_LT(loader, 320 * 1024);   // a loader at most 256 KiB of it
  EXPECT_EQ(store.chunks({0, 0}, {59, 0}).size(), 60u);
}

void setSchemaVersion(const std::string& path, int version) {
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  const std::string sql = "UPDATE schema_version SET version = " + std::to_string(version);
  EXPECT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(db);
}

TEST(SqliteMapStore, AnOlderOrNewerSchemaStopsTheOpenNamingBoth) {
  for (int version : {MapStore::kSchemaVersion - 1, MapStore::kSchemaVersion + 1}) {
    TempDir dir;
    const std::string path = dir.path() + "/map.sqlite";
    {
      SqliteMapStore store(path);
      StoreBatch b;
      b.layout = testLayout();
      b.chunks = {testChunk({0, 0}, 8, 1)};
      store.write(b);
    }
    setSchemaVersion(path, version);
    try {
      SqliteMapStore store(path);
      FAIL() << "opened schema " << version;
    } catch (const StoreError& e) {
      EXPECT_EQ(e.kind(), StoreError::Kind::kSchema);
      const std::string m = e.what();
      EXPECT_NE(m.find(path), std::string::npos) << m;
      EXPECT_NE(m.find(version < MapStore::kSchemaVersion ? "older" : "newer"), std::string::npos)
          << m;
    }
    setSchemaVersion(path, MapStore::kSchemaVersion);  // nothing was wiped
    SqliteMapStore store(path);
    EXPECT_TRUE(store.chunk({0, 0}));
  }
}

TEST(SqliteMapStore, ADatabaseThatIsNotAStoreIsRefused) {
  TempDir dir;
  const std::string path = dir.path() + "/other.sqlite";
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(
      sqlite3_exec(db, "CREATE TABLE t(x); INSERT INTO t VALUES (1);", nullptr, nullptr, nullptr),
      SQLITE_OK);
  sqlite3_close(db);
  EXPECT_THROW(SqliteMapStore store(path), StoreError);
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);  // still there
  EXPECT_EQ(sqlite3_exec(db, "SELECT x FROM t", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(db);
}

TEST(SqliteMapStore, ASecondOpenOfTheSameFileIsRefused) {
  TempDir dir;
  const std::string path = dir.path() + "/map.sqlite";
  SqliteMapStore first(path);
  try {
    SqliteMapStore second(path);
    FAIL() << "two stores on one file";
  } catch (const StoreError& e) {
    EXPECT_EQ(e.kind(), StoreError::Kind::kInUse);
  }
}

// A full disk: the process may not grow files past RLIMIT_FSIZE (SIGXFSZ ignored, so writes fail
// with EFBIG as on a full file system). The failed batch changes nothing; the same batch goes in
// once there is room again.
TEST(SqliteMapStore, AFullDiskFailsTheBatchAndARetryLaterSucceeds) {
  TempDir dir;
  const std::string path = dir.path() + "/map.sqlite";
  SqliteMapStore store(path);
  StoreBatch first;
  first.layout = testLayout(32);
  first.chunks = {testChunk({0, 0}, 32, 1)};
  store.write(first);
  StoreBatch big;
  for (int x = 1; x <= 200; ++x) big.chunks.push_back(testChunk({x, 0}, 32, x));  // ~3 MB

  struct rlimit old {};
  ASSERT_EQ(getrlimit(RLIMIT_FSIZE, &old), 0);
  auto old_handler = signal(SIGXFSZ, SIG_IGN);
  struct rlimit small = old;
  small.rlim_cur = 512 * 1024;
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &small), 0);
  bool threw = false;
  try {
    store.write(big);
  } catch (const StoreError& e) {
    threw = true;
    EXPECT_TRUE(e.kind() == StoreError::Kind::kFull || e.kind() == StoreError::Kind::kWrite)
        << e.what();
  }
  setrlimit(RLIMIT_FSIZE, &old);
  signal(SIGXFSZ, old_handler);
  EXPECT_TRUE(threw);
  EXPECT_FALSE(store.chunk({1, 0}));
  EXPECT_TRUE(store.chunk({0, 0}));
  store.write(big);
  EXPECT_EQ(store.extent().chunks, 201u);
}

TEST(ChunkCells, EncodeDecodeRoundTripAndSizeCheck) {
  const TerrainChunk c = testChunk({0, 0}, 6, 3);
  const std::string blob = encodeChunkCells(c.cells);
  EXPECT_EQ(blob.size(), 36u * 16u);
  std::vector<TerrainCell> back;
  ASSERT_TRUE(decodeChunkCells(blob.data(), blob.size(), 6, back));
  EXPECT_TRUE(sameBits(back, c.cells));
  EXPECT_FALSE(decodeChunkCells(blob.data(), blob.size() - 1, 6, back));
  EXPECT_FALSE(decodeChunkCells(blob.data(), blob.size(), 5, back));
  // 25 cells: four at a time on the lanes, the last one alone; the same bits either way.
  const TerrainChunk odd = testChunk({0, 0}, 5, 4);
  const std::string odd_blob = encodeChunkCells(odd.cells);
  ASSERT_TRUE(decodeChunkCells(odd_blob.data(), odd_blob.size(), 5, back));
  EXPECT_TRUE(sameBits(back, odd.cells));
}

}  // namespace
}  // namespace terragrid::store
