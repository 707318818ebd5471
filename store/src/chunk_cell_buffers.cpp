#include "terragrid/store/chunk_cell_buffers.hpp"

#include "terragrid/wait_account.hpp"

namespace terragrid::store {

ChunkCellBuffers& ChunkCellBuffers::shared() {
  static ChunkCellBuffers buffers;
  return buffers;
}

void ChunkCellBuffers::give(std::vector<TerrainCell>&& cells) {
  if (cells.capacity() == 0) return;
  std::vector<TerrainCell> mine = std::move(cells);
  TimedLock lock(mutex_, "cell_buffers");
  if (kept_.size() < kKept) kept_.push_back(std::move(mine));
}  // else freed here, after the lock

std::vector<TerrainCell> ChunkCellBuffers::take(std::size_t count) {
  std::vector<TerrainCell> out;
  {
    TimedLock lock(mutex_, "cell_buffers");
    if (kept_.empty() || kept_.back().capacity() < count) return out;
    out = std::move(kept_.back());
    kept_.pop_back();
  }
  out.resize(count);
  return out;
}

std::size_t ChunkCellBuffers::held() const {
  std::lock_guard lock(mutex_);
  return kept_.size();
}

}  // namespace terragrid::store
