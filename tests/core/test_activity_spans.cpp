// ActivitySpan: a kind's busy time grows by a span's length while and after it runs, and a span
// that ended before a request's start adds nothing to what the request sees.
#include <gtest/gtest.h>

#include <chrono>
#include <thread>

#include "terragrid/activity_spans.hpp"

namespace terragrid {
namespace {

using namespace std::chrono_literals;

double ranDuring(const ActivityTimes& a, const ActivityTimes& b, Activity k) {
  return b.ms[static_cast<int>(k)] - a.ms[static_cast<int>(k)];
}

TEST(ActivitySpans, ASpanCountsWhileItRunsAndAfter) {
  {
    ActivitySpan earlier(Activity::kPrefetch);
    std::this_thread::sleep_for(5ms);
  }
  const ActivityTimes start = ActivityTimes::now();
  std::this_thread::sleep_for(10ms);
  EXPECT_NEAR(ranDuring(start, ActivityTimes::now(), Activity::kPrefetch), 0.0, 1e-6);
  ActivityTimes during;
  {
    ActivitySpan span(Activity::kTrim);
    std::this_thread::sleep_for(30ms);
    during = ActivityTimes::now();
    EXPECT_GE(ranDuring(start, during, Activity::kTrim), 25.0);  // running: counted up to now
  }
  std::this_thread::sleep_for(20ms);
  const ActivityTimes end = ActivityTimes::now();
  const double trim = ranDuring(start, end, Activity::kTrim);
  EXPECT_GE(trim, 30.0);
  EXPECT_LT(trim, 1000.0);
  // Ended: no longer growing.
  EXPECT_NEAR(ranDuring(end, ActivityTimes::now(), Activity::kTrim), 0.0, 1e-6);
  EXPECT_STREQ(activityName(Activity::kTrim), "trim");
}

TEST(ActivitySpans, TwoThreadsAtOnceCountEach) {
  const ActivityTimes start = ActivityTimes::now();
  auto work = [] {
    ActivitySpan span(Activity::kOctree);
    std::this_thread::sleep_for(30ms);
  };
  std::thread a(work), b(work);
  a.join();
  b.join();
  EXPECT_GE(ranDuring(start, ActivityTimes::now(), Activity::kOctree), 55.0);
}

}  // namespace
}  // namespace terragrid
