#include "tile_request_timing.hpp"

#include <sys/resource.h>

#include <cstdio>

namespace terragrid::server {

using Clock = std::chrono::steady_clock;

TileRequestTiming::TileRequestTiming()
    : start_(Clock::now()),
      last_(start_),
      cpu_start_ms_(threadCpuMs()),
      faults_start_(threadFaults()) {}

double TileRequestTiming::lap() {
  const Clock::time_point now = Clock::now();
  const double ms = std::chrono::duration<double, std::milli>(now - last_).count();
  last_ = now;
  return ms;
}

double TileRequestTiming::threadCpuMs() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) * 1e3 + static_cast<double>(t.tv_nsec) * 1e-6;
}

long TileRequestTiming::threadFaults() {
  rusage u{};
  if (getrusage(RUSAGE_THREAD, &u) != 0) return 0;
  return u.ru_minflt + u.ru_majflt;
}

std::string TileRequestTiming::header() const {
  const double cpu = threadCpuMs() - cpu_start_ms_;
  const double total = std::chrono::duration<double, std::milli>(Clock::now() - start_).count();
  const long faults = threadFaults() - faults_start_;
  char buf[224];
  if (kept_ms_ >= 0.0) {
    std::snprintf(buf, sizeof(buf), "kept;dur=%.3f, cpu;dur=%.3f, total;dur=%.3f, faults;desc=%ld",
                  kept_ms_, cpu, total, faults);
  } else {
    std::snprintf(buf, sizeof(buf),
                  "read;dur=%.3f, fill;dur=%.3f, encode;dur=%.3f, cpu;dur=%.3f, total;dur=%.3f, "
                  "faults;desc=%ld",
                  read_ms_, fill_ms_, encode_ms_, cpu, total, faults);
  }
  return buf;
}

}  // namespace terragrid::server
