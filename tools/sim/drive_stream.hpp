#pragma once
// DriveStream: a simulated drive streamed into running terragrid-servers (terragrid-sim --post)
// instead of written to disk (20 km of scans would be ~50 GB). Each scan is cast, POSTed as raw
// xyzi with its pose and stamp to every server in turn (the order rotates from scan to scan, so
// neither is always second), and the labels that come back are scored against the simulator's
// truth on the spot (per-scan and pooled F1), hashed (FNV-1a: two runs compare byte for byte
// without storing labels) and timed from the POST to the last byte of the labels. Paced at a
// rate, or as fast as the servers answer; it stops after the drive.
//
// Probes (optional) check the map far behind the vehicle: every `probe_every_m` of the first
// lap a probe place is taken (three points across the road); while it is inside a server's live
// window the probe records what the live grid holds there (from snapshots that have seen every
// scan posted so far; /status tells where the window is), and `probe_behind_m` of driving later
// it asks again, interleaved with the ingest: /terrain/height of each point and the terrain tile
// over the first, timed, and compared with what the live grid held when the place left it.
#include <string>
#include <vector>

#include "terragrid/sim/scene.hpp"
#include "terragrid/sim/sensor_model.hpp"
#include "terragrid/sim/trajectory.hpp"

namespace terragrid::sim {

struct StreamOptions {
  std::vector<std::string> urls;  // http://HOST:PORT of each server
  double rate_hz = 0.0;           // scans per second (0: as fast as the servers answer)
  std::string token;              // bearer token for the POSTs (empty: none)
  std::string per_scan_path;      // CSV, one row per scan (empty: none)
  std::string summary_path;       // the summary JSON (also printed on stdout)
  double probe_every_m = 0.0;     // 0: no probes
  double probe_behind_m = 10000.0;
  int probe_repeats = 20;   // queries per probe point when it is probe_behind_m behind
  int reentry_scans = 5;    // the revisit figure: F1 of the first scans of the second lap
  int warmup_scans = 200;   // scans of the first lap left out of its "warm" F1
  double timeout_s = 30.0;  // per request
  bool quiet = false;
};

// Streams `trajectory` (scans cast with `sensor` in `scene`); prints and writes the summary.
// Returns the exit code: 0 done, 1 a server answered an error, 2 a server cannot be reached.
int streamDrive(const Scene& scene, const SensorModel& sensor, const Trajectory& trajectory,
                const StreamOptions& options);

}  // namespace terragrid::sim
