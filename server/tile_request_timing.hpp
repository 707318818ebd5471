#pragma once
// Where a map-frame tile's answer spends its time inside its handler (issue 12's far tiles, whose
// first ask under ingest is mostly a wait for a core), for the Server-Timing header:
//   kept    a kept encoded tile looked up and found (stored_tile_cache.hpp; only on that path)
//   read    the store's chunk rows of the tile read and decoded (MapKeeper::sampledView less its
//           fill; 0 for a tile the live window answers)
//   fill    the rest of the view: the tile's pixels sampled from the window and the chunks
//   encode  the tile rendered and PNG-encoded (TileRenderer::renderTile)
//   cpu     the handler's own thread CPU time over all of these
//   total   the handler's wall time over all of these
//   faults  the page faults the handler's thread took over all of these (minor + major,
//           getrusage(RUSAGE_THREAD)); a count, so in `desc`, not `dur`. A fresh page costs
//           ~15 us of CPU on this VM: a cold tile whose buffers come from pages the allocator
//           gave back (the keeper's release, jemalloc's decay) pays for each again.
//   runq    the handler thread's time runnable but waiting for a core (wait_account.hpp)
//   sleep   the rest of total − cpu: blocked on a lock or I/O
//   lock    the largest named wait of the sleep (desc: its name), then every named wait as
//           wait_<name> (TimedLock, SleepSection: the keeper's and the read cache's mutexes, the
//           store's reads, ...), only those that waited
//   bg_<activity>  how long that work of the server's own threads ran during the handler
//           (activity_spans.hpp: ingest, octree, checkpoint, commit, trim, regions, prefetch),
//           only those that ran
// total − cpu is what the handler waited inside: runq (a core) + sleep (a lock, I/O); a client's
// time minus total is the request's read, its write and the waits around them.
#include <chrono>
#include <ctime>
#include <string>

#include "terragrid/activity_spans.hpp"
#include "terragrid/wait_account.hpp"

namespace terragrid::server {

class TileRequestTiming {
 public:
  TileRequestTiming();
  // Ends the current stage (kept, view or encode) now.
  void endKept() {
    kept_ms_ = lap();
    staged_ = true;
  }
  void endView(double read_ms) {
    staged_ = true;
    const double view = lap();
    read_ms_ = read_ms < view ? read_ms : view;
    fill_ms_ = view - read_ms_;
  }
  void endEncode() { encode_ms_ = lap(); }
  // "read;dur=0.812, fill;dur=0.102, encode;dur=1.013, cpu;dur=1.902, total;dur=1.930,
  // faults;desc=12, runq;dur=0.020, sleep;dur=0.008, lock;dur=0.006;desc=keeper_cache,
  // wait_keeper_cache;dur=0.006, bg_ingest;dur=1.930" (ms, 3 decimals; faults a count), or
  // "kept;dur=…, cpu;…, total;…, faults;…, runq;…" for a kept tile, and without the stages
  // "cpu;…, total;…, faults;…, runq;…" (a far /terrain/height).
  std::string header() const;

 private:
  double lap();
  static long threadFaults();
  std::chrono::steady_clock::time_point start_, last_;
  ThreadClock clock_start_;
  ActivityTimes activity_start_;
  long faults_start_;
  double kept_ms_ = -1.0, read_ms_ = 0.0, fill_ms_ = 0.0, encode_ms_ = 0.0;
  bool staged_ = false;
};

}  // namespace terragrid::server
