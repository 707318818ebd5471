#include "terragrid/store/map_store.hpp"

#include <unistd.h>

#include <bit>
#include <cstring>
#include <filesystem>

#include "terragrid/store/chunk_cell_buffers.hpp"
#include "terragrid/store/postgres_map_store.hpp"
#include "terragrid/store/sqlite_map_store.hpp"

namespace terragrid::store {

static_assert(std::endian::native == std::endian::little,
              "chunk blobs are little-endian float32; add byte swapping for this host");

std::unique_ptr<MapStore> openMapStore(const StoreOptions& options) {
  if (options.backend == "sqlite") return std::make_unique<SqliteMapStore>(options.path);
  if (options.backend == "postgresql")
    return std::make_unique<PostgresMapStore>(options.url, options.writer);
  throw StoreError(StoreError::Kind::kOpen, "map store: unknown backend '" + options.backend +
                                                "' (this build has: sqlite, postgresql)");
}

std::string defaultWriterName(const std::string& data_dir) {
  char host[256] = {};
  if (gethostname(host, sizeof(host) - 1) != 0) std::strcpy(host, "localhost");
  std::error_code ec;
  const auto absolute = std::filesystem::weakly_canonical(std::filesystem::absolute(data_dir), ec);
  std::string name = std::string(host) + ":" + (ec ? data_dir : absolute.string());
  if (name.size() > 200)
    name = name.substr(name.size() - 200);  // the folder's end tells them apart
  return name;
}

std::string encodeChunkCells(const std::vector<TerrainCell>& cells) {
  const std::size_t n = cells.size();
  std::string out(n * 4 * sizeof(float), '\0');
  char* p = out.data();
  auto plane = [&](float TerrainCell::*field) {
    for (const TerrainCell& c : cells) {
      std::memcpy(p, &(c.*field), sizeof(float));
      p += sizeof(float);
    }
  };
  plane(&TerrainCell::height);
  plane(&TerrainCell::confidence);
  plane(&TerrainCell::observed);
  plane(&TerrainCell::obstacles);
  return out;
}

bool decodeChunkCells(const void* data, std::size_t size, int n, std::vector<TerrainCell>& cells) {
  const std::size_t count = n > 0 ? static_cast<std::size_t>(n) * static_cast<std::size_t>(n) : 0;
  if (count == 0 || size != count * 4 * sizeof(float) || data == nullptr) return false;
  // Every cell is written below: a kept array of a chunk the read cache let go of will do.
  if (cells.capacity() < count) {
    std::vector<TerrainCell> kept = ChunkCellBuffers::shared().take(count);
    if (!kept.empty()) cells.swap(kept);
  }
  cells.resize(count);
  const char* p = static_cast<const char*>(data);
  auto plane = [&](float TerrainCell::*field) {
    for (TerrainCell& c : cells) {
      std::memcpy(&(c.*field), p, sizeof(float));
      p += sizeof(float);
    }
  };
  plane(&TerrainCell::height);
  plane(&TerrainCell::confidence);
  plane(&TerrainCell::observed);
  plane(&TerrainCell::obstacles);
  return true;
}

}  // namespace terragrid::store
