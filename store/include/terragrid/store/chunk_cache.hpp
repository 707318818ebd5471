#pragma once
// ChunkCache: one vehicle's own terrain rows that the keeper holds in memory, between the live
// window and the store (every vehicle has one: its rows are its own, docs/architecture.md "One
// row per vehicle"). It is at once
// - the source of stored cells for cells entering the vehicle's window (its own row, prefetched
//   ahead of it),
// - the write-behind buffer of cells that left the window (dirty until a checkpoint commits them),
// - and, for readers, the newest copy of the vehicle's row (fused with the others on read).
// A chunk may be partial: cells that left the window are known before the stored chunk was read;
// `loaded` says the vehicle's stored row was merged in (or the store has none). One mutex guards
// every vehicle's cache of a keeper, and they share the list of keys the store holds (any row);
// no I/O happens under it.
#include <cstdint>
#include <mutex>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "terragrid/store/map_store.hpp"

namespace terragrid::store {

struct ChunkKeyHash {
  std::size_t operator()(const ChunkKey& k) const {
    return static_cast<std::size_t>(k.cx * 73856093ll) ^
           static_cast<std::size_t>(k.cy * 19349663ll);
  }
};

struct CachedChunk {
  std::vector<TerrainCell> cells;  // n × n, as TerrainChunk
  std::vector<std::uint8_t> have;  // 1 where the cell's value is known here
  bool loaded = false;             // the stored chunk is merged in (or there is none)
  bool dirty = false;              // changed since the last commit
  std::uint64_t version = 0;       // bumped by every change (a commit clears `dirty` only if equal)
  double updated_s = 0.0;
};

class ChunkCache {
 public:
  explicit ChunkCache(int chunk_cells)
      : n_(chunk_cells), mutex_(&own_mutex_), stored_(&own_stored_) {}
  // Another vehicle's cache under the same mutex, with the same list of stored keys.
  ChunkCache(int chunk_cells, ChunkCache& share)
      : n_(chunk_cells), mutex_(share.mutex_), stored_(share.stored_) {}
  ChunkCache(const ChunkCache&) = delete;
  ChunkCache& operator=(const ChunkCache&) = delete;

  int chunkCells() const { return n_; }
  ChunkKey keyOf(const CellIndex& c) const { return {floorDiv(c.ix, n_), floorDiv(c.iy, n_)}; }
  std::size_t slotOf(const CellIndex& c, const ChunkKey& k) const {
    return static_cast<std::size_t>((c.ix - k.cx * n_) * n_ + (c.iy - k.cy * n_));
  }

  std::mutex& mutex() const { return *mutex_; }
  // Under mutex():
  CachedChunk* find(const ChunkKey& k);
  CachedChunk& get(const ChunkKey& k);  // creates an empty, not loaded chunk
  // Puts a cell in: a cell nobody observed never replaces one that was observed (a window that
  // passed by without seeing it keeps the stored map).
  void put(const CellIndex& c, const TerrainCell& value, double now_s);
  // The same into slot `i` of `chunk` (found or created by get()).
  static void putAt(CachedChunk& chunk, std::size_t i, const TerrainCell& value, double now_s);
  // Merges a stored chunk under what is known here; marks it loaded.
  void merge(const TerrainChunk& stored);
  std::unordered_map<ChunkKey, CachedChunk, ChunkKeyHash>& chunks() { return chunks_; }
  // Keys the store holds a row of (any vehicle's, committed).
  std::unordered_set<ChunkKey, ChunkKeyHash>& storedKeys() { return *stored_; }

 private:
  int n_;
  mutable std::mutex own_mutex_;
  std::unordered_set<ChunkKey, ChunkKeyHash> own_stored_;
  std::mutex* mutex_;
  std::unordered_set<ChunkKey, ChunkKeyHash>* stored_;
  std::unordered_map<ChunkKey, CachedChunk, ChunkKeyHash> chunks_;
};

}  // namespace terragrid::store
