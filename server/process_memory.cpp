#include "process_memory.hpp"

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>

#ifdef __GLIBC__
#include <malloc.h>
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

#ifdef __GLIBC__
// Rss of the malloc heap's mappings in /proc/self/smaps: [heap] (the main arena) and each thread
// arena's heap. glibc reserves each of those as HEAP_MAX_SIZE (64 MiB on 64-bit) at an aligned
// start, read-write where it is in use and without access ("---p") for the rest of the
// reservation. So a heap is an anonymous read-write mapping at a 64 MiB-aligned start that ends
// there, or is followed directly by an anonymous mapping without access that ends there. Other
// anonymous mappings (the segmenter's 2 MiB-aligned plane arena, thread stacks, blocks above the
// mmap threshold) can start so aligned, but do not end as a heap does: they are not counted.
std::uint64_t readHeapResident() {
  constexpr std::uint64_t kHeapSize = std::uint64_t{64} << 20;
  std::ifstream in("/proc/self/smaps");
  std::string line;
  std::uint64_t resident = 0;
  bool counted = false;  // the mapping being read is a heap: its Rss counts
  bool pending = false;  // ... may be a thread arena's heap: its Rss waits for the next mapping
  std::uint64_t pending_start = 0, pending_end = 0, pending_rss = 0;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    const char c = line[0];
    const bool header = (c >= '0' && c <= '9') || (c >= 'a' && c <= 'f');
    if (header && line.find('-') != std::string::npos && line.find(' ') > line.find('-')) {
      // "start-end perms offset dev inode [name]"
      char* end = nullptr;
      const std::uint64_t start = std::strtoull(line.c_str(), &end, 16);
      const std::uint64_t stop = std::strtoull(end + 1, &end, 16);
      char perms[8] = {};
      unsigned long long offset = 0, inode = 0;
      char dev[16] = {};
      int name_at = 0;
      bool anonymous = false, named_heap = false;
      if (std::sscanf(end, " %7s %llx %15s %llu %n", perms, &offset, dev, &inode, &name_at) >= 4) {
        const char* name = end + name_at;
        anonymous = inode == 0 && (*name == '\0' || *name == '\n');
        named_heap = std::strcmp(name, "[heap]") == 0;
      }
      const bool rw = std::strncmp(perms, "rw", 2) == 0;
      if (pending) {
        // The reservation's rest without access, ending where the heap's 64 MiB end: a heap.
        if (anonymous && std::strncmp(perms, "---", 3) == 0 && start == pending_end &&
            stop == pending_start + kHeapSize)
          resident += pending_rss;
        pending = false;
      }
      const bool aligned = anonymous && rw && start % kHeapSize == 0;
      counted = named_heap || (aligned && stop == start + kHeapSize);
      if (aligned && !counted) {
        pending = true;
        pending_start = start;
        pending_end = stop;
        pending_rss = 0;
      }
      continue;
    }
    if (line.rfind("Rss:", 0) == 0) {
      const std::uint64_t rss = std::strtoull(line.c_str() + 4, nullptr, 10) * 1024u;
      if (counted)
        resident += rss;
      else if (pending)
        pending_rss += rss;
    }
  }
  return resident;
}

// The number after `attr="` in `line`, if the attribute is there.
bool attribute(const std::string& line, const char* attr, std::uint64_t& out) {
  const std::string key = std::string(attr) + "=\"";
  const auto at = line.find(key);
  if (at == std::string::npos) return false;
  out = std::strtoull(line.c_str() + at + key.size(), nullptr, 10);
  return true;
}

// malloc_info's XML: per <heap nr="N"> its <total type="fast"|"rest" size=...> (free chunks)
// and <system type="current" size=...>; the totals after the last heap are not an arena's.
std::vector<MallocArena> readArenas() {
  std::vector<MallocArena> arenas;
  char* text = nullptr;
  std::size_t size = 0;
  FILE* out = open_memstream(&text, &size);
  if (out == nullptr) return arenas;
  const bool ok = malloc_info(0, out) == 0;
  std::fclose(out);
  if (ok && text != nullptr) {
    bool in_heap = false;
    std::size_t begin = 0;
    const std::string xml(text, size);
    while (begin < xml.size()) {
      std::size_t end = xml.find('\n', begin);
      if (end == std::string::npos) end = xml.size();
      const std::string line = xml.substr(begin, end - begin);
      begin = end + 1;
      std::uint64_t v = 0;
      if (line.find("<heap nr=") != std::string::npos) {
        arenas.emplace_back();
        in_heap = true;
      } else if (line.find("</heap>") != std::string::npos) {
        in_heap = false;
      } else if (in_heap && (line.find("<total type=\"fast\"") != std::string::npos ||
                             line.find("<total type=\"rest\"") != std::string::npos)) {
        if (attribute(line, "size", v)) arenas.back().free_bytes += v;
      } else if (in_heap && line.find("<system type=\"current\"") != std::string::npos) {
        if (attribute(line, "size", v)) arenas.back().system_bytes = v;
      }
    }
  }
  std::free(text);
  return arenas;
}
#endif

}  // namespace

ProcessMemory readProcessMemory() {
  ProcessMemory m;
  readStatus(m);
#ifdef __GLIBC__
  const struct mallinfo2 mi = mallinfo2();
  m.heap_system_bytes = mi.arena;
  m.heap_in_use_bytes = mi.uordblks;
  m.heap_free_bytes = mi.fordblks;
  m.heap_mmapped_bytes = mi.hblkhd;
  m.heap_trimmable_bytes = mi.keepcost;
  m.arenas = readArenas();
  m.heap_resident_bytes = readHeapResident();
#endif
  return m;
}

}  // namespace terragrid
