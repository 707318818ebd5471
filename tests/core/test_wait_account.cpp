// WaitAccount and ThreadClock: a request thread's wall time split into CPU, run-queue delay and
// sleep, and the sleep by named waits (a mutex another thread holds, a section that blocks).
#include <gtest/gtest.h>

#include <chrono>
#include <cstring>
#include <mutex>
#include <thread>

#include "terragrid/wait_account.hpp"

namespace terragrid {
namespace {

using namespace std::chrono_literals;

double waitOf(const char* name) {
  const WaitAccount::Entry* e = WaitAccount::entries();
  for (int i = 0; i < WaitAccount::kNames && e[i].name; ++i)
    if (std::strcmp(e[i].name, name) == 0) return e[i].ms;
  return 0.0;
}

TEST(WaitAccount, ALockHeldByAnotherThreadIsSleepUnderItsName) {
  std::mutex m;
  std::mutex started;
  started.lock();
  std::thread holder([&] {
    std::lock_guard hold(m);
    started.unlock();
    std::this_thread::sleep_for(80ms);
  });
  started.lock();  // the holder has m
  WaitAccount::start();
  const ThreadClock before = ThreadClock::now();
  { TimedLock lock(m, "held"); }
  const ThreadClock after = ThreadClock::now();
  holder.join();
  started.unlock();
  const double held = waitOf("held");
  EXPECT_GT(held, 40.0);  // most of the holder's 80 ms
  EXPECT_LE(held, after.wallMsSince(before) + 1e-6);
  EXPECT_STREQ(WaitAccount::largest().name, "held");
  // A free mutex adds nothing.
  { TimedLock lock(m, "free"); }
  EXPECT_EQ(waitOf("free"), 0.0);
  // start() empties the account.
  WaitAccount::start();
  EXPECT_EQ(WaitAccount::largest().name, nullptr);
  EXPECT_EQ(waitOf("held"), 0.0);
}

TEST(WaitAccount, ASectionThatSleepsCountsItsSleepNotItsCpu) {
  WaitAccount::start();
  {
    SleepSection s("nap");
    std::this_thread::sleep_for(30ms);
  }
  EXPECT_GT(waitOf("nap"), 20.0);
  {
    SleepSection s("spin");
    const auto until = std::chrono::steady_clock::now() + 30ms;
    volatile unsigned x = 0;
    while (std::chrono::steady_clock::now() < until) x = x + 1;
  }
  // Busy for 30 ms: its time is CPU (and run queue when the machine is loaded), not sleep.
  EXPECT_LT(waitOf("spin"), 10.0);
}

TEST(ThreadClock, WallIsCpuPlusRunQueuePlusSleep) {
  const ThreadClock start = ThreadClock::now();
  std::this_thread::sleep_for(20ms);
  const auto until = std::chrono::steady_clock::now() + 20ms;
  volatile unsigned x = 0;
  while (std::chrono::steady_clock::now() < until) x = x + 1;
  const ThreadClock end = ThreadClock::now();
  const double wall = end.wallMsSince(start), cpu = end.cpuMsSince(start);
  const double runq = end.runqMsSince(start), sleep = end.sleepMsSince(start);
  EXPECT_GE(wall, 40.0);
  EXPECT_GT(cpu, 0.0);
  EXPECT_GE(runq, 0.0);
  EXPECT_GE(sleep, 15.0);
  EXPECT_NEAR(cpu + runq + sleep, wall, 0.5);
}

// Several names keep their own sums; past kNames the last entry takes the rest.
TEST(WaitAccount, NamesKeepTheirOwnSums) {
  static const char* const kNames[] = {"a", "b", "c", "d", "e", "f", "g",
                                       "h", "i", "j", "k", "l", "m", "n"};
  WaitAccount::start();
  for (const char* n : kNames) WaitAccount::add(n, 1.0);
  WaitAccount::add("a", 2.0);
  EXPECT_EQ(waitOf("a"), 3.0);
  EXPECT_EQ(waitOf("b"), 1.0);
  EXPECT_EQ(WaitAccount::entries()[WaitAccount::kNames - 1].ms, 3.0);  // l, m and n
  EXPECT_STREQ(WaitAccount::largest().name, "a");
  WaitAccount::add("b", -1.0);  // nothing negative
  EXPECT_EQ(waitOf("b"), 1.0);
  WaitAccount::start();
}

}  // namespace
}  // namespace terragrid
