#pragma once
// What the server process holds in memory, in parts a user can compare (/status "memory",
// /metrics terragrid_process_* and terragrid_heap_*): the kernel's resident set, and glibc's
// malloc heap — bytes handed out, bytes free inside the heap (held but unused: fragmentation, or
// not yet given back by malloc_trim), bytes in mmapped blocks — per arena, since every thread
// that allocates may get an arena of its own (the map keeper deserializing stored regions and
// the octree worker inserting scans allocate in different ones). Issue 12's "RSS flat after the
// first km" is judged on these parts, not on VmRSS alone.
#include <cstdint>
#include <vector>

namespace terragrid {

struct MallocArena {
  std::uint64_t system_bytes = 0;  // obtained from the kernel for this arena now
  std::uint64_t free_bytes = 0;    // free chunks inside it (fast bins and the rest)
};

struct ProcessMemory {
  std::uint64_t resident_bytes = 0;          // VmRSS
  std::uint64_t highest_resident_bytes = 0;  // VmHWM
  // glibc's malloc (mallinfo2), all arenas together; zero without glibc.
  std::uint64_t heap_system_bytes = 0;     // arena: non-mmapped bytes obtained from the kernel
  std::uint64_t heap_in_use_bytes = 0;     // uordblks: handed out to the program
  std::uint64_t heap_free_bytes = 0;       // fordblks: free inside the heap (system − in use)
  std::uint64_t heap_mmapped_bytes = 0;    // hblkhd: large blocks each in its own mapping
  std::uint64_t heap_trimmable_bytes = 0;  // keepcost: free at the main heap's top
  // The kernel's resident pages of the heap's own mappings (/proc/self/smaps: the main arena's
  // [heap] and every thread arena's heap, the 64 MiB-aligned anonymous mappings glibc makes for
  // them). Resident minus in use is the free heap that stays in RSS: fragments of pages that
  // still hold a live block, and free pages not yet given back (malloc_trim returns those).
  std::uint64_t heap_resident_bytes = 0;
  std::vector<MallocArena> arenas;  // malloc_info's heaps, main arena first
};

// Reads /proc/self/status and the allocator's counters. malloc_info takes each arena's lock in
// turn while it reports it (a few microseconds each); call it for a status answer, not per scan.
ProcessMemory readProcessMemory();

}  // namespace terragrid
