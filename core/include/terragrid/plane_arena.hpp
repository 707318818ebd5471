#pragma once
// PlaneArena: the segmenter's large planes (the grid's layers, the cell records and per-cell
// planes, the per-point cell and kind buffers) in one mapping on 2 MiB pages.
//
// Why: the state is ~20 MB reached by scattered per-point and per-cell accesses; on 4 KiB pages
// that is ~5000 pages, far more than the TLB holds, so most scattered accesses also walk the page
// tables (in a VM a two-dimensional walk). On 2 MiB pages it is ten.
//
// How (Linux): the arena reserves address space 2 MiB-aligned, marks it MADV_HUGEPAGE
// (transparent huge pages in `madvise` mode give huge pages only where asked) and hands it out in
// order, 64-byte aligned, while the segmenter is built; its constructors fill every plane, so each
// 2 MiB page is faulted in there, once, as a huge page (not 512 faults, and not in the first
// scan). seal() ends that: the last, partly used 2 MiB page is moved to 4 KiB pages and the rest
// of the reservation is unmapped, so nothing is resident beyond what the planes use (rounded up to
// 4 KiB). Every allocation after seal(), one the reservation cannot hold, or any allocation where
// the mapping failed or off Linux, is an ordinary heap allocation: the same values, only the pages
// differ. Memory handed out is released with the arena (a plane that grows leaves its block).
//
// PlaneAllocator<T> is the std::vector allocator over an arena (a null arena: the heap);
// Plane<T> the vector. A copy of a Plane is on the heap.
#include <cstddef>
#include <memory>
#include <type_traits>
#include <vector>

namespace terragrid {

class PlaneArena {
 public:
  // Reserves `reserve_bytes` of address space (nothing resident until used).
  explicit PlaneArena(std::size_t reserve_bytes);
  ~PlaneArena();
  PlaneArena(const PlaneArena&) = delete;
  PlaneArena& operator=(const PlaneArena&) = delete;

  // `bytes` at a 64-byte boundary (or `align`, if larger, up to 4096); nullptr once sealed, when
  // the reservation is full or when there is none: the caller takes the heap.
  void* allocate(std::size_t bytes, std::size_t align);
  bool holds(const void* p) const {
    const auto* b = static_cast<const unsigned char*>(p);
    return base_ != nullptr && b >= base_ && b < base_ + mapped_;
  }
  // Whether there is a mapping to hand out (not off Linux, under AddressSanitizer, or when the
  // reservation failed).
  bool reserved() const { return base_ != nullptr; }
  // Ends the handing out (later allocations take the heap); see above.
  void seal();

  // Bytes mapped: before seal() what was handed out (padding included), after it that rounded
  // up to 4 KiB (the reservation's rest is unmapped).
  std::size_t mappedBytes() const { return base_ != nullptr ? (sealed_ ? mapped_ : used_) : 0; }
  // After seal(): the bytes on pages marked huge (the whole 2 MiB pages used; whether the kernel
  // gave huge pages is /proc/PID/smaps' AnonHugePages).
  std::size_t hugeBytes() const { return huge_; }

 private:
  unsigned char* base_ = nullptr;
  std::size_t mapped_ = 0;  // the reservation's size, after seal() the part kept
  std::size_t used_ = 0;
  std::size_t huge_ = 0;
  bool advised_ = false;  // MADV_HUGEPAGE took
  bool sealed_ = false;
};

template <class T>
struct PlaneAllocator {
  using value_type = T;
  using propagate_on_container_move_assignment = std::true_type;
  using propagate_on_container_swap = std::true_type;

  PlaneAllocator() = default;
  explicit PlaneAllocator(PlaneArena* a) : arena(a) {}
  template <class U>
  PlaneAllocator(const PlaneAllocator<U>& other) : arena(other.arena) {}  // NOLINT: rebind

  T* allocate(std::size_t n) {
    if (arena != nullptr) {
      if (void* p = arena->allocate(n * sizeof(T), alignof(T))) return static_cast<T*>(p);
    }
    return std::allocator<T>().allocate(n);
  }
  void deallocate(T* p, std::size_t n) {
    if (arena != nullptr && arena->holds(p)) return;  // released with the arena
    std::allocator<T>().deallocate(p, n);
  }
  PlaneAllocator select_on_container_copy_construction() const { return PlaneAllocator(); }
  template <class U>
  bool operator==(const PlaneAllocator<U>& other) const {
    return arena == other.arena;
  }
  template <class U>
  bool operator!=(const PlaneAllocator<U>& other) const {
    return arena != other.arena;
  }

  PlaneArena* arena = nullptr;
};

template <class T>
using Plane = std::vector<T, PlaneAllocator<T>>;

// An empty plane over `arena`.
template <class T>
Plane<T> planeIn(PlaneArena* arena) {
  return Plane<T>(PlaneAllocator<T>(arena));
}

// The bytes of a vector's storage outside any arena (a plane in one is counted by the arena's
// mappedBytes(), padding included).
template <class T, class A>
std::size_t heapBytes(const std::vector<T, A>& v) {
  return v.capacity() * sizeof(T);
}
template <class T>
std::size_t heapBytes(const Plane<T>& v) {
  const PlaneArena* arena = v.get_allocator().arena;
  return arena != nullptr && arena->holds(v.data()) ? 0 : v.capacity() * sizeof(T);
}

}  // namespace terragrid
