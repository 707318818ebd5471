#pragma once
// StoredTileCache: encoded map-frame tiles of places the store alone answers (no pixel from the
// live window, no vehicle's rows pending: store::SampledSource), each kept with the keeper's read
// generation it was made at and answered again while MapKeeper::storeOnlyGeneration() gives that
// generation (every commit that writes one of the tile's chunks, refresh, clear and reset changes
// it, so a kept tile is never older than the store; a vehicle's checkpoints elsewhere leave it). A
// viewer asks the same far tiles again and again while nothing there changes; making one is a store
// read, 65 536 pixels and a PNG deflate. Bounded (least recently used out first); thread-safe,
// nothing rendered under its mutex.
#include <cstddef>
#include <cstdint>
#include <list>
#include <memory>
#include <mutex>
#include <optional>
#include <unordered_map>
#include <utility>
#include <vector>

#include "terragrid/tile_renderer.hpp"

namespace terragrid::server {

// What a tile's bytes depend on besides the map: its index and the request's choices.
struct StoredTileKey {
  int z = 0;
  long x = 0, y = 0;
  TileLayer layer{};
  TileEncoding encoding{};
  TileOptions options;
  bool operator==(const StoredTileKey& o) const {
    return z == o.z && x == o.x && y == o.y && layer == o.layer && encoding == o.encoding &&
           options.min_confidence == o.options.min_confidence &&
           options.color_min == o.options.color_min && options.color_max == o.options.color_max;
  }
};

struct StoredTile {
  std::uint64_t generation = 0;
  std::shared_ptr<const std::vector<std::uint8_t>> png;
  std::pair<double, double> color_range{0.0, 0.0};  // encoding=color's X-Color-Min/Max
};

class StoredTileCache {
 public:
  explicit StoredTileCache(std::size_t capacity_tiles) : capacity_(capacity_tiles) {}

  // The tile if held at `generation` (then the most recently used); one held at another
  // generation is out of date and dropped.
  std::optional<StoredTile> find(const StoredTileKey& key, std::uint64_t generation);
  // Whether some generation of the tile is held (no check of the map: a miss then costs the
  // caller no look-up in the keeper's caches, whose lock the ingest and checkpoints take).
  bool holds(const StoredTileKey& key) const;
  void insert(const StoredTileKey& key, StoredTile tile);
  std::size_t size() const;

 private:
  struct KeyHash {
    std::size_t operator()(const StoredTileKey& k) const;
  };
  using Order = std::list<StoredTileKey>;  // most recently used first
  struct Entry {
    StoredTile tile;
    Order::iterator at;
  };
  std::size_t capacity_;
  mutable std::mutex mutex_;
  Order order_;
  std::unordered_map<StoredTileKey, Entry, KeyHash> entries_;
};

}  // namespace terragrid::server
