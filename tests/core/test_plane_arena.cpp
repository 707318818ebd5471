#include <gtest/gtest.h>

#include <cstdint>
#include <filesystem>
#include <numeric>

#include "terragrid/config.hpp"
#include "terragrid/ground_segmenter.hpp"
#include "terragrid/plane_arena.hpp"

using terragrid::Plane;
using terragrid::PlaneArena;
using terragrid::planeIn;

namespace {
constexpr std::size_t kMiB = std::size_t{1} << 20;
}

TEST(PlaneArena, HandsOutAlignedBlocksInOrderUntilSealed) {
  PlaneArena arena(8 * kMiB);
  Plane<float> a = planeIn<float>(&arena);
  Plane<std::uint8_t> b = planeIn<std::uint8_t>(&arena);
  a.assign(1000, 1.5f);
  b.assign(3, 7);
  const bool mapped = arena.reserved();  // Linux, no AddressSanitizer
  if (mapped) {
    ASSERT_TRUE(arena.holds(a.data()));
    ASSERT_TRUE(arena.holds(b.data()));
    EXPECT_EQ(reinterpret_cast<std::uintptr_t>(a.data()) % (2 * kMiB),
              0u);  // the reservation's start
    EXPECT_EQ(reinterpret_cast<std::uintptr_t>(b.data()) % 64, 0u);
    EXPECT_EQ(static_cast<const void*>(b.data()),
              static_cast<const void*>(reinterpret_cast<const char*>(a.data()) + 4000 + 32));
    EXPECT_EQ(arena.mappedBytes(), 4032u + 3u);
    EXPECT_EQ(terragrid::heapBytes(a), 0u);
  }
  arena.seal();
  // Sealed: the rest of the reservation is gone, a new block (or a plane's growth) is the heap's.
  Plane<float> c = planeIn<float>(&arena);
  c.assign(10, 2.f);
  EXPECT_FALSE(arena.holds(c.data()));
  EXPECT_EQ(terragrid::heapBytes(c), c.capacity() * sizeof(float));
  a.resize(5000, 3.f);
  EXPECT_FALSE(arena.holds(a.data()));
  EXPECT_EQ(a[999], 1.5f);
  EXPECT_EQ(a[4999], 3.f);
  if (mapped) {
    EXPECT_EQ(arena.mappedBytes(), 4096u);  // 4035 bytes used, rounded up to a page
    EXPECT_EQ(arena.hugeBytes(), 0u);       // less than one 2 MiB page: none marked
  }
}

TEST(PlaneArena, SealKeepsTheValuesAndAsksForTheWhole2MiBPages) {
  PlaneArena arena(16 * kMiB);
  Plane<std::uint32_t> p = planeIn<std::uint32_t>(&arena);
  const std::size_t n = (5 * kMiB + 100) / sizeof(std::uint32_t);
  p.resize(n);
  std::iota(p.begin(), p.end(), 0u);
  const bool mapped = arena.reserved();
  arena.seal();
  for (std::size_t i = 0; i < n; i += 997) ASSERT_EQ(p[i], i);
  EXPECT_EQ(p[n - 1], n - 1);
  if (mapped) {
    EXPECT_TRUE(arena.holds(p.data()));
    // The last partial 2 MiB stays on 4 KiB pages (a kernel without transparent huge pages
    // refuses the mark).
    const bool thp = std::filesystem::exists("/sys/kernel/mm/transparent_hugepage/enabled");
    EXPECT_EQ(arena.hugeBytes(), thp ? 4 * kMiB : 0u);
    EXPECT_EQ(arena.mappedBytes(), (n * 4 + 4095) / 4096 * 4096);
  }
}

TEST(PlaneArena, ACopyIsOnTheHeapAndTooLargeABlockTakesTheHeap) {
  PlaneArena arena(2 * kMiB);
  Plane<float> a = planeIn<float>(&arena);
  a.assign(4 * kMiB / sizeof(float), 1.f);  // more than the reservation
  EXPECT_FALSE(arena.holds(a.data()));
  Plane<float> b = planeIn<float>(&arena);
  b.assign(100, 2.f);
  const Plane<float> copy = b;
  EXPECT_FALSE(arena.holds(copy.data()));
  EXPECT_EQ(copy, b);
  EXPECT_EQ(arena.holds(b.data()), arena.reserved());
}

// The segmenter's planes are the arena's: memoryBytes counts the arena's mapped bytes once (its
// padding included), not the planes' capacities again.
TEST(PlaneArena, SegmenterStateIsCountedOnce) {
  terragrid::Config config;
  terragrid::GroundSegmenter seg{config};
  const std::size_t cells = static_cast<std::size_t>(config.gridCells()) * config.gridCells();
  // Four grid layers and the cell records alone are 4 · 4 + 16 bytes a cell.
  EXPECT_GT(seg.memoryBytes(), cells * 32);
  EXPECT_LT(seg.memoryBytes(), 20u * 1000 * 1000);
}
