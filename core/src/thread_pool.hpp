#pragma once
// A fixed pool of worker threads for the segmenter's data-parallel steps. run(tasks, fn) calls
// fn(task) for task in [0, tasks) across the workers and the calling thread, and returns when
// all are done. Tasks must write disjoint outputs; the result then does not depend on which
// thread ran which task. runOnThreads(tasks, fn) calls fn(task, thread), thread in [0, size())
// (0: the calling thread), for scratch a thread reuses from one task to its next.
#include <condition_variable>
#include <cstddef>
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

 private:
  using Trampoline = void (*)(void*, int, int);
  void runTasks(int tasks, Trampoline call, void* fn);
  void workerLoop(int thread);
  void drain(int thread);

  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::condition_variable done_;
  Trampoline call_ = nullptr;
  void* fn_ = nullptr;
  int tasks_ = 0;
  int next_ = 0;
  int pending_ = 0;
  std::size_t generation_ = 0;
  bool stop_ = false;
};

}  // namespace terragrid
