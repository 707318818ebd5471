#include "terragrid/background_thread.hpp"

#ifdef __linux__
#include <pthread.h>
#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#endif

namespace terragrid {

#ifdef __linux__
namespace {

// struct sched_attr (include/uapi/linux/sched/types.h), its first version (48 bytes): glibc
// before 2.41 has neither the type nor sched_setattr / sched_getattr.
struct SchedAttr {
  std::uint32_t size;
  std::uint32_t sched_policy;
  std::uint64_t sched_flags;
  std::int32_t sched_nice;
  std::uint32_t sched_priority;
  std::uint64_t sched_runtime;
  std::uint64_t sched_deadline;
  std::uint64_t sched_period;
};
constexpr std::uint32_t kSchedOther = 0, kSchedBatch = 3;
constexpr std::uint64_t kResetOnFork = 0x01;

bool fairPolicy(std::uint32_t policy) { return policy == kSchedOther || policy == kSchedBatch; }

bool readAttr(SchedAttr& a) {
  a = {};
  return syscall(SYS_sched_getattr, 0, &a, sizeof a, 0) == 0;
}

// The slice asked for, the calling thread's policy and nice as they are (sched_setattr sets
// both: a fair thread's nice is its sched_nice, its slice its sched_runtime).
void askSlice(std::uint64_t ns) {
  SchedAttr a;
  if (!readAttr(a) || !fairPolicy(a.sched_policy)) return;
  a.size = sizeof a;
  a.sched_flags &= kResetOnFork;
  a.sched_priority = 0;
  a.sched_runtime = ns;
  a.sched_deadline = a.sched_period = 0;
  syscall(SYS_sched_setattr, 0, &a, 0);
}

}  // namespace
#endif

int threadNice() {
#ifdef __linux__
  errno = 0;
  const int nice =
      getpriority(PRIO_PROCESS, static_cast<id_t>(syscall(SYS_gettid)));  // -1 is a valid value
  return errno == 0 ? nice : 0;
#else
  return 0;
#endif
}

void becomeBackgroundThread(const char* name, int nice_steps) {
#ifdef __linux__
  pthread_setname_np(pthread_self(), name);
  // On Linux a thread's nice is its own (the thread id names it): the process's other threads
  // keep theirs.
  if (nice_steps > 0)
    setpriority(PRIO_PROCESS, static_cast<id_t>(syscall(SYS_gettid)),
                std::min(19, threadNice() + nice_steps));
  askSlice(kBackgroundSliceNs);  // after the nice: it keeps the nice it finds
#else
  (void)name;
  (void)nice_steps;
#endif
}

std::uint64_t threadSliceNs() {
#ifdef __linux__
  SchedAttr a;
  return readAttr(a) && fairPolicy(a.sched_policy) ? a.sched_runtime : 0;
#else
  return 0;
#endif
}

}  // namespace terragrid
