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
#else
  (void)name;
  (void)nice_steps;
#endif
}

}  // namespace terragrid
