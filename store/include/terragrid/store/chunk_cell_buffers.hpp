#pragma once
// ChunkCellBuffers: the cell arrays of decoded chunks the read cache let go of (ChunkReadCache's
// evictions and drops), handed to the next chunk decode (decodeChunkCells) instead of freed and
// allocated again.
//
// Why: the map keeper gives freed pages back to the kernel (MapKeeper::releaseFreedMemory, every
// checkpoint interval: glibc's malloc_trim until the tenth session, jemalloc's decay since), so a
// far tile's 64-81 chunk decodes after a trim (16 KiB each, reusing the evicted chunks' freed
// memory) took ~256 fresh page faults, ~15 us each on this VM: a third of the first tile after it
// (docs/benchmarks.md, issue 12, seventh session). Kept arrays are allocated memory: resident.
//
// Process-wide (every backend decodes through decodeChunkCells), bounded to kKept arrays
// (~2 MiB of 32 x 32 chunks). Thread-safe.
#include <cstddef>
#include <mutex>
#include <vector>

#include "terragrid/store/map_store.hpp"

namespace terragrid::store {

class ChunkCellBuffers {
 public:
  static constexpr std::size_t kKept = 128;
  static ChunkCellBuffers& shared();

  // Keeps `cells`' allocation (its contents are not kept) while fewer than kKept are held.
  void give(std::vector<TerrainCell>&& cells);
  // A kept allocation of at least `count` cells (resized to `count`, values unspecified), or
  // an empty vector when none is held.
  std::vector<TerrainCell> take(std::size_t count);
  std::size_t held() const;

 private:
  mutable std::mutex mutex_;
  std::vector<std::vector<TerrainCell>> kept_;
};

}  // namespace terragrid::store
