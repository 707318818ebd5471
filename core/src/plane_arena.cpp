#include "terragrid/plane_arena.hpp"

#include <cstdint>
#include <cstring>
#include <memory>
#include <new>

#ifdef __linux__
#include <sys/mman.h>
#endif

// Under AddressSanitizer the planes stay on the heap, each with its red zones (in one mapping a
// write past a plane's end would land in the next plane unseen).
#if defined(__SANITIZE_ADDRESS__)
#define TERRAGRID_PLANES_ON_HEAP 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define TERRAGRID_PLANES_ON_HEAP 1
#endif
#endif

namespace terragrid {

namespace {
constexpr std::size_t kHugePage = std::size_t{2} << 20;
constexpr std::size_t kPage = 4096;
constexpr std::size_t kLine = 64;
std::size_t roundUp(std::size_t v, std::size_t to) { return (v + to - 1) / to * to; }
}  // namespace

PlaneArena::PlaneArena(std::size_t reserve_bytes) {
#if defined(__linux__) && !defined(TERRAGRID_PLANES_ON_HEAP)
  const std::size_t size = roundUp(reserve_bytes, kHugePage);
  if (size == 0) return;
  // Over-reserve by one huge page and trim both ends to a 2 MiB-aligned start.
  void* raw = mmap(nullptr, size + kHugePage, PROT_READ | PROT_WRITE,
                   MAP_PRIVATE | MAP_ANONYMOUS | MAP_NORESERVE, -1, 0);
  if (raw == MAP_FAILED) return;  // the heap, then
  auto* const at = static_cast<unsigned char*>(raw);
  const auto addr = reinterpret_cast<std::uintptr_t>(at);
  const std::size_t head = roundUp(addr, kHugePage) - addr;
  if (head > 0) munmap(at, head);
  if (kHugePage - head > 0) munmap(at + head + size, kHugePage - head);
  base_ = at + head;
  mapped_ = size;
  // Every 2 MiB page is then a huge page from its first touch (transparent huge pages in
  // `madvise` mode need the mark; in `never` mode the arena stays on 4 KiB pages).
  advised_ = madvise(base_, mapped_, MADV_HUGEPAGE) == 0;
#else
  (void)reserve_bytes;
#endif
}

PlaneArena::~PlaneArena() {
#ifdef __linux__
  if (base_ != nullptr) munmap(base_, mapped_);
#endif
}

void* PlaneArena::allocate(std::size_t bytes, std::size_t align) {
  if (base_ == nullptr || sealed_ || align > kPage) return nullptr;
  const std::size_t start = roundUp(used_, align > kLine ? align : kLine);
  if (start > mapped_ || bytes > mapped_ - start) return nullptr;
  used_ = start + bytes;
  return base_ + start;
}

void PlaneArena::seal() {
  if (base_ == nullptr || sealed_) return;
  sealed_ = true;
#ifdef __linux__
  const std::size_t keep = roundUp(used_, kPage);
  const std::size_t huge = advised_ ? used_ / kHugePage * kHugePage : 0;
  huge_ = huge;
  if (keep == 0) {
    munmap(base_, mapped_);
    base_ = nullptr;
    mapped_ = 0;
    return;
  }
  if (advised_ && huge < keep) {
    // The last 2 MiB page is only partly used: its huge page would hold up to 2 MiB that nothing
    // uses. Its used part moves to a new mapping on 4 KiB pages (mapped over it in place, so the
    // huge page is released with the rest of the reservation below).
    const std::size_t tail = used_ - huge;
    const std::unique_ptr<unsigned char[]> copy(new unsigned char[tail]);
    std::memcpy(copy.get(), base_ + huge, tail);
    if (mmap(base_ + huge, keep - huge, PROT_READ | PROT_WRITE,
             MAP_PRIVATE | MAP_ANONYMOUS | MAP_FIXED, -1, 0) == MAP_FAILED) {
      throw std::bad_alloc();  // MAP_FIXED over our own mapping: only out of memory fails here
    }
    std::memcpy(base_ + huge, copy.get(), tail);
  }
  if (keep < mapped_) munmap(base_ + keep, mapped_ - keep);
  mapped_ = keep;
#endif
}

}  // namespace terragrid
