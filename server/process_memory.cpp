#include "process_memory.hpp"

#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>

#ifdef TERRAGRID_JEMALLOC
#include <jemalloc/jemalloc.h>
#endif

namespace terragrid {
namespace {

// "VmRSS:    123456 kB" → bytes.
void readStatus(ProcessMemory& m) {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line)) {
    auto value = [&](const char* key) -> std::uint64_t {
      return std::strtoull(line.c_str() + std::strlen(key), nullptr, 10) * 1024u;
    };
    if (line.rfind("VmRSS:", 0) == 0) m.resident_bytes = value("VmRSS:");
    if (line.rfind("VmHWM:", 0) == 0) m.highest_resident_bytes = value("VmHWM:");
  }
}

#ifdef TERRAGRID_JEMALLOC
// One of jemalloc's size_t or unsigned statistics; 0 where the name is unknown.
template <typename T>
std::uint64_t statistic(const char* name) {
  T value = 0;
  std::size_t size = sizeof(value);
  if (mallctl(name, &value, &size, nullptr, 0) != 0) return 0;
  return static_cast<std::uint64_t>(value);
}

void readJemalloc(ProcessMemory& m) {
  // The stats.* figures are a snapshot taken at the last "epoch" write: take a new one.
  std::uint64_t epoch = 1;
  std::size_t size = sizeof(epoch);
  if (mallctl("epoch", &epoch, &size, &epoch, size) != 0) return;
  m.allocator = "jemalloc";
  m.heap_in_use_bytes = statistic<std::size_t>("stats.allocated");
  m.heap_active_bytes = statistic<std::size_t>("stats.active");
  m.heap_resident_bytes = statistic<std::size_t>("stats.resident");
  m.heap_system_bytes = statistic<std::size_t>("stats.mapped");
  m.heap_retained_bytes = statistic<std::size_t>("stats.retained");
  m.heap_metadata_bytes = statistic<std::size_t>("stats.metadata");
  m.heap_free_bytes =
      m.heap_system_bytes > m.heap_in_use_bytes ? m.heap_system_bytes - m.heap_in_use_bytes : 0;
  // Dirty pages of all arenas together (arena index MALLCTL_ARENAS_ALL), counted in pages.
  static_assert(MALLCTL_ARENAS_ALL == 4096);
  m.heap_dirty_bytes =
      statistic<std::size_t>("stats.arenas.4096.pdirty") * statistic<std::size_t>("arenas.page");
  m.heap_arenas = statistic<unsigned>("arenas.narenas");
}
#endif

}  // namespace

ProcessMemory readProcessMemory() {
  ProcessMemory m;
  readStatus(m);
#ifdef TERRAGRID_JEMALLOC
  readJemalloc(m);
#endif
  return m;
}

}  // namespace terragrid
