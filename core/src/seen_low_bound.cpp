#include "seen_low_bound.hpp"

#include <algorithm>
#include <cmath>

#include "thread_pool.hpp"

namespace terragrid {

SeenLowBound::SeenLowBound(int cells, float rise, float margin, int tasks)
    : n_(cells),
      rise_(rise),
      margin_(margin),
      seen_(static_cast<std::size_t>(cells) * static_cast<std::size_t>(cells), kNone),
      tasks_(std::max(tasks, 1)),
      rows_(static_cast<std::size_t>(tasks_) * kRing * 3 * static_cast<std::size_t>(cells),
            kFloatMax) {}

void SeenLowBound::reset(float z_ref) {
  z_ref_ = z_ref;
  std::fill(seen_.begin(), seen_.end(), kNone);
}

// Every loop below is branch-free over contiguous runs, so it runs on vector lanes (the first
// form, a branch per cell and the heights through col_index, took 0.45 ms a scan on KITTI),
// compiled also for AVX2's eight lanes and AVX-512's sixteen (x86-64-v4: the bound's three passes
// 0.19-0.20 -> 0.16-0.17 samples per indexPoints sample, docs/benchmarks.md, eighteenth session;
// chosen at load time; min, add, multiply and conversions only, no contraction: the same floats
// and integers). Not under clang: its clones of these member functions left `apply` undefined
// when the fuzz build linked.
#if defined(__x86_64__) && !defined(__clang__) && !defined(__SANITIZE_ADDRESS__) && \
    !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("arch=x86-64-v4", "avx2", "default")))
#endif
void SeenLowBound::decodeRow(int q, const float* low, const int* row_offset, const int* col_index,
                             float* ring) {
  const int n = n_;
  std::int16_t* const seen = seen_.data() + row_offset[q];
  float* const out = own(ring, q);
  const float z_ref = z_ref_;
  // A row's cells are two contiguous runs in the ring buffer: logical c at c + col0 up to the
  // wrap, then at c − split.
  const int col0 = col_index[0];
  const int split = n - col0;
  if (low != nullptr) addRow(q, low, row_offset, col_index);
  auto run = [&](int c_lo, int c_hi, const std::int16_t* stored) {
    // kNone decodes to float max (float max + a height is float max).
    for (int c = c_lo; c < c_hi; ++c) {
      const int e = stored[c];
      out[c] = static_cast<float>(e == kNone) * kFloatMax + (z_ref + static_cast<float>(e) * 0.01f);
    }
  };
  run(0, split, seen + col0);
  run(split, n, seen - split);
  float* const m3 = min3(ring, q);
  float* const m5 = min5(ring, q);
  for (int c = 1; c + 1 < n; ++c) m3[c] = std::min(std::min(out[c - 1], out[c]), out[c + 1]);
  for (int c = 2; c + 2 < n; ++c)
    m5[c] = std::min(std::min(m3[c - 1], m3[c + 1]), std::min(out[c - 2], out[c + 2]));
}

#if defined(__x86_64__) && !defined(__clang__) && !defined(__SANITIZE_ADDRESS__) && \
    !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("arch=x86-64-v4", "avx2", "default")))
#endif
void SeenLowBound::clampRows(int r_lo, int r_hi, const float* low, float* height,
                             const int* row_offset, const int* col_index, const int* disc_lo,
                             const int* disc_hi, float* ring) {
  const int n = n_;
  auto decode = [&](int q) {
    decodeRow(q, low ? low + static_cast<std::size_t>(q) * static_cast<std::size_t>(n) : nullptr,
              row_offset, col_index, ring);
  };
  for (int q = r_lo - 2; q < r_lo + 2; ++q) decode(q);
  const float rise = rise_, rise2 = 2.f * rise_, margin = margin_;
  const int col0 = col_index[0];
  const int split = n - col0;
  for (int r = r_lo; r < r_hi; ++r) {
    decode(r + 2);  // rows r − 2 … r + 2 are in the ring now
    const float *o = own(ring, r), *a3 = min3(ring, r - 1), *b3 = min3(ring, r),
                *c3 = min3(ring, r + 1);
    const float *a5 = min5(ring, r - 2), *b5 = min5(ring, r - 1), *c5 = min5(ring, r),
                *d5 = min5(ring, r + 1), *e5 = min5(ring, r + 2);
    float* const row = height + row_offset[r];
    // Logical columns [c_lo, c_hi) with their heights at h[c].
    auto clampRun = [&](int c_lo, int c_hi, float* h) {
      for (int c = c_lo; c < c_hi; ++c) {
        const float ring1 = std::min(std::min(a3[c], b3[c]), c3[c]) + rise;
        const float ring2 =
            std::min(std::min(std::min(a5[c], b5[c]), std::min(c5[c], d5[c])), e5[c]) + rise2;
        const float bound = std::min(std::min(o[c], ring1), ring2) + margin;
        h[c] = std::min(h[c], bound);
      }
    };
    auto clamp = [&](int c_lo, int c_hi) {
      clampRun(c_lo, std::min(c_hi, split), row + col0);
      clampRun(std::max(c_lo, split), c_hi, row - split);
    };
    const int lo = std::min(disc_lo[r], n - 2), hi = std::max(disc_hi[r], 2);
    clamp(2, lo);
    clamp(std::max(hi, lo), n - 2);
  }
}

