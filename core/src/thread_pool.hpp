#pragma once
// A fixed pool of worker threads for the segmenter's data-parallel steps. run(tasks, fn) calls
// fn(task) for task in [0, tasks) (at most 32767) across the workers and the calling thread, and
// returns when all are done. Tasks must write disjoint outputs; the result then does not depend
// on which thread ran which task. runOnThreads(tasks, fn) calls fn(task, thread), thread in
// [0, size()) (0: the calling thread), for scratch a thread reuses from one task to its next.
//
// Waiting: between hold() and release() (a scan: a burst of runs with short serial parts
// between them) an idle worker watches for the next run instead of sleeping, at most
// kHoldSpinNs without one; outside a hold it sleeps at once. The calling thread watches for the
// last task's end for kCallerSpinNs before it sleeps. A run then costs no futex wake-up of a
// sleeping thread (bench_threading's BM_ThreadPoolHandOff: 24 µs a run when both sleep, under
// SCHED_FIFO on this 2-core VM) and the worker starts its task when the caller starts its own.
//
// Where a woken worker runs (Linux): the kernel places a woken thread on an idle CPU if it sees
// one, else beside its waker, where it waits for the caller's own part to end (a paced server's
// other CPU is seldom idle: the octree's threads, the HTTP thread going to sleep, another
// process). The waker therefore leaves its own CPU out of the sleeping workers' masks for the
// wake-up only and puts their masks back right after it: the placement is made, no thread stays
// pinned, and a worker can still leave a CPU that another thread takes.
#include <atomic>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <mutex>
#include <thread>
#include <type_traits>
#include <vector>

namespace terragrid {

class ThreadPool {
 public:
  explicit ThreadPool(int threads);
  ~ThreadPool();
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int size() const { return static_cast<int>(workers_.size()) + 1; }
  // One step of a wait for another thread (the CPU's pause).
  static void relax();
  // The steady clock in nanoseconds.
  static std::int64_t nowNs();
  // Watches done() with a pause between looks until it holds (true) or `ns` nanoseconds passed
  // (false; the clock is read every 64 looks). The pool's own watches and the segmenter's wait
  // for another thread's band are this one loop.
  template <typename Pred>
  static bool spinUntil(Pred&& done, std::int64_t ns) {
    if (done()) return true;
    const std::int64_t until = nowNs() + ns;
    for (int spins = 1;; ++spins) {
      relax();
      if (done()) return true;
      if ((spins & 63) == 0 && nowNs() > until) return false;
    }
  }
  // No allocation: the callable is referenced, not copied.
  template <typename F>
  void run(int tasks, F&& fn) {
    using Fn = std::remove_reference_t<F>;
    runTasks(
        tasks, [](void* f, int task, int) { (*static_cast<Fn*>(f))(task); },
        const_cast<void*>(static_cast<const void*>(&fn)));
  }
  template <typename F>
  void runOnThreads(int tasks, F&& fn) {
    using Fn = std::remove_reference_t<F>;
    runTasks(
        tasks, [](void* f, int task, int thread) { (*static_cast<Fn*>(f))(task, thread); },
        const_cast<void*>(static_cast<const void*>(&fn)));
  }

  // The calling thread runs own() while the workers run fn(task, thread) for task in [0,
  // tasks); then it takes the tasks no worker has claimed, and returns when all are done. For a
  // serial part the caller must run itself (the spiral) beside work that only the others need
  // to do: its wait at the end is then for tasks that began when it did.
  template <typename F, typename Own>
  void runAlongside(int tasks, F&& fn, Own&& own) {
    using Fn = std::remove_reference_t<F>;
    using OwnFn = std::remove_reference_t<Own>;
    runTasks(
        tasks, [](void* f, int task, int thread) { (*static_cast<Fn*>(f))(task, thread); },
        const_cast<void*>(static_cast<const void*>(&fn)),
        [](void* f) { (*static_cast<OwnFn*>(f))(); },
        const_cast<void*>(static_cast<const void*>(&own)));
  }

  // A burst of runs follows: sleeping workers are woken now (their wake-up overlaps the caller's
  // serial work before the first run) and watch for runs until release() (or kHoldSpinNs
  // without one). Called by the thread that calls run().
  void hold();
  // The burst is over: idle workers sleep.
  void release() { holding_.store(false, std::memory_order_relaxed); }
  bool holding() const { return holding_.load(std::memory_order_relaxed); }
  // hold() … release() as a scope: an early return or an exception releases the pool.
  class Hold {
   public:
    explicit Hold(ThreadPool& pool) : pool_(pool) { pool_.hold(); }
    ~Hold() { pool_.release(); }
    Hold(const Hold&) = delete;
    Hold& operator=(const Hold&) = delete;

   private:
    ThreadPool& pool_;
  };

  // A worker's watch without a run: longer ones (2 ms) kept a core from the server's far tiles
  // while a scan was segmented (cold far tile p95 11.38 against 8.39 ms at 50 µs).
  static constexpr std::int64_t kHoldSpinNs = 50'000;
  static constexpr std::int64_t kCallerSpinNs = 200'000;  // the caller's watch for the last task

 private:
  using Trampoline = void (*)(void*, int, int);
  // The claim word: the run's generation (high 32 bits), its task count (16), the next task (16).
  static constexpr std::uint64_t kTaskBits = 16;
  static constexpr int kMaxTasks = (1 << (kTaskBits - 1)) - 1;  // the next task's bits hold
                                                                // every thread's last claim
  static std::uint32_t generationOf(std::uint64_t w) { return static_cast<std::uint32_t>(w >> 32); }

  using OwnTrampoline = void (*)(void*);
  void runTasks(int tasks, Trampoline call, void* fn, OwnTrampoline own_call = nullptr,
                void* own = nullptr);
  void workerLoop(int thread);
  // Claims and runs tasks until none is left; returns the generation of the last word it saw.
  std::uint32_t drain(int thread);
  void wakeSleepers();

  std::vector<std::thread> workers_;
  // A worker's mask read before its wake-up and put back after it (wakeSleepers); one per
  // worker, allocated once. Raw bytes: sized for the platform's cpu_set_t in the .cpp.
  std::vector<std::uint64_t> masks_;
  alignas(64) std::atomic<std::uint64_t> work_{0};
  alignas(64) std::atomic<int> pending_{0};
  alignas(64) std::atomic<bool> holding_{false};
  std::atomic<std::uint32_t> hold_epoch_{0};
  std::atomic<int> sleepers_{0};            // workers asleep on wake_ (or about to be)
  std::atomic<bool> caller_asleep_{false};  // the caller asleep on done_ (or about to be)
  std::atomic<bool> stop_{false};
  Trampoline call_ = nullptr;  // the run's, written before work_ publishes it
  void* fn_ = nullptr;
  std::uint32_t generation_ = 0;  // the caller's
  std::mutex mutex_;
  std::condition_variable wake_;
  std::condition_variable done_;
};

}  // namespace terragrid
