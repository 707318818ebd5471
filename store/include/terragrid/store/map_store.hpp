#pragma once
// MapStore: the map that outlives the sliding window and the process (ARCHITECTURE "Data flow",
// step 5). One small interface, one file per backend (sqlite_map_store.cpp; PostgreSQL later),
// every backend run through the same test suite (tests/store/test_map_store.cpp).
//
// What it holds:
// - terrain chunks: squares of chunk_cells × chunk_cells lattice cells (TerrainLattice), keyed by
//   integer chunk coordinates (cx, cy) = (⌊ix / n⌋, ⌊iy / n⌋), with every persistent layer of
//   each cell (TerrainCell) and the time of the last change;
// - obstacle regions: the octree cut into squares of region_size_m (all heights), keyed by
//   (rx, ry) = (⌊x / size⌋, ⌊y / size⌋) in the map frame, each an OctoMap serialization of its
//   subtree in coordinates local to its own origin (so the stored map has no ±6553.6 m key limit);
// - the layout: the lattice, chunk and region sizes and resolutions the data was written with.
//
// Promises (every backend):
// - write() applies a whole StoreBatch in one transaction: after a crash at any moment a reader
//   finds either all of it or none of it (a checkpoint is one batch);
// - readers see the last committed batch, never part of one, and do not wait for a writer;
// - a failed write (full disk, I/O error) throws StoreError and changes nothing stored: the
//   caller keeps its data and retries;
// - opening a store of another schema version, a file that is not a store, or a damaged one
//   throws StoreError naming the file and what is wrong; nothing is ever wiped on open;
// - every method may be called from any thread.
#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "terragrid/terrain_lattice.hpp"

namespace terragrid::store {

struct ChunkKey {
  std::int64_t cx = 0;
  std::int64_t cy = 0;
  auto operator<=>(const ChunkKey&) const = default;
};

struct RegionKey {
  std::int64_t rx = 0;
  std::int64_t ry = 0;
  auto operator<=>(const RegionKey&) const = default;
};

struct TerrainChunk {
  ChunkKey key;
  double updated_s = 0.0;          // Unix time of the last change
  std::vector<TerrainCell> cells;  // n × n, index lx · n + ly, (lx, ly) = (ix − cx·n, iy − cy·n)
  // Whose row (write(), ownChunk()): a vehicle of this server, "" for its default vehicle. Every
  // vehicle keeps a row of its own per key (the store names it, rowName()); a fused read ("").
  std::string vehicle = {};
};

// One stored row of a chunk and the name of its writer (rowName() of a vehicle on some server).
struct WriterChunk {
  std::string writer;
  TerrainChunk chunk;
};

struct ObstacleRegion {
  RegionKey key;
  double updated_s = 0.0;
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // map position of the tree's (0, 0, 0)
  std::string octree;  // OctoMap OcTree::write() (.ot) bytes, coordinates relative to origin
};

// What the data was written with; a server whose configuration disagrees refuses to start.
struct MapLayout {
  TerrainLattice lattice;
  int chunk_cells = 0;
  double region_size_m = 0.0;
  double octree_resolution_m = 0.0;
  bool operator==(const MapLayout&) const = default;
};

// A region whose bytes are made while the transaction writes: write() asks each source in turn
// for them (`bytes` fills `buffer`, cleared and reused from one source to the next, and returns
// it, or returns bytes it lends until write() returns; empty: nothing to write), so a checkpoint
// holds one region's .ot at a time instead of every changed region's (up to ~16 MiB on a
// revisit, docs/benchmarks.md, thirteenth session). Written as a region of `regions` would be.
// A backend that takes a region's file in pieces (RegionSource::stream) gives the source one of
// these: `begin` once with the file's size, then `write` of (offset, bytes, count) within it, in
// any order (the pieces come in order, patches of earlier bytes between them).
class RegionFileSink {
 public:
  virtual ~RegionFileSink() = default;
  virtual void begin(std::size_t size) = 0;
  virtual void write(std::size_t offset, const char* data, std::size_t n) = 0;
};

struct RegionSource {
  RegionKey key;
  double updated_s = 0.0;
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  std::function<const std::string&(std::string& buffer)> bytes;
  // Optional, asked first by a backend that can take pieces (SQLite: into the row's blob; the
  // PostgreSQL backend sends one multi-row upsert and asks `bytes`): the file given to the sink
  // piece by piece, never whole in memory (a revisit's region file is 0.3-5 MB, written while the
  // live tree is at its largest: docs/benchmarks.md, eighteenth session). Returns false, the sink
  // untouched, when it cannot (then `bytes` is asked); true with the sink untouched: nothing to
  // write.
  std::function<bool(RegionFileSink& sink)> stream = {};
};

// A terrain chunk whose cells are encoded while the transaction writes: write() asks each source
// in turn for them (`bytes` fills `blob`, cleared and reused from one source to the next, with
// encodeChunkCellsInto's bytes and sets `updated_s`; false: nothing to write), so a checkpoint
// holds one chunk's blob at a time instead of a copy of every dirty chunk's cells (3.3-3.6 MiB
// beside a revisit's largest tree, docs/benchmarks.md, sixteenth session). Written as a chunk of
// `chunks` would be.
struct ChunkSource {
  ChunkKey key;
  std::string vehicle = {};  // TerrainChunk::vehicle
  std::function<bool(std::string& blob, double& updated_s)> bytes;
};

// Everything one transaction writes.
struct StoreBatch {
  std::optional<MapLayout> layout;  // set (first checkpoint) or confirmed
  std::vector<TerrainChunk> chunks;
  std::vector<ObstacleRegion> regions;
  // Regions the live octree holds nothing of any more (POST /octree/clear): deleted, so that a
  // cleared place stays clear after a restart instead of coming back from the store.
  std::vector<RegionKey> deleted_regions;
  std::vector<RegionSource> region_sources;  // written after `regions`, one at a time
  std::vector<ChunkSource> chunk_sources;    // written after `chunks`, one at a time
  bool empty() const {
    return !layout && chunks.empty() && chunk_sources.empty() && regions.empty() &&
           region_sources.empty() && deleted_regions.empty();
  }
  // Every chunk to write, `chunks` then the sources that give one, as its blob in `blob` (one
  // chunk's bytes at a time, its capacity reused): put(key, updated_s, blob, vehicle).
  void eachChunkBlob(std::string& blob,
                     const std::function<void(const ChunkKey&, double, const std::string&,
                                              const std::string&)>& put) const;
};

struct StoreExtent {
  std::size_t chunks = 0;
  std::size_t regions = 0;
  ChunkKey chunk_min, chunk_max;     // inclusive; meaningful when chunks > 0
  RegionKey region_min, region_max;  // inclusive; meaningful when regions > 0
  std::uint64_t bytes = 0;           // on disk (database and journal)
};

class StoreError : public std::runtime_error {
 public:
  enum class Kind { kOpen, kSchema, kCorrupt, kWrite, kFull, kRead, kInUse };
  StoreError(Kind kind, const std::string& message) : std::runtime_error(message), kind_(kind) {}
  Kind kind() const { return kind_; }

