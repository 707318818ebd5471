#include "scan_request_timing.hpp"

#include <cstdio>

namespace terragrid::server {
namespace {

using Clock = std::chrono::steady_clock;

thread_local double t_body_read_ms = 0.0;
thread_local Clock::time_point t_answered{};
thread_local bool t_answer_marked = false;

}  // namespace

std::string serverTimingHeader(const ScanRequestStages& s) {
  char buf[256];
  std::snprintf(buf, sizeof(buf),
                "read;dur=%.3f, decode;dur=%.3f, queue;dur=%.3f, prepare;dur=%.3f, "
                "segmentation;dur=%.3f, handoff;dur=%.3f",
                s.read_body_ms, s.decode_ms, s.queue_wait_ms, s.prepare_ms, s.segmentation_ms,
                s.handoff_ms);
  return buf;
}

void markScanBodyRead(Clock::time_point began_reading) {
  t_answer_marked = false;  // a mark left by a request whose answer was never written
  t_body_read_ms = std::chrono::duration<double, std::milli>(Clock::now() - began_reading).count();
}

double scanBodyReadMs() { return t_body_read_ms; }

void markScanAnswered() {
  t_answered = Clock::now();
  t_answer_marked = true;
}

double takeScanWriteMs() {
  if (!t_answer_marked) return -1.0;
  t_answer_marked = false;
  return std::chrono::duration<double, std::milli>(Clock::now() - t_answered).count();
}

}  // namespace terragrid::server
