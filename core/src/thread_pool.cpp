#include "thread_pool.hpp"

#include <chrono>
#include <stdexcept>

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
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

ThreadPool::ThreadPool(int threads) {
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
  wake_.notify_all();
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
