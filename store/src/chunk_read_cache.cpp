#include "terragrid/store/chunk_read_cache.hpp"

#include "terragrid/store/chunk_cell_buffers.hpp"
#include "terragrid/wait_account.hpp"

namespace terragrid::store {

std::shared_ptr<const TerrainChunk> ChunkReadCache::find(const ChunkKey& k) {
  TimedLock lock(mutex_, "read_cache");
  const auto it = entries_.find(k);
  if (it == entries_.end()) return nullptr;
  order_.splice(order_.begin(), order_, it->second.at);
  return it->second.chunk;
}

std::uint64_t ChunkReadCache::generation() const {
  TimedLock lock(mutex_, "read_cache");
  return commits_;
}

std::uint64_t ChunkReadCache::lastWriteOf(const std::vector<ChunkKey>& keys) const {
  TimedLock lock(mutex_, "read_cache");
  std::uint64_t last = cleared_at_;
  for (const ChunkKey& k : keys) last = std::max(last, written_at_[placeOf(k)]);
  return last;
}

void ChunkReadCache::recycle(std::shared_ptr<TerrainChunk>&& chunk) {
  // Under the cache's mutex: a reader gets a copy only from find(), under it too, so a count of
  // one cannot rise while the cells move.
  if (chunk && chunk.use_count() == 1) ChunkCellBuffers::shared().give(std::move(chunk->cells));
  chunk.reset();
}

void ChunkReadCache::insert(std::shared_ptr<TerrainChunk> chunk, std::uint64_t generation) {
  if (!chunk || capacity_ == 0) return;
  TimedLock lock(mutex_, "read_cache");
  if (lastWriteLocked(chunk->key) > generation) {  // written between the read and now: not kept
    recycle(std::move(chunk));
    return;
  }
  const ChunkKey k = chunk->key;
  if (const auto it = entries_.find(k); it != entries_.end()) {
    std::swap(it->second.chunk, chunk);
    recycle(std::move(chunk));
    order_.splice(order_.begin(), order_, it->second.at);
    return;
  }
  order_.push_front(k);
  entries_.emplace(k, Entry{std::move(chunk), order_.begin()});
  while (entries_.size() > capacity_) {
    const ChunkKey oldest = order_.back();
    eraseLocked(oldest);
  }
}

void ChunkReadCache::eraseLocked(const ChunkKey& k) {
  const auto it = entries_.find(k);
  if (it == entries_.end()) return;
  order_.erase(it->second.at);
  recycle(std::move(it->second.chunk));
  entries_.erase(it);
}

void ChunkReadCache::clear() {
  std::lock_guard lock(mutex_);
  cleared_at_ = ++commits_;
  for (auto& [k, e] : entries_) recycle(std::move(e.chunk));
  entries_.clear();
  order_.clear();
}

std::size_t ChunkReadCache::size() const {
  std::lock_guard lock(mutex_);
  return entries_.size();
}

}  // namespace terragrid::store
