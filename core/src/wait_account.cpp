#include "terragrid/wait_account.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <ctime>

namespace terragrid {
namespace {

struct Account {
  WaitAccount::Entry entries[WaitAccount::kNames];
};
thread_local Account account;

// The thread's own schedstat, opened once per thread (/proc/thread-self resolves at open, so the
// descriptor stays this thread's); a pread of it is ~2 us. -1 where the kernel has none.
struct SchedStat {
  int fd = -1;
  SchedStat() {
#ifdef __linux__
    fd = ::open("/proc/thread-self/schedstat", O_RDONLY | O_CLOEXEC);
#endif
  }
  ~SchedStat() {
    if (fd >= 0) ::close(fd);
  }
  std::int64_t runqNs() const {
    if (fd < 0) return 0;
    char buf[96];
    const ssize_t n = ::pread(fd, buf, sizeof(buf) - 1, 0);
    if (n <= 0) return 0;
    buf[n] = '\0';
    // "<cpu ns> <run-queue ns> <timeslices>"
    char* end = nullptr;
    std::strtoll(buf, &end, 10);
    return std::strtoll(end, nullptr, 10);
  }
};
thread_local SchedStat sched_stat;

std::int64_t ns(const timespec& t) {
  return static_cast<std::int64_t>(t.tv_sec) * 1000000000 + t.tv_nsec;
}

}  // namespace

ThreadClock ThreadClock::now() {
  ThreadClock c;
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  c.cpu_ns = ns(t);
  c.runq_ns = sched_stat.runqNs();
  clock_gettime(CLOCK_MONOTONIC, &t);
  c.wall_ns = ns(t);
  return c;
}

double ThreadClock::sleepMsSince(const ThreadClock& start) const {
  const double ms = wallMsSince(start) - cpuMsSince(start) - runqMsSince(start);
  return ms > 0.0 ? ms : 0.0;
}

void WaitAccount::start() {
  for (Entry& e : account.entries) e = {};
}

void WaitAccount::add(const char* name, double ms) {
  if (!(ms > 0.0)) return;
  for (Entry& e : account.entries) {
    if (e.name == name || e.name == nullptr) {
      e.name = name;
      e.ms += ms;
      return;
    }
  }
  // More names than kNames: the last entry's name keeps the rest.
  account.entries[kNames - 1].ms += ms;
}

const WaitAccount::Entry* WaitAccount::entries() { return account.entries; }

WaitAccount::Entry WaitAccount::largest() {
  Entry best;
  for (const Entry& e : account.entries)
    if (e.name && e.ms > best.ms) best = e;
  return best;
}

}  // namespace terragrid
