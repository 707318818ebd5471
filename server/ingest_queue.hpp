#pragma once
// IngestQueue: the scans and resets waiting for the ingest thread, fair between vehicles.
//
// Each vehicle's scans leave in the order they came (its labels depend on its own order only);
// between vehicles the queue takes turns (round robin by the vehicle's octree source), so a
// vehicle that posts as fast as it can makes the others wait for at most one of its scans per
// turn, never for its whole backlog. A reset is a barrier: every scan queued before it is taken
// first, then the reset, then what came after it. Admission (how many scans one vehicle may hold)
// is MapService's; this is only the order. Not thread-safe: MapService holds its queue mutex.
#include <chrono>
#include <cstdint>
#include <deque>
#include <future>
#include <memory>

#include "terragrid/point_cloud.hpp"
#include "terragrid/pose.hpp"
#include "terragrid/terrain_mapper.hpp"
#include "vehicle.hpp"

namespace terragrid::server {

struct ScanOutcome {
  ScanResult result;
  double queue_wait_ms = 0.0;          // from submit to the start of processing
  std::uint64_t queue_wait_scans = 0;  // scans started between submit and this one's start
  // From the start of processing to the labels handed over, besides the segmenter's own time.
  double prepare_ms = 0.0;
  std::chrono::steady_clock::time_point labels_ready;  // handed over to the waiting request
};

struct IngestJob {
  bool reset = false;
  bool wipe_store = false;
  // The scan's points, owned by the request that waits for scan_done (the HTTP thread's
  // ScanBody): read only until the labels are handed over or scan_done fails.
  const PointCloud* cloud = nullptr;
  std::size_t points = 0;  // cloud's size (the cloud is not read after the hand-over)
  // Where the labels go before the hand-over (the request's ScanBody::labels(), also kept by the
  // waiting HTTP thread), or null when the answer does not carry them.
  std::vector<std::uint8_t>* labels_out = nullptr;
  Pose pose = Pose::Identity();
  std::shared_ptr<Vehicle> vehicle;  // null for a reset
  std::chrono::steady_clock::time_point submitted;
  std::uint64_t started_before = 0;  // scans started when this one was queued
  std::promise<ScanOutcome> scan_done;
  std::promise<void> reset_done;
};

class IngestQueue {
 public:
  void push(IngestJob job) { jobs_.push_back(std::move(job)); }
  bool empty() const { return jobs_.empty(); }
  std::size_t size() const { return jobs_.size(); }
  // The next job (not empty): the reset at the front, else the oldest scan of the vehicle whose
  // turn it is among those with a scan before the first reset.
  IngestJob pop();

 private:
  std::deque<IngestJob> jobs_;  // arrival order
  bool served_any_ = false;
  std::uint32_t last_source_ = 0;  // the vehicle of the last scan taken
};

}  // namespace terragrid::server
