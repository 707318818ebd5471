#include "thread_pool.hpp"

#include <chrono>

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#endif

namespace terragrid {

namespace {

// Spins until `done()` or kWatchMicroseconds passed; returns done().
template <typename Done>
bool watch(Done done) {
  using Clock = std::chrono::steady_clock;
  const auto until = Clock::now() + std::chrono::microseconds(ThreadPool::kWatchMicroseconds);
  while (true) {
    for (int i = 0; i < 64; ++i) {
      if (done()) return true;
#if defined(__x86_64__) || defined(__i386__)
      _mm_pause();
#endif
    }
    if (Clock::now() >= until) return done();
  }
}

}  // namespace

ThreadPool::ThreadPool(int threads) {
  for (int i = 1; i < threads; ++i) workers_.emplace_back([this] { workerLoop(); });
}

ThreadPool::~ThreadPool() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  for (auto& w : workers_) w.join();
}

void ThreadPool::drain() {
  while (true) {
    int task = 0;
    Trampoline call = nullptr;
    void* fn = nullptr;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (next_ >= tasks_) return;
      task = next_++;
      call = call_;
      fn = fn_;
    }
    call(fn, task);
    {
      std::lock_guard<std::mutex> lock(mutex_);
      unfinished_.store(--pending_, std::memory_order_release);
      if (pending_ == 0) done_.notify_all();
    }
  }
}

void ThreadPool::runTasks(int tasks, Trampoline call, void* fn) {
  if (tasks <= 0) return;
  if (workers_.empty() || tasks == 1) {
    for (int t = 0; t < tasks; ++t) call(fn, t);
    return;
  }
  {
    std::lock_guard<std::mutex> lock(mutex_);
    call_ = call;
    fn_ = fn;
    tasks_ = tasks;
    next_ = 0;
    pending_ = tasks;
    unfinished_.store(tasks, std::memory_order_relaxed);
    ++generation_;
    posted_.store(generation_, std::memory_order_release);
  }
  wake_.notify_all();
  drain();
  watch([this] { return unfinished_.load(std::memory_order_acquire) == 0; });
  std::unique_lock<std::mutex> lock(mutex_);
  done_.wait(lock, [this] { return pending_ == 0; });
  call_ = nullptr;
  fn_ = nullptr;
  tasks_ = 0;
}

void ThreadPool::workerLoop() {
  std::size_t seen = 0;
  while (true) {
    watch([&] { return posted_.load(std::memory_order_acquire) != seen; });
    {
      std::unique_lock<std::mutex> lock(mutex_);
      wake_.wait(lock, [&] { return stop_ || generation_ != seen; });
      if (stop_) return;
      seen = generation_;
    }
    drain();
  }
}

}  // namespace terragrid
