#pragma once
// What the server's own threads were doing while a request ran (issue 12's far tile: its slowest
// asks are to be set beside the keeper's checkpoints, its malloc_trim, the octree worker's
// updates and the ingest thread's scans). Each kind of work counts the time it has been busy in
// total since the process started; a request reads busyMs() at its start and end, and the
// difference is how long that work ran during the request (0 when it did not). Process-wide:
// several servers in one process (tests) share the counts.
#include <chrono>
#include <cstdint>

namespace terragrid {

enum class Activity : int {
  kIngest = 0,  // a scan's labels and grid update (the ingest thread)
  kOctree,      // an update of the obstacle octree (its worker and applier)
  kCheckpoint,  // the map keeper's checkpoint, its store transaction included
  kCommit,      // the store write (transaction) inside a checkpoint
  kTrim,        // the keeper giving freed memory back after a checkpoint (jemalloc decay)
  kRegions,     // the keeper's obstacle region moves between checkpoints
  kPrefetch,    // the keeper's read-ahead of chunks around a vehicle
  kCount
};

// The kind's name as Server-Timing shows it ("ingest", "octree", ...).
const char* activityName(Activity a);

// The total busy time of every kind at one moment, in ms.
struct ActivityTimes {
  double ms[static_cast<int>(Activity::kCount)] = {};
  static ActivityTimes now();
};

// Marks the calling thread busy with `a` over this object's life.
class ActivitySpan {
 public:
  explicit ActivitySpan(Activity a);
  ~ActivitySpan();
  ActivitySpan(const ActivitySpan&) = delete;
  ActivitySpan& operator=(const ActivitySpan&) = delete;

 private:
  Activity a_;
  double start_ms_;
};

}  // namespace terragrid
