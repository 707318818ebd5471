#pragma once
// The map's background threads (the octree worker's ray casting, the map keeper's checkpoints and
// store writes) run below the threads that answer: the ingest thread (labels) and the HTTP
// threads (tiles, heights). On a 2-core machine under ingest a far tile's first ask otherwise
// waits for a core behind them (docs/benchmarks.md, issue 12's far tiles). Threads that hold a
// lock readers wait for (the octree's applier) stay at the process's priority: a low-priority
// holder is the one a loaded machine's scheduler passes over.

namespace terragrid {

// Names the calling thread (/proc/PID/task/*/comm, at most 15 characters) and lowers its
// priority `nice_steps` below its own (setpriority on the thread id, clamped to nice 19; 0 leaves
// it). Linux only; elsewhere nothing.
void becomeBackgroundThread(const char* name, int nice_steps);

// The calling thread's nice value (0 where unknown).
int threadNice();

}  // namespace terragrid
