#pragma once
// ChunkReadCache: decoded terrain chunks that readers (tiles, /terrain/height, dem.tif) fetched
// from the store, kept so that a place far behind the vehicle is read and decoded once, not for
// every tile and height query over it. Bounded (least recently used out first). It is never the
// newest copy of a chunk: the keeper's ChunkCache wins over it, and every commit of a chunk
// drops that chunk here, so a reader never sees an older version than the store holds.
//
// Commits are counted; each chunk's place keeps the count of the last commit that wrote it
// (places 128 chunks apart in x or y share one stamp: a bounded table, 1.35 km apart at 32 cells
// of 0.33 m, so a write there only makes a reader here read again). A read that started before a
// commit of its chunk is not kept, and a reader that kept what it made of some chunks (an
// encoded tile) asks lastWriteOf(those keys) whether it still holds: a commit elsewhere (the
// vehicle's checkpoints while it drives on) leaves it.
// Thread-safe; no I/O under its mutex. A chunk it lets go of that no reader holds gives its cell
// array to the next decode (chunk_cell_buffers.hpp).
#include <algorithm>
#include <cstdint>
#include <iterator>
#include <list>
#include <memory>
#include <mutex>
#include <unordered_map>
#include <vector>

#include "terragrid/store/chunk_cache.hpp"
#include "terragrid/store/map_store.hpp"

namespace terragrid::store {

class ChunkReadCache {
 public:
  explicit ChunkReadCache(std::size_t capacity_chunks) : capacity_(capacity_chunks) {}

  // The chunk if held (and now the most recently used); null otherwise.
  std::shared_ptr<const TerrainChunk> find(const ChunkKey& k);
  // Stamp to take before reading the store (the commits so far); insert() with it keeps the
  // chunk only if no commit wrote the chunk's place (or cleared the cache) in between: the read
  // might predate that commit.
  std::uint64_t generation() const;
  // The last commit that wrote one of these chunks' places, or cleared the cache (0: none). What
  // a reader made of these chunks, read after this stamp was taken, holds while it answers the
  // same.
  std::uint64_t lastWriteOf(const std::vector<ChunkKey>& keys) const;
  // Non-const: the cache may pass the chunk's cell array on once no reader holds it.
  void insert(std::shared_ptr<TerrainChunk> chunk, std::uint64_t generation);
  // A commit wrote these chunks: their copies here are out of date, their places stamped with a
  // new count. A commit that wrote none (a checkpoint of obstacle regions alone, or of nothing)
  // counts nothing: no chunk a reader read or kept a tile of changed.
  template <typename Keys>
  void dropWritten(const Keys& keys) {
    if (std::empty(keys)) return;
    std::lock_guard lock(mutex_);
    ++commits_;
    for (const auto& k : keys) {
      written_at_[placeOf(keyOf(k))] = commits_;
      eraseLocked(keyOf(k));
    }
  }
  void clear();
  std::size_t size() const;

 private:
  static const ChunkKey& keyOf(const ChunkKey& k) { return k; }
  template <typename Pair>
  static const ChunkKey& keyOf(const Pair& p) {
    return p.first;
  }
  // Places per side of the stamp table.
  static constexpr std::int64_t kPlaces = 128;
  static std::size_t placeOf(const ChunkKey& k) {
    const auto wrap = [](std::int64_t v) {
      return static_cast<std::size_t>(((v % kPlaces) + kPlaces) % kPlaces);
    };
    return wrap(k.cx) * static_cast<std::size_t>(kPlaces) + wrap(k.cy);
  }
  std::uint64_t lastWriteLocked(const ChunkKey& k) const {
    return std::max(cleared_at_, written_at_[placeOf(k)]);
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
  std::uint64_t commits_ = 0;     // commits that wrote a chunk, and clears
  std::uint64_t cleared_at_ = 0;  // the count at the last clear
  std::vector<std::uint64_t> written_at_ =
      std::vector<std::uint64_t>(static_cast<std::size_t>(kPlaces * kPlaces), 0);
  Order order_;
  std::unordered_map<ChunkKey, Entry, ChunkKeyHash> entries_;
};

}  // namespace terragrid::store
