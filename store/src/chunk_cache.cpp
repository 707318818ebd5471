#include "terragrid/store/chunk_cache.hpp"

namespace terragrid::store {

CachedChunk* ChunkCache::find(const ChunkKey& k) {
  const auto it = chunks_.find(k);
  return it == chunks_.end() ? nullptr : &it->second;
}

CachedChunk& ChunkCache::get(const ChunkKey& k) {
  auto [it, added] = chunks_.try_emplace(k);
  if (added) {
    const std::size_t cells = static_cast<std::size_t>(n_) * static_cast<std::size_t>(n_);
    it->second.cells.assign(cells, TerrainCell{});
    it->second.have.assign(cells, 0);
    it->second.loaded = stored_->count(k) == 0;  // nothing stored: nothing to merge
  }
  return it->second;
}

void ChunkCache::put(const CellIndex& c, const TerrainCell& value, double now_s) {
  const ChunkKey k = keyOf(c);
  putAt(get(k), slotOf(c, k), value, now_s);
}

void ChunkCache::putAt(CachedChunk& chunk, std::size_t i, const TerrainCell& value, double now_s) {
  TerrainCell& cell = chunk.cells[i];
  if (chunk.have[i] && cell.observed > 0.f && !(value.observed > 0.f)) return;
  if (chunk.have[i] && cell == value) return;
  cell = value;
  chunk.have[i] = 1;
  chunk.dirty = true;
  chunk.version += 1;
  chunk.updated_s = now_s;
}

void ChunkCache::merge(const TerrainChunk& stored) {
  CachedChunk& chunk = get(stored.key);
  if (chunk.loaded) return;
  for (std::size_t i = 0; i < chunk.cells.size() && i < stored.cells.size(); ++i) {
    if (!chunk.have[i]) {
      chunk.cells[i] = stored.cells[i];
      chunk.have[i] = 1;
    } else if (stored.cells[i].observed > 0.f && !(chunk.cells[i].observed > 0.f)) {
      chunk.cells[i] = stored.cells[i];  // the same rule as put()
    }
  }
  if (chunk.updated_s == 0.0) chunk.updated_s = stored.updated_s;
  chunk.loaded = true;
}

}  // namespace terragrid::store
