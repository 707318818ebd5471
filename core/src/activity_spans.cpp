#include "terragrid/activity_spans.hpp"

#include <mutex>

namespace terragrid {
namespace {

using Clock = std::chrono::steady_clock;

// Per kind: the busy time of finished spans, and the spans running now with the earliest start's
// sum (several threads may run one kind at once: a busy time then counts each).
struct Kind {
  std::mutex mutex;  // held for a few loads and stores; writers come at most ~100 times a second
  double done_ms = 0.0;
  int running = 0;
  double started_sum_ms = 0.0;  // sum over the running spans of their start (ms on Clock)
};
Kind kinds[static_cast<int>(Activity::kCount)];

double nowMs() {
  return std::chrono::duration<double, std::milli>(Clock::now().time_since_epoch()).count();
}

}  // namespace

const char* activityName(Activity a) {
  switch (a) {
    case Activity::kIngest:
      return "ingest";
    case Activity::kOctree:
      return "octree";
    case Activity::kCheckpoint:
      return "checkpoint";
    case Activity::kCommit:
      return "commit";
    case Activity::kTrim:
      return "trim";
    case Activity::kRegions:
      return "regions";
    case Activity::kPrefetch:
      return "prefetch";
    case Activity::kCount:
      break;
  }
  return "?";
}

ActivityTimes ActivityTimes::now() {
  ActivityTimes t;
  const double at = nowMs();
  for (int i = 0; i < static_cast<int>(Activity::kCount); ++i) {
    Kind& k = kinds[i];
    std::lock_guard lock(k.mutex);
    t.ms[i] = k.done_ms + k.running * at - k.started_sum_ms;
  }
  return t;
}

ActivitySpan::ActivitySpan(Activity a) : a_(a), start_ms_(nowMs()) {
  Kind& k = kinds[static_cast<int>(a)];
  std::lock_guard lock(k.mutex);
  k.running += 1;
  k.started_sum_ms += start_ms_;
}

ActivitySpan::~ActivitySpan() {
  Kind& k = kinds[static_cast<int>(a_)];
  const double at = nowMs();
  std::lock_guard lock(k.mutex);
  k.running -= 1;
  k.started_sum_ms -= start_ms_;
  k.done_ms += at - start_ms_;
}

}  // namespace terragrid
