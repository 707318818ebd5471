#pragma once
// Counts the program's heap allocations: a replacing global operator new/delete, for the
// programs that measure allocations per scan (bench_segmentation, terragrid_alloc_tests).
// Include it in exactly one translation unit of a program (replacement functions may not be
// inline); read g_allocations around the code measured.
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"

#include <atomic>
#include <cstdlib>
#include <new>

static std::atomic<long> g_allocations{0};
void* operator new(std::size_t size) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::malloc(size ? size : 1)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
