// The segmenter's threading on its own (issue 15's two threads): the serial spiral
// interpolation (a 364 × 364 grid of random heights and confidences; on more threads the
// segmenter runs it beside its patch step, see patch_frontier.hpp), and the thread pool's
// hand-off (how long after run() a worker starts its task). Wall time is the figure.
//   build/bin/bench_threading [--benchmark_repetitions=5 ...]
#include <benchmark/benchmark.h>

#include <atomic>
#include <chrono>
#include <random>
#include <vector>

#include "spiral_interpolation.hpp"  // core/src: internal to terragrid_core
#include "thread_pool.hpp"

namespace {

using namespace terragrid;

constexpr int kCells = 364;  // the default 0.33 m grid

struct Grid {
  Grid() {
    std::mt19937 random(15);
    std::uniform_real_distribution<float> h(-2.f, 3.f), c(0.f, 1.f);
    const std::size_t total = static_cast<std::size_t>(kCells) * kCells;
    for (std::size_t i = 0; i < total; ++i) {
      height.push_back(h(random));
      confidence.push_back(random() % 4 == 0 ? 0.f : c(random));
    }
    for (int i = 0; i < kCells; ++i) {
      row_offset.push_back(((i + 100) % kCells) * kCells);
      col_index.push_back((i + 37) % kCells);
    }
  }
  SpiralGrid spiral() {
    SpiralGrid g;
    g.height = height.data();
    g.confidence = confidence.data();
    g.row_offset = row_offset.data();
    g.col_index = col_index.data();
    g.cells = kCells;
    g.decrease = 5.0;
    g.floor = 0.1;
    return g;
  }
  std::vector<float> height, confidence;
  std::vector<int> row_offset, col_index;
};

void BM_SpiralInterpolation(benchmark::State& state) {
  Grid grid;
  const SpiralGrid g = grid.spiral();
  for (auto _ : state) {
    interpolateSpiral(g);
    benchmark::DoNotOptimize(grid.height.data());
  }
}
BENCHMARK(BM_SpiralInterpolation)->Unit(benchmark::kMicrosecond)->UseRealTime();

// One run of two tasks of which the first waits (at most 1 ms) until the second has started:
// the time from run() to a worker starting its task, back to back as a scan's runs follow one
// another. `waited_us` is the mean wait; `alone` counts runs in which no worker came within the
// 1 ms, so the calling thread took the second task itself.
// /1: the runs inside ThreadPool::hold() (a scan's), /0: outside (every thread sleeps between).
void BM_ThreadPoolHandOff(benchmark::State& state) {
  ThreadPool pool(2);
  if (state.range(0) != 0) pool.hold();
  std::atomic<int> started{0};
  double alone = 0;
  for (auto _ : state) {
    started.store(0, std::memory_order_relaxed);
    pool.run(2, [&](int task) {
      started.fetch_add(1, std::memory_order_acq_rel);
      if (task != 0) return;
      const auto until = std::chrono::steady_clock::now() + std::chrono::milliseconds(1);
      while (started.load(std::memory_order_acquire) < 2) {
        if (std::chrono::steady_clock::now() > until) {
          alone += 1;
          return;
        }
      }
    });
  }
  state.counters["alone"] = benchmark::Counter(alone, benchmark::Counter::kAvgIterations);
}
BENCHMARK(BM_ThreadPoolHandOff)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
