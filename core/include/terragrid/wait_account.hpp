#pragma once
// What a request's thread waited for, by name (issue 12's far tile under ingest: its handler's
// wall time less its CPU was ~9 ms in the slowest 5 %, "a lock or a core", not told apart).
//
// A thread's wall time over a stretch of work is its CPU time, plus its run-queue delay (runnable
// but waiting for a core: /proc/thread-self/schedstat's second field, kept by the scheduler per
// thread), plus sleep (blocked on a lock, I/O or a timer). ThreadClock reads all three; the
// WaitAccount of the calling thread sums the sleep of named waits: a TimedLock's wait for its
// mutex (only when try_lock fails, so an uncontended lock costs nothing more) and a
// SleepSection's sleep over a call into a library that may block inside (SQLite's reads and its
// busy sleeps). A request handler starts the account, and reads what it holds at its end.
#include <cstdint>
#include <utility>

namespace terragrid {

struct ThreadClock {
  std::int64_t wall_ns = 0;  // steady clock
  std::int64_t cpu_ns = 0;   // this thread's CPU time
  std::int64_t runq_ns = 0;  // this thread's time runnable but not running, since it started
  static ThreadClock now();
  // Milliseconds since `start` (both this thread's): wall, CPU, run queue, and the rest, sleep.
  double wallMsSince(const ThreadClock& start) const {
    return 1e-6 * double(wall_ns - start.wall_ns);
  }
  double cpuMsSince(const ThreadClock& start) const { return 1e-6 * double(cpu_ns - start.cpu_ns); }
  double runqMsSince(const ThreadClock& start) const {
    return 1e-6 * double(runq_ns - start.runq_ns);
  }
  double sleepMsSince(const ThreadClock& start) const;
};

class WaitAccount {
 public:
  static constexpr int kNames = 12;
  struct Entry {
    const char* name = nullptr;  // a string literal: entries are told apart by its address
    double ms = 0.0;
  };
  // The calling thread's account, emptied (a request starts).
  static void start();
  // `ms` of sleep under `name` (a literal) to the calling thread's account.
  static void add(const char* name, double ms);
  // The calling thread's entries (at most kNames; the ones after the last are unnamed).
  static const Entry* entries();
  // The largest entry (name null when none waited).
  static Entry largest();
};

// Takes a lock through `take` (try_lock or try_lock_shared first, then lock or lock_shared): only
// when the try fails is the wait for it timed, and its sleep (not its run-queue delay) goes to
// the calling thread's account under `name`.
template <class TryTake, class Take>
void takeTimed(TryTake&& try_take, Take&& take, const char* name) {
  if (try_take()) return;
  const ThreadClock start = ThreadClock::now();
  take();
  WaitAccount::add(name, ThreadClock::now().sleepMsSince(start));
}

// A lock_guard that adds its wait for the mutex to the calling thread's account under `name`.
template <class Mutex>
class TimedLock {
 public:
  TimedLock(Mutex& m, const char* name) : m_(m) {
    takeTimed([&] { return m_.try_lock(); }, [&] { m_.lock(); }, name);
  }
  ~TimedLock() { m_.unlock(); }
  TimedLock(const TimedLock&) = delete;
  TimedLock& operator=(const TimedLock&) = delete;

 private:
  Mutex& m_;
};

// The same for a reader's shared hold of a shared mutex (a writer's exclusive hold keeps it out).
template <class SharedMutex>
class TimedSharedLock {
 public:
  TimedSharedLock(SharedMutex& m, const char* name) : m_(m) {
    takeTimed([&] { return m_.try_lock_shared(); }, [&] { m_.lock_shared(); }, name);
  }
  ~TimedSharedLock() { m_.unlock_shared(); }
  TimedSharedLock(const TimedSharedLock&) = delete;
  TimedSharedLock& operator=(const TimedSharedLock&) = delete;

 private:
  SharedMutex& m_;
};

// The calling thread's sleep over this object's life, to its account under `name`.
class SleepSection {
 public:
  explicit SleepSection(const char* name) : name_(name), start_(ThreadClock::now()) {}
  ~SleepSection() { WaitAccount::add(name_, ThreadClock::now().sleepMsSince(start_)); }
  SleepSection(const SleepSection&) = delete;
  SleepSection& operator=(const SleepSection&) = delete;

 private:
  const char* name_;
  ThreadClock start_;
};

}  // namespace terragrid
