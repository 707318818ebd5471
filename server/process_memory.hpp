#pragma once
// What the server process holds in memory, in parts a user can compare (/status "memory",
// /metrics terragrid_process_* and terragrid_heap_*): the kernel's resident set, and the malloc
// heap as the allocator the server runs on counts it. terragrid-server links jemalloc
// (server/CMakeLists.txt; sanitizer builds keep the system allocator, whose heap is not read:
// allocator "system", heap figures 0). Issue 12's "RSS flat after the first km" is judged on
// these parts, not on VmRSS alone.
#include <cstdint>

namespace terragrid {

struct ProcessMemory {
  std::uint64_t resident_bytes = 0;          // VmRSS
  std::uint64_t highest_resident_bytes = 0;  // VmHWM
  const char* allocator = "system";          // "jemalloc" where the heap below is read
  // jemalloc's statistics (mallctl "stats.*", refreshed by "epoch"), all arenas together.
  std::uint64_t heap_in_use_bytes = 0;    // stats.allocated: handed out to the program
  std::uint64_t heap_active_bytes = 0;    // stats.active: pages holding live blocks (in use plus
                                          // the free slots of partly used slabs)
  std::uint64_t heap_resident_bytes = 0;  // stats.resident: the heap's resident pages (active,
                                          // metadata, freed pages not yet given back)
  std::uint64_t heap_system_bytes = 0;    // stats.mapped: obtained from the kernel now
  std::uint64_t heap_free_bytes = 0;      // system − in use: held but not handed out
  std::uint64_t heap_dirty_bytes = 0;     // freed pages kept for reuse until their decay time
  std::uint64_t heap_retained_bytes = 0;  // stats.retained: address space given back to the
                                          // kernel's page pool (not resident), kept mapped
  std::uint64_t heap_metadata_bytes = 0;  // stats.metadata: the allocator's own bookkeeping
  std::uint64_t heap_arenas = 0;          // arenas.narenas
};

// Reads /proc/self/status and the allocator's counters (a few microseconds: a status answer,
// not per scan).
ProcessMemory readProcessMemory();

}  // namespace terragrid
