#include "ingest_queue.hpp"

#include <limits>

namespace terragrid::server {

IngestJob IngestQueue::pop() {
  // The scans before the first reset; the turn goes to the first vehicle after the last one
  // served (by source, wrapping around), so every vehicle with a scan waiting gets one per turn.
  constexpr std::size_t kNone = std::numeric_limits<std::size_t>::max();
  std::size_t next = kNone, first = kNone;  // after last_source_; lowest source overall
  for (std::size_t i = 0; i < jobs_.size() && !jobs_[i].reset; ++i) {
    const std::uint32_t s = jobs_[i].vehicle->source();
    if (first == kNone || s < jobs_[first].vehicle->source()) first = i;
    if (served_any_ && s > last_source_ && (next == kNone || s < jobs_[next].vehicle->source()))
      next = i;
  }
  // A vehicle's oldest scan is its first in arrival order: the loops above keep the first index
  // of the lowest source (strict <), so `next`/`first` already are that vehicle's oldest.
  const std::size_t take = next != kNone ? next : first != kNone ? first : 0;
  IngestJob job = std::move(jobs_[take]);
  jobs_.erase(jobs_.begin() + static_cast<std::ptrdiff_t>(take));
  if (!job.reset) {
    served_any_ = true;
    last_source_ = job.vehicle->source();
  }
  return job;
}

}  // namespace terragrid::server
