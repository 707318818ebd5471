// ChunkReadCache hands the cell arrays of chunks it lets go of to the next decode
// (ChunkCellBuffers), but never one a reader still holds, and a decode into a handed-on array
// gives exactly the stored cells; it keeps a read, and a square of chunks its generation, across a
// commit of other chunks.
#include <gtest/gtest.h>

#include <memory>
#include <vector>

#include "terragrid/store/chunk_cell_buffers.hpp"
#include "terragrid/store/chunk_read_cache.hpp"
#include "terragrid/store/map_store.hpp"

namespace terragrid::store {
namespace {

constexpr int kCells = 32;

std::shared_ptr<TerrainChunk> chunkAt(std::int64_t cx, float value, std::int64_t cy = 0) {
  auto c = std::make_shared<TerrainChunk>();
  c->key = {cx, cy};
  c->cells.assign(kCells * kCells, TerrainCell{});
  for (TerrainCell& cell : c->cells) cell = {value, 0.5f, 1.f, 2.f};
  return c;
}

TEST(ChunkReadCache, AnEvictedChunkNoReaderHoldsGivesItsCellsToTheNextDecode) {
  ChunkCellBuffers& buffers = ChunkCellBuffers::shared();
  while (buffers.held() > 0) buffers.take(0);  // other tests' arrays
  ChunkReadCache cache(2);
  auto first = chunkAt(0, 1.f);
  const TerrainCell* first_cells = first->cells.data();
  cache.insert(std::move(first), cache.generation());
  cache.insert(chunkAt(1, 2.f), cache.generation());
  EXPECT_EQ(buffers.held(), 0u);
  cache.insert(chunkAt(2, 3.f), cache.generation());  // (0, 0) out, least recently used
  EXPECT_EQ(cache.find({0, 0}), nullptr);
  ASSERT_EQ(buffers.held(), 1u);

  // The next decode fills that array with the stored cells, every one of them.
  TerrainChunk stored = *chunkAt(7, -4.25f);
  stored.cells[5] = {9.f, 0.125f, 0.f, 3.f};
  const std::string blob = encodeChunkCells(stored.cells);
  std::vector<TerrainCell> decoded;
  ASSERT_TRUE(decodeChunkCells(blob.data(), blob.size(), kCells, decoded));
  EXPECT_EQ(decoded.data(), first_cells);
  EXPECT_EQ(buffers.held(), 0u);
  ASSERT_EQ(decoded.size(), stored.cells.size());
  for (std::size_t i = 0; i < decoded.size(); ++i) {
    EXPECT_EQ(decoded[i].height, stored.cells[i].height) << i;
    EXPECT_EQ(decoded[i].confidence, stored.cells[i].confidence) << i;
    EXPECT_EQ(decoded[i].observed, stored.cells[i].observed) << i;
    EXPECT_EQ(decoded[i].obstacles, stored.cells[i].obstacles) << i;
  }
}

TEST(ChunkReadCache, AChunkAReaderHoldsKeepsItsCells) {
  ChunkCellBuffers& buffers = ChunkCellBuffers::shared();
  while (buffers.held() > 0) buffers.take(0);
  ChunkReadCache cache(1);
  cache.insert(chunkAt(0, 1.f), cache.generation());
  const std::shared_ptr<const TerrainChunk> reader = cache.find({0, 0});
  ASSERT_NE(reader, nullptr);
  cache.insert(chunkAt(1, 2.f), cache.generation());  // (0, 0) out while the reader holds it
  cache.dropWritten(std::vector<ChunkKey>{{1, 0}});   // and (1, 0), which nobody holds
  EXPECT_EQ(buffers.held(), 1u);                      // only (1, 0)'s array
  ASSERT_EQ(reader->cells.size(), static_cast<std::size_t>(kCells * kCells));
  for (const TerrainCell& c : reader->cells) ASSERT_EQ(c.height, 1.f);
  cache.insert(chunkAt(2, 3.f), cache.generation());
  cache.clear();  // the cleared chunks' arrays too
  EXPECT_EQ(buffers.held(), 2u);
}

TEST(ChunkReadCache, AChunkReadAcrossACommitIsNotKeptAndGivesItsCells) {
  ChunkCellBuffers& buffers = ChunkCellBuffers::shared();
  while (buffers.held() > 0) buffers.take(0);
  ChunkReadCache cache(4);
  const std::uint64_t before = cache.generation();
  cache.dropWritten(std::vector<ChunkKey>{{0, 0}});  // a commit of it between read and insert
  cache.insert(chunkAt(0, 1.f), before);
  EXPECT_EQ(cache.find({0, 0}), nullptr);
  EXPECT_EQ(buffers.held(), 1u);
}

TEST(ChunkReadCache, ACommitElsewhereKeepsAReadAndASquaresGeneration) {
  ChunkReadCache cache(8);
  const std::vector<ChunkKey> square{{0, 0}, {1, 0}, {0, 1}, {1, 1}};
  const std::uint64_t square_before = cache.lastWriteOf(square);
  const std::uint64_t before = cache.generation();
  // The vehicle's checkpoint of chunks 2 to 127 places away, before the read is kept.
  cache.dropWritten(std::vector<ChunkKey>{{2, 0}, {-1, 1}, {5, 9}, {127, 0}, {0, -1}});
  cache.insert(chunkAt(0, 1.f), before);
  EXPECT_NE(cache.find({0, 0}), nullptr) << "a commit of other chunks dropped a good read";
  EXPECT_EQ(cache.lastWriteOf(square), square_before);
  EXPECT_GT(cache.generation(), before);
  // A commit of one chunk of the square changes its generation, and a read of that chunk from
  // before it is not kept.
  const std::uint64_t before_second = cache.generation();
  cache.dropWritten(std::vector<ChunkKey>{{1, 1}});
  EXPECT_GT(cache.lastWriteOf(square), square_before);
  EXPECT_EQ(cache.lastWriteOf(square), cache.generation());
  cache.insert(chunkAt(1, 2.f, 1), before_second);
  EXPECT_EQ(cache.find({1, 1}), nullptr);
  // A chunk 128 places away shares the stamp: its write counts as the square's (more reads,
  // never a stale one), and so does a clear.
  const std::uint64_t shared = cache.lastWriteOf(square);
  cache.dropWritten(std::vector<ChunkKey>{{128, -128}});
  EXPECT_GT(cache.lastWriteOf(square), shared);
  const std::uint64_t before_clear = cache.lastWriteOf({{40, 40}});
  cache.clear();
  EXPECT_GT(cache.lastWriteOf({{40, 40}}), before_clear);
  EXPECT_EQ(cache.find({0, 0}), nullptr);
}

TEST(ChunkReadCache, ACommitThatWroteNoChunkKeepsTheGeneration) {
  ChunkReadCache cache(4);
  const std::uint64_t before = cache.generation();
  cache.dropWritten(std::vector<ChunkKey>{});  // obstacle regions alone, or nothing
  EXPECT_EQ(cache.generation(), before);
  cache.insert(chunkAt(0, 1.f), before);  // a read before that commit is still good
  EXPECT_NE(cache.find({0, 0}), nullptr);
  cache.dropWritten(std::vector<ChunkKey>{{5, 5}});  // one chunk, held by nobody: a new generation
  EXPECT_NE(cache.generation(), before);
}

}  // namespace
}  // namespace terragrid::store
