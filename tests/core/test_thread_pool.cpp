#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <stdexcept>
#include <thread>
#include <vector>
#ifdef __linux__
#include <pthread.h>
#include <sched.h>
#endif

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

TEST(ThreadPool, AHeldPoolRunsEveryTaskOnceAlsoAfterItsWorkersSlept) {
  // Every 10th scan is followed by 3 ms without a hold: the workers fall asleep, and the next
  // hold and run must wake them (a lost wake-up hangs here, a double claim fails the hits).
  for (int threads : {2, 3}) {
    ThreadPool pool(threads);
    std::atomic<int> done{0};
    for (int scan = 0; scan < 50; ++scan) {
      pool.hold();
      for (int run = 0; run < 10; ++run) {
        const int tasks = 1 + (scan + run) % 9;
        std::vector<int> hits(static_cast<std::size_t>(tasks), 0);
        pool.runOnThreads(tasks, [&](int t, int thread) {
          ASSERT_GE(thread, 0);
          ASSERT_LT(thread, threads);
          hits[static_cast<std::size_t>(t)] += 1;
          done.fetch_add(1);
        });
        for (int t = 0; t < tasks; ++t) ASSERT_EQ(hits[static_cast<std::size_t>(t)], 1);
      }
      pool.release();
      if (scan % 10 == 0) std::this_thread::sleep_for(std::chrono::milliseconds(3));
    }
    int expected = 0;
    for (int scan = 0; scan < 50; ++scan)
      for (int run = 0; run < 10; ++run) expected += 1 + (scan + run) % 9;
    EXPECT_EQ(done.load(), expected);
  }
}

TEST(ThreadPool, RunAlongsideRunsTheCallersPartOnTheCallingThreadBesideEveryTask) {
  for (int threads : {1, 2, 4}) {
    ThreadPool pool(threads);
    pool.hold();
    for (int round = 0; round < 100; ++round) {
      const int tasks = threads == 1 ? 1 : threads - 1 + round % 3;
      std::vector<int> hits(static_cast<std::size_t>(tasks), 0);
      std::thread::id own_thread;
      int own_runs = 0;
      pool.runAlongside(
          tasks, [&](int t, int) { hits[static_cast<std::size_t>(t)] += 1; },
          [&] {
            own_thread = std::this_thread::get_id();
            ++own_runs;
          });
      ASSERT_EQ(own_runs, 1);
      ASSERT_EQ(own_thread, std::this_thread::get_id());
      for (int t = 0; t < tasks; ++t) ASSERT_EQ(hits[static_cast<std::size_t>(t)], 1) << threads;
    }
    pool.release();
  }
}

// spinUntil, the one watch loop of the pool and the segmenter's bands: true as soon as another
// thread makes the condition hold; false once the time is up (never before it), having looked
// more than once.
TEST(ThreadPool, SpinUntilSeesAnotherThreadsStoreAndGivesUpOnlyAfterItsTime) {
  std::atomic<bool> flag{false};
  std::thread setter([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
    flag.store(true, std::memory_order_release);
  });
  // Ten seconds: a descheduled setter is late, not lost.
  EXPECT_TRUE(
      ThreadPool::spinUntil([&] { return flag.load(std::memory_order_acquire); }, 10'000'000'000));
  setter.join();

  int looks = 0;
  const std::int64_t start = ThreadPool::nowNs();
  EXPECT_FALSE(ThreadPool::spinUntil([&] { return ++looks < 0; }, 1'000'000));
  EXPECT_GE(ThreadPool::nowNs() - start, 1'000'000);
  EXPECT_GT(looks, 64);
  // A condition that holds at once is looked at once.
  looks = 0;
  EXPECT_TRUE(ThreadPool::spinUntil([&] { return ++looks > 0; }, 0));
  EXPECT_EQ(looks, 1);
}

TEST(ThreadPool, AHoldIsReleasedWhenItsScopeEndsAlsoByAnException) {
  ThreadPool pool(2);
  try {
    ThreadPool::Hold held(pool);
    EXPECT_TRUE(pool.holding());
    std::atomic<int> done{0};
    pool.run(4, [&](int) { done.fetch_add(1); });
    EXPECT_EQ(done.load(), 4);
    throw std::runtime_error("a bad scan");
  } catch (const std::runtime_error&) {
  }
  EXPECT_FALSE(pool.holding());
  {
    ThreadPool::Hold held(pool);
    EXPECT_TRUE(pool.holding());
  }
  EXPECT_FALSE(pool.holding());
}

#ifdef __linux__
// A woken worker is placed away from its waker's CPU by narrowing its mask for the wake-up only
// (thread_pool.hpp): after every wake-up its mask is its own again, and a mask it was given
// from outside (here: inherited from the thread that made the pool) is neither widened nor lost.
namespace {
// The worker's mask after `pool` woke it from sleep (hold() after the worker slept) and a run
// it took a task of has returned: the first task a worker (thread != 0) runs names its thread,
// whose mask is read once the run is over. Read then, not from inside the task: the waker puts the
// mask back right after its notify_all, while the woken worker may already be running its task
// on the other CPU (a read there could see the narrowed mask of the wake-up); by the time the run
// returns, the waker (the caller of every wake-up here) has put it back.
cpu_set_t workerMaskAfterWake(ThreadPool& pool) {
  cpu_set_t seen;
  CPU_ZERO(&seen);
  for (int round = 0; round < 3; ++round) {
    std::this_thread::sleep_for(std::chrono::milliseconds(5));  // past kHoldSpinNs: asleep
    ThreadPool::Hold held(pool);
    std::atomic<bool> reported{false};
    pthread_t worker{};
    // Bounded: a worker that never takes a task within 10 s fails the test, not hangs it.
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (!reported.load() && std::chrono::steady_clock::now() < deadline) {
      pool.runOnThreads(64, [&](int, int thread) {
        if (thread == 0 || reported.load()) return;
        worker = pthread_self();
        reported.store(true);
      });
    }
    EXPECT_TRUE(reported.load()) << "no worker took a task within 10 s";
    if (!reported.load()) break;
    CPU_ZERO(&seen);
    EXPECT_EQ(pthread_getaffinity_np(worker, sizeof(seen), &seen), 0);
  }
  return seen;
}
}  // namespace

TEST(ThreadPool, AWokenWorkersCpuMaskIsItsOwnAgainAfterTheWakeUp) {
  cpu_set_t process;
  ASSERT_EQ(pthread_getaffinity_np(pthread_self(), sizeof(process), &process), 0);
  {
    ThreadPool pool(2);
    const cpu_set_t seen = workerMaskAfterWake(pool);
    EXPECT_TRUE(CPU_EQUAL(&seen, &process)) << CPU_COUNT(&seen) << " of " << CPU_COUNT(&process);
  }
  // One CPU given from outside: the worker keeps exactly that one (nothing to place it away on).
  cpu_set_t one;
  CPU_ZERO(&one);
  for (int c = 0; c < CPU_SETSIZE; ++c) {
    if (CPU_ISSET(c, &process)) {
      CPU_SET(c, &one);
      break;
    }
  }
  ASSERT_EQ(pthread_setaffinity_np(pthread_self(), sizeof(one), &one), 0);
  {
    ThreadPool pool(2);  // its worker inherits the one CPU
    const cpu_set_t seen = workerMaskAfterWake(pool);
    EXPECT_TRUE(CPU_EQUAL(&seen, &one));
  }
  ASSERT_EQ(pthread_setaffinity_np(pthread_self(), sizeof(process), &process), 0);
}
#endif
