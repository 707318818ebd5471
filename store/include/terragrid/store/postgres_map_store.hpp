#pragma once
// PostgresMapStore: the MapStore on a PostgreSQL database (Debian libpq-dev, the C API), shared
// by every server of a fleet (docs/architecture.md, "Several servers on one PostgreSQL").
//
// - Terrain: each vehicle of each server writes its own row, writer = rowName(vehicle)
//   ("<store.writer>" for the default vehicle, "<store.writer>/<vehicle ID>"), one row per
//   (key, writer), replaced at every checkpoint; a read fuses the rows of a key
//   (writer_fusion.hpp). Obstacles: one row per server (writer = store.writer). Two servers
//   never write the same row, so their transactions cannot lose each other's data and never wait
//   for each other; a vehicle re-writing its window replaces its row, it is not fused with itself.
// - The extent is counted once at open, grown by each commit's new keys (the upsert returns
//   whether its key is new to every writer) and set again from every key listing (the keeper of
//   a shared store lists the keys each interval, which brings other servers' keys).
// - Tables terragrid_schema(version), terragrid_meta(key, value), terrain_chunk(cx, cy, writer,
//   updated, writes, cells), obstacle_region(rx, ry, writer, updated, writes, ox, oy, oz, octree):
//   created by the first server (under an advisory lock, so two starting at once create them
//   once); a database of another schema version stops the start naming the database and both
//   versions. (cx, cy) / (rx, ry) lead every primary key: the partitioning and distribution key.
// - `writes` counts the upserts of a row: the sum over the table is every chunk write ever
//   committed (the fleet check counts lost updates with it).
// - The layout (lattice, chunk and region sizes) is written once by the first server; a server
//   whose first checkpoint brings another one fails that write naming both.
// - One connection writes, another reads (each under its own mutex); a broken connection is
//   re-opened at the next call (at most one attempt per second per connection: meanwhile calls
//   fail at once), so a database that went away is used again as soon as it is back.
#include <atomic>
#include <chrono>
#include <memory>
#include <mutex>
#include <string>

#include "terragrid/store/map_store.hpp"

namespace terragrid::store {

class PostgresMapStore : public MapStore {
 public:
  // `url`: a libpq connection URI (postgresql://user@host:port/db?...); `writer`: this server's
  // name among the writers (1-200 characters). Throws StoreError (kOpen: unreachable, kSchema:
  // another schema version or not a terragrid database).
  PostgresMapStore(const std::string& url, const std::string& writer);
  ~PostgresMapStore() override;
  PostgresMapStore(const PostgresMapStore&) = delete;
  PostgresMapStore& operator=(const PostgresMapStore&) = delete;

  std::string location() const override { return location_; }
  bool shared() const override { return true; }
  int schemaVersion() const override { return kSchemaVersion; }
  std::optional<MapLayout> layout() override;
  void write(const StoreBatch& batch) override;
  std::optional<TerrainChunk> chunk(const ChunkKey& key) override;
  std::vector<TerrainChunk> chunks(const ChunkKey& min, const ChunkKey& max) override;
  // "<writer>" for the default vehicle, "<writer>/<vehicle ID>" for another.
  std::string rowName(const std::string& vehicle) const override;
  std::optional<TerrainChunk> ownChunk(const ChunkKey& key, const std::string& vehicle) override;
  std::vector<WriterChunk> chunkRows(const ChunkKey& key) override;
  std::optional<ObstacleRegion> region(const RegionKey& key) override;
  std::vector<ObstacleRegion> regions(const RegionKey& min, const RegionKey& max) override;
  std::vector<ChunkKey> chunkKeys() override;
  std::vector<RegionKey> regionKeys() override;
  StoreExtent extent() override;
  void clear() override;

  const std::string& writer() const { return writer_; }

 private:
  struct Connection;
  Connection& ready(Connection& c, StoreError::Kind kind);
  void checkSchema(Connection& c);
  std::optional<MapLayout> readLayout(Connection& c);
  int chunkCells(Connection& c);

  std::string url_;
  std::string writer_;
  std::string location_;
  std::mutex write_mutex_;
  std::mutex read_mutex_;
  std::unique_ptr<Connection> writer_conn_;
  std::unique_ptr<Connection> reader_conn_;
  std::atomic<int> chunk_cells_{0};
  std::mutex extent_mutex_;
  StoreExtent extent_;  // without bytes: counted once at open, kept by write() and the listings
};

}  // namespace terragrid::store