 private:
  Kind kind_;
};

class MapStore {
 public:
  // Version of the layout of tables and blobs; bumped by any change a reader must know about.
  // 2: terrain chunks keyed (cx, cy, writer), one row per vehicle (docs/architecture.md,
  // "One row per vehicle"); a version-1 store is refused by name, never converted on open.
  static constexpr int kSchemaVersion = 2;

  virtual ~MapStore() = default;

  // "sqlite:/path/to/map.sqlite": what messages and /status call this store.
  virtual std::string location() const = 0;
  // True when other servers write to this store too (PostgreSQL): a server then re-reads what
  // it holds of the store every checkpoint interval (MapKeeper, "refresh").
  virtual bool shared() const { return false; }
  virtual int schemaVersion() const = 0;
  // The layout the data was written with; nothing before the first write of one.
  virtual std::optional<MapLayout> layout() = 0;

  // One transaction (see the promises above).
  virtual void write(const StoreBatch& batch) = 0;

  // Terrain as readers see it: every row of the key fused (fuseWriterChunks, writer_fusion.hpp).
  virtual std::optional<TerrainChunk> chunk(const ChunkKey& key) = 0;
  // Every stored chunk with min ≤ key ≤ max on both axes, fused.
  virtual std::vector<TerrainChunk> chunks(const ChunkKey& min, const ChunkKey& max) = 0;
  // The row a vehicle of this server writes its chunks to (the `writer` of chunkRows()).
  virtual std::string rowName(const std::string& vehicle) const = 0;
  // That vehicle's own row alone: what its window warm-starts from, so that no other vehicle's
  // data (and no timing of their commits) shapes what it writes.
  virtual std::optional<TerrainChunk> ownChunk(const ChunkKey& key, const std::string& vehicle) = 0;
  // Every row of a key, unfused (a reader fuses them with rows not yet committed).
  virtual std::vector<WriterChunk> chunkRows(const ChunkKey& key) = 0;
  virtual std::optional<ObstacleRegion> region(const RegionKey& key) = 0;
  virtual std::vector<ObstacleRegion> regions(const RegionKey& min, const RegionKey& max) = 0;
  // Keys only (cheap, no blobs), for listing what exists.
  virtual std::vector<ChunkKey> chunkKeys() = 0;
  virtual std::vector<RegionKey> regionKeys() = 0;

  // The calling thread's reads are, from now on, loads into the live map (the keeper's thread:
  // its region loads, its chunks read ahead, a checkpoint's own rows): each is copied into the
  // live map once, so a backend need not keep what it read for them for other readers. SQLite:
  // such a read's connection lets go of its page cache above 256 KiB as it goes back to the pool,
  // and the far reads' connections keep theirs. The answers are the same either way.
  virtual void markLoaderThread() {}

  // Cheap (no scan of the tables: backends keep it up to date); called after every checkpoint.
  virtual StoreExtent extent() = 0;
  // Deletes every chunk, region and the layout (POST /map/reset?scope=all), in one transaction.
  virtual void clear() = 0;
};

struct StoreOptions {
  std::string backend = "sqlite";  // "sqlite" | "postgresql"
  std::string path;                // sqlite: the database file
  std::string url;                 // postgresql: the libpq connection URL
  std::string writer;              // postgresql: this server's name among the writers
};

// A server's writer name when store.writer is empty: "<hostname>:<absolute data_dir>", the same
// across restarts of one server (its rows are replaced, not joined by new ones) and different
// for two servers on one machine (their data folders differ).
std::string defaultWriterName(const std::string& data_dir);

// Opens (creating when absent) the store; throws StoreError.
std::unique_ptr<MapStore> openMapStore(const StoreOptions& options);

// Chunk blobs (every backend stores the same bytes): the cells as little-endian float32 planes,
// height, confidence, observed, obstacles, each n × n in cell order.
std::string encodeChunkCells(const std::vector<TerrainCell>& cells);
// The same bytes into `out` (its capacity kept).
void encodeChunkCellsInto(const std::vector<TerrainCell>& cells, std::string& out);
// False when the size does not fit n × n cells.
bool decodeChunkCells(const void* data, std::size_t size, int n, std::vector<TerrainCell>& cells);

}  // namespace terragrid::store
