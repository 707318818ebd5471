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
// arena's heap. glibc maps those HEAP_MAX_SIZE-aligned (64 MiB on 64-bit: 2 × the largest mmap
// threshold), read-write and anonymous; the rest of such a reservation is mapped without access
// and has no resident pages. Other anonymous mappings (thread stacks, blocks above the mmap
// threshold) are almost never so aligned; one that is would count here.
std::uint64_t readHeapResident() {
  constexpr std::uint64_t kHeapAlign = std::uint64_t{64} << 20;
  std::ifstream in("/proc/self/smaps");
  std::string line;
  std::uint64_t resident = 0;
  bool heap = false;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    const char c = line[0];
    const bool header = (c >= '0' && c <= '9') || (c >= 'a' && c <= 'f');
    if (header && line.find('-') != std::string::npos && line.find(' ') > line.find('-')) {
      // "start-end perms offset dev inode [name]"
      char* end = nullptr;
      const std::uint64_t start = std::strtoull(line.c_str(), &end, 16);
      char perms[8] = {};
      unsigned long long offset = 0, inode = 0;
      char dev[16] = {};
      int name_at = 0;
      heap = false;
      if (std::sscanf(end + 1, "%*x %7s %llx %15s %llu %n", perms, &offset, dev, &inode,
                      &name_at) >= 4) {
        const char* name = end + 1 + name_at;
        const bool anonymous = inode == 0 && (*name == '\0' || *name == '\n');
        heap = std::strcmp(name, "[heap]") == 0 ||
               (anonymous && std::strncmp(perms, "rw", 2) == 0 && start % kHeapAlign == 0);
      }
      continue;
    }
    if (heap && line.rfind("Rss:", 0) == 0)
      resident += std::strtoull(line.c_str() + 4, nullptr, 10) * 1024u;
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
