#include "thread_pool.hpp"

#include <chrono>
#include <stdexcept>

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#endif
#ifdef __linux__
#include <pthread.h>
#include <sched.h>

#include <cstring>
#endif

namespace terragrid {

std::int64_t ThreadPool::nowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

void ThreadPool::relax() {
#if defined(__x86_64__) || defined(__i386__)
  _mm_pause();
#elif defined(__aarch64__)
  asm volatile("yield");
#endif
}

#ifdef __linux__
namespace {
constexpr std::size_t kMaskWords = (sizeof(cpu_set_t) + 7) / 8;
}  // namespace
#endif

ThreadPool::ThreadPool(int threads) {
#ifdef __linux__
  if (threads > 1) masks_.assign(static_cast<std::size_t>(threads - 1) * kMaskWords, 0);
#endif
  for (int i = 1; i < threads; ++i) workers_.emplace_back([this, i] { workerLoop(i); });
}

ThreadPool::~ThreadPool() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_.store(true);
  }
  wake_.notify_all();
  for (auto& w : workers_) w.join();
}

void ThreadPool::wakeSleepers() {
  // Pairs with a worker's sleepers_ increment before it tests its wait's condition (both
  // sequentially consistent): either it sees the new work or hold, or we see it asleep.
  if (sleepers_.load() == 0) return;
  { std::lock_guard<std::mutex> lock(mutex_); }
#ifdef __linux__
  // The wake-up away from this CPU (the header's "Where a woken worker runs"): each worker's
  // mask without this CPU while the kernel places it, then its own mask again (read now, so a
  // mask set from outside, taskset or a cpuset, is what it gets back). A worker whose mask holds
  // only this CPU is left as it is.
  const int cpu = sched_getcpu();
  std::size_t narrowed = 0;  // workers [0, narrowed) whose masks were read; `away` marks changed
  std::uint64_t away = 0;    // bit i: worker i's mask narrowed (the first 64 workers)
  if (cpu >= 0 && cpu < CPU_SETSIZE) {
    for (; narrowed < workers_.size() && narrowed < 64; ++narrowed) {
      cpu_set_t own;
      const pthread_t handle = workers_[narrowed].native_handle();
      if (pthread_getaffinity_np(handle, sizeof(own), &own) != 0) continue;
      std::memcpy(&masks_[narrowed * kMaskWords], &own, sizeof(own));
      if (!CPU_ISSET(cpu, &own) || CPU_COUNT(&own) < 2) continue;
      cpu_set_t other = own;
      CPU_CLR(cpu, &other);
      if (pthread_setaffinity_np(handle, sizeof(other), &other) == 0)
        away |= std::uint64_t{1} << narrowed;
    }
  }
  wake_.notify_all();
  for (std::size_t i = 0; i < narrowed; ++i) {
    if ((away >> i & 1) == 0) continue;
    cpu_set_t own;
    std::memcpy(&own, &masks_[i * kMaskWords], sizeof(own));
    pthread_setaffinity_np(workers_[i].native_handle(), sizeof(own), &own);
  }
#else
  wake_.notify_all();
#endif
}

void ThreadPool::hold() {
  if (workers_.empty()) return;
  holding_.store(true);
  hold_epoch_.fetch_add(1);
  wakeSleepers();
}

std::uint32_t ThreadPool::drain(int thread) {
  constexpr std::uint64_t mask = (std::uint64_t{1} << kTaskBits) - 1;
  while (true) {
    // A task is claimed from the word of its own run: a late thread's claim on a finished run's
    // word finds no task left, and one on a new run's word sees that run's call_ and fn_
    // (published before the word, which the read-modify-writes carry on).
    const std::uint64_t w = work_.fetch_add(1, std::memory_order_acq_rel);
    const int task = static_cast<int>(w & mask);
    const int tasks = static_cast<int>((w >> kTaskBits) & mask);
    if (task >= tasks) return generationOf(w);
    call_(fn_, task, thread);
    if (pending_.fetch_sub(1) == 1 && caller_asleep_.load()) {
      { std::lock_guard<std::mutex> lock(mutex_); }
      done_.notify_one();
    }
  }
}

void ThreadPool::runTasks(int tasks, Trampoline call, void* fn, OwnTrampoline own_call, void* own) {
  if (tasks > kMaxTasks) throw std::length_error("ThreadPool: more than 32767 tasks in one run");
  if (workers_.empty() || tasks <= 0 || (tasks == 1 && own_call == nullptr)) {
    if (own_call != nullptr) own_call(own);
    for (int t = 0; t < tasks; ++t) call(fn, t, 0);
    return;
  }
  call_ = call;
  fn_ = fn;
  pending_.store(tasks, std::memory_order_relaxed);
  ++generation_;
  work_.store((std::uint64_t{generation_} << 32) |
              (static_cast<std::uint64_t>(tasks) << kTaskBits));
  wakeSleepers();
  if (own_call != nullptr) own_call(own);
  drain(0);
  if (spinUntil([this] { return pending_.load(std::memory_order_acquire) == 0; }, kCallerSpinNs))
    return;
  std::unique_lock<std::mutex> lock(mutex_);
  caller_asleep_.store(true);
  done_.wait(lock, [this] { return pending_.load() == 0; });
  caller_asleep_.store(false);
}

void ThreadPool::workerLoop(int thread) {
  std::uint32_t seen = 0;
  std::uint32_t epoch = hold_epoch_.load();
  while (true) {
    // Watch while the caller holds the pool, at most kHoldSpinNs, then sleep until a new run, a
    // new hold or the end.
    auto newRun = [&] { return generationOf(work_.load(std::memory_order_acquire)) != seen; };
    spinUntil(
        [&] {
          return newRun() || stop_.load(std::memory_order_relaxed) ||
                 !holding_.load(std::memory_order_relaxed);
        },
        kHoldSpinNs);
    if (newRun()) {
      seen = drain(thread);
      continue;
    }
    if (stop_.load(std::memory_order_relaxed)) return;
    std::unique_lock<std::mutex> lock(mutex_);
    sleepers_.fetch_add(1);
    wake_.wait(lock, [&] {
      return stop_.load() || generationOf(work_.load()) != seen || hold_epoch_.load() != epoch;
    });
    sleepers_.fetch_sub(1);
    epoch = hold_epoch_.load();
    if (stop_.load()) return;
  }
}

}  // namespace terragrid
