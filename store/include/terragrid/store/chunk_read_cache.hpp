#pragma once
// ChunkReadCache: decoded terrain chunks that readers (tiles, /terrain/height, dem.tif) fetched
// from the store, kept so that a place far behind the vehicle is read and decoded once, not for
// every tile and height query over it. Bounded (least recently used out first). It is never the
// newest copy of a chunk: the keeper's ChunkCache wins over it, and every commit of a chunk
// drops that chunk here, so a reader never sees an older version than the store holds.
// Thread-safe; no I/O under its mutex. A chunk it lets go of that no reader holds gives its cell
// array to the next decode (chunk_cell_buffers.hpp).
#include <cstdint>
#include <iterator>
#include <list>
#include <memory>
#include <mutex>
#include <unordered_map>

#include "terragrid/store/chunk_cache.hpp"
#include "terragrid/store/map_store.hpp"

namespace terragrid::store {

class ChunkReadCache {
 public:
  explicit ChunkReadCache(std::size_t capacity_chunks) : capacity_(capacity_chunks) {}

  // The chunk if held (and now the most recently used); null otherwise.
  std::shared_ptr<const TerrainChunk> find(const ChunkKey& k);
  // Stamp to take before reading the store; insert() with it keeps the chunk only if no commit
  // dropped anything in between (the read might predate that commit).
  std::uint64_t generation() const;
  // Non-const: the cache may pass the chunk's cell array on once no reader holds it.
  void insert(std::shared_ptr<TerrainChunk> chunk, std::uint64_t generation);
  // A commit wrote these chunks: their copies here are out of date. A commit that wrote none
  // (a checkpoint of obstacle regions alone, or of nothing) leaves the generation: no chunk a
  // reader read or kept a tile of changed (every checkpoint of a parked vehicle dropped every
  // kept far tile).
  template <typename Keys>
  void dropWritten(const Keys& keys) {
    if (std::empty(keys)) return;
    std::lock_guard lock(mutex_);
    ++generation_;
    for (const auto& k : keys) eraseLocked(keyOf(k));
  }
  void clear();
  std::size_t size() const;

 private:
  static const ChunkKey& keyOf(const ChunkKey& k) { return k; }
  template <typename Pair>
  static const ChunkKey& keyOf(const Pair& p) {
    return p.first;
  }
  void eraseLocked(const ChunkKey& k);
  // The chunk leaves the cache: its cells to ChunkCellBuffers when this was the last holder.
  static void recycle(std::shared_ptr<TerrainChunk>&& chunk);

  using Order = std::list<ChunkKey>;  // most recently used first
  struct Entry {
    std::shared_ptr<TerrainChunk> chunk;
    Order::iterator at;
  };
  std::size_t capacity_;
  mutable std::mutex mutex_;
  std::uint64_t generation_ = 0;
  Order order_;
  std::unordered_map<ChunkKey, Entry, ChunkKeyHash> entries_;
};

}  // namespace terragrid::store
