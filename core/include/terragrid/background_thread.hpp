#pragma once
// The map's background threads (the octree worker's ray casting, the map keeper's checkpoints and
// store writes) run below the threads that answer: the ingest thread (labels) and the HTTP
// threads (tiles, heights). On a 2-core machine under ingest a far tile's first ask otherwise
// waits for a core behind them (docs/benchmarks.md, issue 12's far tiles). Threads that hold a
// lock readers wait for (the octree's applier) stay at the process's priority: a low-priority
// holder is the one a loaded machine's scheduler passes over.
//
// They also ask the kernel for a long slice (kBackgroundSliceNs). Linux 6.12 and later (EEVDF)
// take sched_attr.sched_runtime of a SCHED_OTHER / SCHED_BATCH thread as the slice it asks for
// (clamped to 0.1-100 ms, no privilege needed); a thread's virtual deadline is its slice ahead,
// so a thread that wakes with the default slice (0.7 ms x (1 + log2 of the CPUs): 1.4 ms on 2
// cores) comes first and preempts a long-slice one, while its share of the CPU stays what the
// nice values give. So an HTTP thread woken for a tile, or the ingest thread for a scan, takes
// the core from the keeper (at the process's nice) at once instead of waiting for its slice to
// end. Older kernels accept the call and ignore the field. The opposite, a short slice for the
// answering threads, made their requests wait more (docs/benchmarks.md, tenth session `slice`).

#include <cstdint>

namespace terragrid {

inline constexpr std::uint64_t kBackgroundSliceNs = 20'000'000;

// Names the calling thread (/proc/PID/task/*/comm, at most 15 characters), lowers its priority
// `nice_steps` below its own (setpriority on the thread id, clamped to nice 19; 0 leaves it) and
// asks for kBackgroundSliceNs, its policy and nice kept (a real-time or SCHED_IDLE thread keeps
// its slice). Linux only; elsewhere nothing.
void becomeBackgroundThread(const char* name, int nice_steps);

// The calling thread's nice value (0 where unknown).
int threadNice();

// The slice the kernel holds for the calling thread, ns: sched_getattr's sched_runtime of a
// SCHED_OTHER / SCHED_BATCH thread, which kernels before 6.12 leave 0 (and so 0 there, for
// another policy and off Linux).
std::uint64_t threadSliceNs();

}  // namespace terragrid
