#include "terragrid/store/map_store.hpp"

#include <unistd.h>

#if defined(__SSE2__)
#include <xmmintrin.h>
#endif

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

void StoreBatch::eachChunkBlob(std::string& blob,
                               const std::function<void(const ChunkKey&, double, const std::string&,
                                                        const std::string&)>& put) const {
  for (const TerrainChunk& chunk : chunks) {
    encodeChunkCellsInto(chunk.cells, blob);
    put(chunk.key, chunk.updated_s, blob, chunk.vehicle);
  }
  for (const ChunkSource& source : chunk_sources) {
    blob.clear();
    double updated_s = 0.0;
    if (source.bytes(blob, updated_s)) put(source.key, updated_s, blob, source.vehicle);
  }
}

std::string encodeChunkCells(const std::vector<TerrainCell>& cells) {
  std::string out;
  encodeChunkCellsInto(cells, out);
  return out;
}

void encodeChunkCellsInto(const std::vector<TerrainCell>& cells, std::string& out) {
  const std::size_t n = cells.size();
  out.resize(n * 4 * sizeof(float));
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
  // The four planes (height, confidence, observed, obstacles: count floats each) into the cells'
  // four fields; four cells at a time as a 4 x 4 transpose on SSE lanes (moves only, the same
  // bits), a far tile's 64 decodes were 8 % of its CPU one field at a time.
  std::size_t i = 0;
#if defined(__SSE2__)
  static_assert(sizeof(TerrainCell) == 4 * sizeof(float));
  const float* h = reinterpret_cast<const float*>(p);
  const std::size_t plane = count;
  float* out = &cells.data()->height;
  for (; i + 4 <= count; i += 4) {
    __m128 a = _mm_loadu_ps(h + i), b = _mm_loadu_ps(h + plane + i);
    __m128 c = _mm_loadu_ps(h + 2 * plane + i), d = _mm_loadu_ps(h + 3 * plane + i);
    _MM_TRANSPOSE4_PS(a, b, c, d);
    _mm_storeu_ps(out + 4 * i, a);
    _mm_storeu_ps(out + 4 * i + 4, b);
    _mm_storeu_ps(out + 4 * i + 8, c);
    _mm_storeu_ps(out + 4 * i + 12, d);
  }
#endif
  auto field = [&](std::size_t plane_index, float TerrainCell::*f) {
    for (std::size_t j = i; j < count; ++j)
      std::memcpy(&(cells[j].*f), p + (plane_index * count + j) * sizeof(float), sizeof(float));
  };
  field(0, &TerrainCell::height);
  field(1, &TerrainCell::confidence);
  field(2, &TerrainCell::observed);
  field(3, &TerrainCell::obstacles);
  return true;
}

}  // namespace terragrid::store
