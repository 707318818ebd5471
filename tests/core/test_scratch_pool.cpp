// ScratchPool: an object comes back to the pool when its last pointer goes, is handed out again
// (its buffers' capacity kept), at most `keep` idle are kept, and one outliving its pool is freed.
#include <gtest/gtest.h>

#include <atomic>
#include <thread>
#include <vector>

#include "terragrid/scratch_pool.hpp"

namespace terragrid {
namespace {

TEST(ScratchPool, AReleasedObjectIsHandedOutAgainWithItsCapacity) {
  ScratchPool<std::vector<float>> pool(2);
  const std::vector<float>* first = nullptr;
  {
    auto a = pool.take();
    a->assign(65536, 1.f);
    first = a.get();
    EXPECT_EQ(pool.idle(), 0u);
  }
  EXPECT_EQ(pool.idle(), 1u);
  auto b = pool.take();
  EXPECT_EQ(b.get(), first);
  EXPECT_GE(b->capacity(), 65536u);  // the buffer stayed allocated (not given back, not shrunk)
  auto c = pool.take();              // none idle: a new one
  EXPECT_NE(c.get(), first);
  EXPECT_TRUE(c->empty());
}

TEST(ScratchPool, KeepsAtMostKeepIdleObjects) {
  ScratchPool<std::vector<float>> pool(2);
  {
    std::vector<std::shared_ptr<std::vector<float>>> taken;
    for (int i = 0; i < 5; ++i) taken.push_back(pool.take());
    auto copy = taken.front();  // a second pointer: back only when both are gone
    taken.clear();
    EXPECT_EQ(pool.idle(), 2u);
  }
  EXPECT_EQ(pool.idle(), 2u);
}

TEST(ScratchPool, AnObjectOutlivingItsPoolIsFreed) {
  std::shared_ptr<std::vector<float>> held;
  {
    ScratchPool<std::vector<float>> pool(2);
    held = pool.take();
    held->assign(1024, 2.f);
  }
  held.reset();  // the pool is gone: deleted (ASan/LSan would report a leak or a use after free)
  SUCCEED();
}

TEST(ScratchPool, ThreadsTakeAndReturnDistinctObjects) {
  ScratchPool<std::vector<int>> pool(3);
  std::vector<std::thread> threads;
  std::atomic<int> shared_object{0};
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&, t] {
      for (int i = 0; i < 2000; ++i) {
        auto p = pool.take();
        // Nobody else holds it: what this thread writes is what it reads.
        p->assign(16, t);
        for (int v : *p)
          if (v != t) shared_object.fetch_add(1);
      }
    });
  for (auto& th : threads) th.join();
  EXPECT_EQ(shared_object.load(), 0);
  EXPECT_LE(pool.idle(), 3u);
  EXPECT_GE(pool.idle(), 1u);
}

}  // namespace
}  // namespace terragrid
