#include "stored_tile_cache.hpp"

#include <functional>

#include "terragrid/wait_account.hpp"

namespace terragrid::server {

std::size_t StoredTileCache::KeyHash::operator()(const StoredTileKey& k) const {
  std::size_t h = std::hash<long>()(k.x);
  auto mix = [&h](std::size_t v) { h ^= v + 0x9e3779b97f4a7c15ull + (h << 6) + (h >> 2); };
  mix(std::hash<long>()(k.y));
  mix(std::hash<int>()(k.z));
  mix(static_cast<std::size_t>(k.layer) * 16 + static_cast<std::size_t>(k.encoding));
  mix(std::hash<double>()(k.options.min_confidence));
  return h;
}

std::optional<StoredTile> StoredTileCache::find(const StoredTileKey& key,
                                                std::uint64_t generation) {
  TimedLock lock(mutex_, "stored_tiles");
  const auto it = entries_.find(key);
  if (it == entries_.end()) return std::nullopt;
  if (it->second.tile.generation != generation) {
    order_.erase(it->second.at);
    entries_.erase(it);
    return std::nullopt;
  }
  order_.splice(order_.begin(), order_, it->second.at);
  return it->second.tile;
}

void StoredTileCache::insert(const StoredTileKey& key, StoredTile tile) {
  if (capacity_ == 0 || !tile.png) return;
  TimedLock lock(mutex_, "stored_tiles");
  if (const auto it = entries_.find(key); it != entries_.end()) {
    // Two readers made the same tile: the newer generation stays.
    if (tile.generation >= it->second.tile.generation) it->second.tile = std::move(tile);
    order_.splice(order_.begin(), order_, it->second.at);
    return;
  }
  order_.push_front(key);
  entries_.emplace(key, Entry{std::move(tile), order_.begin()});
  while (entries_.size() > capacity_) {
    entries_.erase(order_.back());
    order_.pop_back();
  }
}

bool StoredTileCache::holds(const StoredTileKey& key) const {
  TimedLock lock(mutex_, "stored_tiles");
  return entries_.count(key) != 0;
}

std::size_t StoredTileCache::size() const {
  TimedLock lock(mutex_, "stored_tiles");
  return entries_.size();
}

}  // namespace terragrid::server
