#pragma once
// SqliteMapStore: the embedded MapStore backend, one SQLite file (Debian libsqlite3-dev).
//
// - WAL journal, synchronous=NORMAL: a committed write survives the process being killed at any
//   moment (kill -9); after a power loss the last few commits may be gone, never half of one.
// - One connection writes (its own mutex); every reader takes a connection of its own from a
//   small pool (opened on demand, up to 8 kept idle): with WAL a reader sees the last commit and
//   waits neither for a write in progress nor for another reader (the keeper's prefetch, a tile).
//   A loader thread's connection (markLoaderThread: the keeper's) lets go of its page cache
//   above 256 KiB when it goes back, and is taken from the other end of the idle ones, so the
//   far reads' connections keep the tables' upper pages they read (until the next commit).
// - The extent (counts, key ranges) is read once at open and kept up to date by write() and
//   clear(), so asking for it after every checkpoint scans nothing.
// - Statements are prepared once per connection.
// - A lock file (path + ".lock", flock) keeps a second server off the same store.
// Tables: schema_version(version), meta(key, value), terrain_chunk(cx, cy, writer, updated,
// cells) with one row per vehicle (writer = the vehicle ID, "" the default vehicle; reads fuse
// them, writer_fusion.hpp), obstacle_region(rx, ry, updated, ox, oy, oz, octree).
#include <atomic>
#include <mutex>
#include <string>
#include <vector>

#include "terragrid/store/map_store.hpp"

struct sqlite3;
struct sqlite3_stmt;

namespace terragrid::store {

class SqliteMapStore : public MapStore {
 public:
  // Opens or creates `path` (its folder must exist); throws StoreError.
  explicit SqliteMapStore(const std::string& path);
  ~SqliteMapStore() override;
  SqliteMapStore(const SqliteMapStore&) = delete;
  SqliteMapStore& operator=(const SqliteMapStore&) = delete;

  std::string location() const override { return "sqlite:" + path_; }
  int schemaVersion() const override { return kSchemaVersion; }
  std::optional<MapLayout> layout() override;
  void write(const StoreBatch& batch) override;
  std::optional<TerrainChunk> chunk(const ChunkKey& key) override;
  std::vector<TerrainChunk> chunks(const ChunkKey& min, const ChunkKey& max) override;
  // A vehicle's row is named by its ID ("" the default vehicle): one server per file.
  std::string rowName(const std::string& vehicle) const override { return vehicle; }
  std::optional<TerrainChunk> ownChunk(const ChunkKey& key, const std::string& vehicle) override;
  std::vector<WriterChunk> chunkRows(const ChunkKey& key) override;
  std::optional<ObstacleRegion> region(const RegionKey& key) override;
  std::vector<ObstacleRegion> regions(const RegionKey& min, const RegionKey& max) override;
  std::vector<ChunkKey> chunkKeys() override;
  std::vector<RegionKey> regionKeys() override;
  StoreExtent extent() override;
  void clear() override;
  void markLoaderThread() override;

 private:
  struct Connection;
  struct Lease;  // a reader's connection for one call
  void openConnection(Connection& c, bool writer);
  void prepare(Connection& c);
  StoreExtent scanExtent(Connection& c);
  void checkSchema();
  [[noreturn]] void fail(StoreError::Kind kind, const std::string& what, sqlite3* db) const;
  std::optional<MapLayout> readLayout(Connection& c);
  std::int64_t keyRows(Connection& c, const ChunkKey& key);  // rows of every vehicle at `key`
  // The region's file into the zero blob of its row `row` (a rowid of obstacle_region;
  // incremental blob I/O: no copy of the bytes).
  void writeRegionBytes(Connection& c, std::int64_t row, const std::string& octree);

  std::string path_;
  int lock_fd_ = -1;
  std::mutex write_mutex_;
  std::unique_ptr<Connection> writer_;
  std::mutex pool_mutex_;
  std::vector<std::unique_ptr<Connection>> idle_readers_;
  std::mutex extent_mutex_;
  StoreExtent extent_;               // without bytes (the files' sizes are read when asked)
  std::atomic<int> chunk_cells_{0};  // of the layout, for decoding (0 before one is written)
};

}  // namespace terragrid::store