#if defined(__x86_64__) && !defined(__clang__) && !defined(__SANITIZE_ADDRESS__) && \
    !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("arch=x86-64-v4", "avx2", "default")))
#endif
void SeenLowBound::addRow(int q, const float* low, const int* row_offset, const int* col_index) {
  const int n = n_;
  std::int16_t* const seen = seen_.data() + row_offset[q];
  const float z_ref = z_ref_;
  const int col0 = col_index[0];
  const int split = n - col0;
  // A row's cells are two contiguous runs in the ring buffer: logical c at c + col0 up to the
  // wrap, then at c − split.
  auto run = [&](int c_lo, int c_hi, std::int16_t* stored) {
    for (int c = c_lo; c < c_hi; ++c) {
      // This scan's low point x in cm above z_ref, rounded up (so the decoded bound is not below
      // the point, within the float's rounding) as 32768 − ⌊32768 − x⌋, the floor a truncation
      // of a non-negative float: no point (float max) and a point above the range become kNone,
      // one below it the lowest value. (Written so, the loop runs on vector lanes.)
      float y = (z_ref - low[c]) * 100.f + 32768.f;
      y = y > 1.f ? y : 1.f;
      y = y < 65536.f ? y : 65536.f;
      const int cm = 32768 - static_cast<int>(y);
      const int e = stored[c];
      stored[c] = static_cast<std::int16_t>(e < cm ? e : cm);
    }
  };
  run(0, split, seen + col0);
  run(split, n, seen - split);
}

void SeenLowBound::apply(const float* low, float* height, const int* row_offset,
                         const int* col_index, const int* disc_lo, const int* disc_hi) {
  if (n_ < 5) return;
  clampRows(2, n_ - 2, low, height, row_offset, col_index, disc_lo, disc_hi, rows_.data());
}

void SeenLowBound::addLowPoints(int part, int parts, const float* low, const int* row_offset,
                                const int* col_index) {
  const int n = n_;
  const int q_lo = static_cast<int>(static_cast<long long>(n) * part / parts);
  const int q_hi = static_cast<int>(static_cast<long long>(n) * (part + 1) / parts);
  for (int q = q_lo; q < q_hi; ++q)
    addRow(q, low + static_cast<std::size_t>(q) * static_cast<std::size_t>(n), row_offset,
           col_index);
}

void SeenLowBound::clamp(ThreadPool& pool, int tasks, float* height, const int* row_offset,
                         const int* col_index, const int* disc_lo, const int* disc_hi) {
  if (n_ < 5) return;
  tasks = std::max(std::min(tasks, tasks_), 1);
  const int n = n_;
  // A band decodes the rows beside its own, whose low points another band added.
  pool.run(tasks, [&](int part) {
    const int r_lo = 2 + static_cast<int>(static_cast<long long>(n - 4) * part / tasks);
    const int r_hi = 2 + static_cast<int>(static_cast<long long>(n - 4) * (part + 1) / tasks);
    if (r_lo < r_hi) {
      clampRows(
          r_lo, r_hi, nullptr, height, row_offset, col_index, disc_lo, disc_hi,
          rows_.data() + static_cast<std::size_t>(part) * kRing * 3 * static_cast<std::size_t>(n));
    }
  });
}

std::size_t SeenLowBound::memoryBytes() const {
  return seen_.capacity() * sizeof(seen_[0]) + rows_.capacity() * sizeof(rows_[0]);
}

}  // namespace terragrid
