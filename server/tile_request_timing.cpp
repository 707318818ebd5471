#include "tile_request_timing.hpp"

#include <sys/resource.h>

#include <algorithm>
#include <cstdio>

namespace terragrid::server {

using Clock = std::chrono::steady_clock;

TileRequestTiming::TileRequestTiming()
    : start_(Clock::now()),
      last_(start_),
      clock_start_(ThreadClock::now()),
      activity_start_(ActivityTimes::now()),
      faults_start_(threadFaults()) {
  WaitAccount::start();
}

double TileRequestTiming::lap() {
  const Clock::time_point now = Clock::now();
  const double ms = std::chrono::duration<double, std::milli>(now - last_).count();
  last_ = now;
  return ms;
}

long TileRequestTiming::threadFaults() {
  rusage u{};
  if (getrusage(RUSAGE_THREAD, &u) != 0) return 0;
  return u.ru_minflt + u.ru_majflt;
}

std::string TileRequestTiming::header() const {
  const ThreadClock now = ThreadClock::now();
  const ActivityTimes activity = ActivityTimes::now();
  const double cpu = now.cpuMsSince(clock_start_);
  const double total = std::chrono::duration<double, std::milli>(Clock::now() - start_).count();
  const double runq = now.runqMsSince(clock_start_);
  const double sleep = std::max(0.0, total - cpu - runq);
  const long faults = threadFaults() - faults_start_;
  char buf[256];
  std::string out;
  if (!staged_) {
    std::snprintf(buf, sizeof(buf), "cpu;dur=%.3f, total;dur=%.3f, faults;desc=%ld", cpu, total,
                  faults);
  } else if (kept_ms_ >= 0.0) {
    std::snprintf(buf, sizeof(buf), "kept;dur=%.3f, cpu;dur=%.3f, total;dur=%.3f, faults;desc=%ld",
                  kept_ms_, cpu, total, faults);
  } else {
    std::snprintf(buf, sizeof(buf),
                  "read;dur=%.3f, fill;dur=%.3f, encode;dur=%.3f, cpu;dur=%.3f, total;dur=%.3f, "
                  "faults;desc=%ld",
                  read_ms_, fill_ms_, encode_ms_, cpu, total, faults);
  }
  out = buf;
  std::snprintf(buf, sizeof(buf), ", runq;dur=%.3f, sleep;dur=%.3f", runq, sleep);
  out += buf;
  const WaitAccount::Entry largest = WaitAccount::largest();
  if (largest.name && largest.ms >= 0.0005) {
    std::snprintf(buf, sizeof(buf), ", lock;dur=%.3f;desc=%s", largest.ms, largest.name);
    out += buf;
  }
  const WaitAccount::Entry* waits = WaitAccount::entries();
  for (int i = 0; i < WaitAccount::kNames && waits[i].name; ++i) {
    if (!(waits[i].ms >= 0.0005)) continue;  // shows as 0.000
    std::snprintf(buf, sizeof(buf), ", wait_%s;dur=%.3f", waits[i].name, waits[i].ms);
    out += buf;
  }
  for (int i = 0; i < static_cast<int>(Activity::kCount); ++i) {
    const double ran = activity.ms[i] - activity_start_.ms[i];
    if (!(ran >= 0.0005)) continue;
    std::snprintf(buf, sizeof(buf), ", bg_%s;dur=%.3f", activityName(static_cast<Activity>(i)),
                  ran);
    out += buf;
  }
  return out;
}

}  // namespace terragrid::server
