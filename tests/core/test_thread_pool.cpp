#include <gtest/gtest.h>

#include <atomic>
#include <vector>

#include "thread_pool.hpp"  // core/src: internal to terragrid_core

using terragrid::ThreadPool;

TEST(ThreadPool, RunsEveryTaskExactlyOnceForAnyThreadCount) {
  for (int threads : {1, 2, 3, 8}) {
    ThreadPool pool(threads);
    EXPECT_EQ(pool.size(), threads);
    for (int round = 0; round < 200; ++round) {
      const int tasks = 1 + round % 17;
      std::vector<int> hits(static_cast<std::size_t>(tasks), 0);
      pool.run(tasks, [&](int t) { hits[static_cast<std::size_t>(t)] += 1; });
      for (int t = 0; t < tasks; ++t) ASSERT_EQ(hits[static_cast<std::size_t>(t)], 1) << threads;
    }
  }
}

TEST(ThreadPool, ReturnsOnlyWhenAllTasksAreDone) {
  ThreadPool pool(4);
  std::atomic<int> done{0};
  for (int round = 0; round < 100; ++round) {
    pool.run(8, [&](int) { done.fetch_add(1); });
    ASSERT_EQ(done.load(), 8 * (round + 1));
  }
  pool.run(0, [&](int) { done.fetch_add(1000); });
  EXPECT_EQ(done.load(), 800);
}
