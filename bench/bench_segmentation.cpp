// Segmentation speed on the shared KITTI scans (issue: ≤ 3.5 ms/scan on one thread in steady
// state, map move included; ≤ 2.5 ms on two; first scan ≤ 10 ms; state < 20 MB; no allocation
// per scan in steady state).
//   build/bin/bench_segmentation [--benchmark_repetitions=5 ...]
#include <benchmark/benchmark.h>

#include <algorithm>
#include <ctime>
#include <filesystem>
#include <vector>

#include "allocation_counter.hpp"
#include "terragrid/config.hpp"
#include "terragrid/ground_segmenter.hpp"
#include "terragrid/kitti_sequence.hpp"

namespace {

using namespace terragrid;

struct Scans {
  std::vector<PointCloud> clouds;
  std::vector<Pose> poses;
  std::string error;
};

const Scans& sharedScans() {
  static const Scans scans = [] {
    Scans s;
    const std::string dir = std::string(TERRAGRID_SHARED_DIR) + "/data/semantickitti/sequences/00";
    if (!std::filesystem::exists(dir)) {
      s.error = "shared KITTI scans not found at " + dir;
      return s;
    }
    KittiSequence seq(dir);
    for (int f : seq.scans()) {
      s.clouds.push_back(seq.readScan(f));
      s.poses.push_back(seq.pose(f));
    }
    return s;
  }();
  return scans;
}

// The shared scans, or nullptr after marking the benchmark skipped.
const Scans* scansOrSkip(benchmark::State& state) {
  const Scans& scans = sharedScans();
  if (scans.error.empty()) return &scans;
  state.SkipWithError(scans.error.c_str());
  return nullptr;
}

double processCpuMs() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) * 1e3 + static_cast<double>(t.tv_nsec) * 1e-6;
}

// Scan order for the steady state: back and forth through the sequence (9, 8, …, 0, 1, …),
// so the grid keeps moving.
std::size_t pingPong(std::size_t step, std::size_t n) {
  const std::size_t period = 2 * (n - 1);
  const std::size_t k = step % period;
  return k < n ? n - 1 - k : k - (n - 1);
}

Config benchConfig(int threads, const char* mode = "terragrid") {
  Config c;
  c.segmentation.thread_count = threads;
  c.segmentation.mode = mode;
  return c;
}

// BM_SegmentScan's second argument: 0 = the default mode "terragrid", 1 = the reference
// "groundgrid" (issue 13: the default may cost at most 15 % more).
const char* modeArg(std::int64_t arg) { return arg == 1 ? "groundgrid" : "terragrid"; }

void BM_SegmentScan(benchmark::State& state) {
  const Scans* loaded = scansOrSkip(state);
  if (!loaded) return;
  const Scans& scans = *loaded;
  GroundSegmenter seg(benchConfig(static_cast<int>(state.range(0)), modeArg(state.range(1))));
  state.SetLabel(modeArg(state.range(1)));
  std::vector<std::uint8_t> labels;
  const std::size_t n = scans.clouds.size();
  std::size_t step = 0;
  for (; step < 2 * n; ++step) {  // warm-up: two passes
    const std::size_t i = pingPong(step, n);
    seg.process(scans.clouds[i], scans.poses[i], labels);
  }
  SegmentationTiming sum;
  // Each stage's shortest time over the scans: on a shared machine the scans that no other job
  // interrupted, a figure that moves little with the load (the means above move with it).
  constexpr double kNone = 1e30;
  SegmentationTiming least{kNone, kNone, kNone, kNone, kNone, kNone};
  long scans_done = 0;
  long allocations = 0;
  // Each scan's time in 10 µs bins (the last one: 100 ms and more), allocated before the loop:
  // the median scan of the repetition (scan_median_ms), a figure a few slow scans do not move,
  // unlike the mean (scripts/bench_server.sh takes its reference from it).
  constexpr double kBinMs = 0.01;
  std::vector<long> scan_bins(10000, 0);
  // CPU time of every thread of the process (the benchmark's own cpu_time is the calling
  // thread's): with two threads, how much the second one worked.
  const double process_cpu_start = processCpuMs();
  for (auto _ : state) {
    const std::size_t i = pingPong(step++, n);
    const long before = g_allocations.load();
    seg.process(scans.clouds[i], scans.poses[i], labels);
    allocations += g_allocations.load() - before;
    benchmark::DoNotOptimize(labels.data());
    const auto& t = seg.lastTiming();
    sum.move_ms += t.move_ms;
    sum.rasterize_ms += t.rasterize_ms;
    sum.patches_ms += t.patches_ms;
    sum.interpolate_ms += t.interpolate_ms;
    sum.classify_ms += t.classify_ms;
    least.rasterize_ms = std::min(least.rasterize_ms, t.rasterize_ms);
    least.patches_ms = std::min(least.patches_ms, t.patches_ms);
    least.interpolate_ms = std::min(least.interpolate_ms, t.interpolate_ms);
    least.classify_ms = std::min(least.classify_ms, t.classify_ms);
    least.total_ms = std::min(least.total_ms, t.total_ms);
    scan_bins[std::min(scan_bins.size() - 1, static_cast<std::size_t>(t.total_ms / kBinMs))] += 1;
    ++scans_done;
  }
  const double k = scans_done ? 1.0 / scans_done : 0.0;
  state.counters["process_cpu_ms"] = (processCpuMs() - process_cpu_start) * k;
  state.counters["move_ms"] = sum.move_ms * k;
  state.counters["rasterize_ms"] = sum.rasterize_ms * k;
  state.counters["patches_ms"] = sum.patches_ms * k;
  state.counters["interpolate_ms"] = sum.interpolate_ms * k;
  state.counters["classify_ms"] = sum.classify_ms * k;
  if (scans_done) {
    state.counters["rasterize_min_ms"] = least.rasterize_ms;
    state.counters["patches_min_ms"] = least.patches_ms;
    state.counters["interpolate_min_ms"] = least.interpolate_ms;
    state.counters["classify_min_ms"] = least.classify_ms;
    state.counters["scan_min_ms"] = least.total_ms;
    long seen = 0;
    std::size_t bin = 0;
    while (bin + 1 < scan_bins.size() && 2 * (seen + scan_bins[bin]) < scans_done)
      seen += scan_bins[bin++];
    state.counters["scan_median_ms"] = (static_cast<double>(bin) + 0.5) * kBinMs;
  }
  state.counters["allocs_per_scan"] = static_cast<double>(allocations) * k;
  state.counters["state_MB"] = static_cast<double>(seg.memoryBytes()) / 1e6;
  state.counters["points"] = static_cast<double>(scans.clouds[0].size());
}
// Named BM_SegmentScan/THREADS/REFERENCE (no ArgNames): ../shared/tools/reference_ratio.sh
// selects '^BM_SegmentScan/1(/|$)' and takes the first, BM_SegmentScan/1/0 (the default mode).
BENCHMARK(BM_SegmentScan)
    ->ArgsProduct({{1, 2}, {0, 1}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3.0);

// The first scan of a fresh segmenter (construction not timed).
void BM_FirstScan(benchmark::State& state) {
  const Scans* loaded = scansOrSkip(state);
  if (!loaded) return;
  const Scans& scans = *loaded;
  std::vector<std::uint8_t> labels;
  for (auto _ : state) {
    state.PauseTiming();
    auto seg = std::make_unique<GroundSegmenter>(benchConfig(static_cast<int>(state.range(0))));
    state.ResumeTiming();
    seg->process(scans.clouds[0], scans.poses[0], labels);
    benchmark::DoNotOptimize(labels.data());
    state.PauseTiming();
    seg.reset();
    state.ResumeTiming();
  }
}
BENCHMARK(BM_FirstScan)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();

// Construction (tables, grid, threads) plus the first scan: what a new process pays.
void BM_CreateAndFirstScan(benchmark::State& state) {
  const Scans* loaded = scansOrSkip(state);
  if (!loaded) return;
  const Scans& scans = *loaded;
  std::vector<std::uint8_t> labels;
  for (auto _ : state) {
    GroundSegmenter seg(benchConfig(1));
    seg.process(scans.clouds[0], scans.poses[0], labels);
    benchmark::DoNotOptimize(labels.data());
  }
}
BENCHMARK(BM_CreateAndFirstScan)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
