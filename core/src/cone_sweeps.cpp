#include "cone_sweeps.hpp"

#include <algorithm>
#include <cstring>

namespace terragrid {

namespace {

using Lanes = float __attribute__((vector_size(4 * kConeBlockRows)));
constexpr float kMax = __FLT_MAX__;

template <class V>
[[gnu::always_inline]] inline V load(const float* p) {
  V v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
template <class V>
[[gnu::always_inline]] inline void store(float* p, const V& v) {
  std::memcpy(p, &v, sizeof v);
}
template <class V>
[[gnu::always_inline]] inline V splat(float x) {
  if constexpr (sizeof(V) == sizeof(float)) {
    return x;
  } else {
    return V{} + x;
  }
}

// std::min(a, b) lane by lane: b if b < a, else a (the same operand for ±0 and NaN).
template <class V>
[[gnu::always_inline]] inline V minOf(V a, V b) {
  return b < a ? b : a;
}

// std::max(a, b) lane by lane: b if a < b, else a.
template <class V>
[[gnu::always_inline]] inline V maxOf(V a, V b) {
  return a < b ? b : a;
}

// The reach from neighbour `from` into cell `at` (reach r, trend t: rise per cell of the ground
// last seen before the gap, gap k: unseen cells since it). The neighbour's anchor is that ground:
// its reach less the rise through its gap. Into a cell without points (l = float max) the gap
// grows and the reach follows the anchor's trend, at most gap_rise above that line and never
// steeper than the slope limit (a gap longer than gap_cells: the slope limit); into a cell whose
// low point is at most `accept` above the neighbour's reach, the low point or a rise at the slope
// limit, the trend measured from the anchor (less trend_noise, within 0 ... rise); under a higher
// surface level. Nothing from an unreached neighbour. A cell already as low keeps its state; if
// it is ground (gap 0, reached), its trend is the steeper of its sides'. Every lane does the
// scalar rule's float operations in the same order.
template <class V>
[[gnu::always_inline]] inline void walkTo(float* reach, float* trend, float* gap, const float* low,
                                          std::ptrdiff_t at, std::ptrdiff_t from,
                                          const ConeSweepInput& in) {
  const V max = splat<V>(kMax);
  const V zero = splat<V>(0.f);
  const float rise = in.rise;
  auto gap_rise_of = [&](V k, V t) {
    return k > in.gap_cells ? k * rise : minOf(k * rise, k * t + in.gap_rise);
  };
  auto trend_of = [&](V r, V a, V k) {
    return minOf(maxOf((r - a) / (k + 1.f) - in.trend_noise, zero), splat<V>(rise));
  };
  const V rp = load<V>(reach + from), tp = load<V>(trend + from), kp = load<V>(gap + from);
  const V l = load<V>(low + at);
  const V rc = load<V>(reach + at), tc = load<V>(trend + at), kc = load<V>(gap + at);
  const V anchor = rp - gap_rise_of(kp, tp);
  const V k_unseen = kp + 1.f;
  const V r_unseen = anchor + gap_rise_of(k_unseen, tp);
  const V r_ground = minOf(l, rp + rise);
  const auto unseen = l == max;
  const auto ground = l <= rp + in.accept;
  const V cr = unseen ? r_unseen : (ground ? r_ground : rp);
  const V ct = unseen ? tp : (ground ? trend_of(r_ground, anchor, kp) : tp);
  const V ck = unseen ? k_unseen : (ground ? zero : kp);
  const auto valid = rp != max;
  const auto better = valid & (cr < rc);
  const auto stand = valid & (better == 0) & (kc == 0.f) & (rc != max);
  store(reach + at, better ? cr : rc);
  store(trend + at, better ? ct : (stand ? maxOf(tc, trend_of(rc, anchor, kp)) : tc));
  store(gap + at, better ? ck : kc);
}

// Cell `at` of the cone and the reach after a neighbour (`from`) with the low point of `at`.
template <class V>
[[gnu::always_inline]] inline void sweepCell(float* cone, float* reach, float* trend, float* gap,
                                             const float* low, std::ptrdiff_t at,
                                             std::ptrdiff_t from, const ConeSweepInput& in) {
  store(cone + at, minOf(load<V>(cone + at), load<V>(cone + from) + in.rise));
  walkTo<V>(reach, trend, gap, low, at, from, in);
}

// The seeds of `count` cells: old terrain where it is confident (else float max) into the reach,
// the lower of it and the low point into the cone.
[[gnu::always_inline]] inline void seedRun(const float* height, const float* confidence,
                                           const float* low, float confident, int count,
                                           float* cone, float* reach) {
  constexpr int kLanes = static_cast<int>(sizeof(Lanes) / sizeof(float));
  auto cell = [&]<class V>(int c) __attribute__((always_inline)) {
    const V old = load<V>(confidence + c) > confident ? load<V>(height + c) : splat<V>(kMax);
    store(reach + c, old);
    store(cone + c, minOf(load<V>(low + c), old));
  };
  int c = 0;
  for (; c + kLanes <= count; c += kLanes) cell.operator()<Lanes>(c);
  for (; c < count; ++c) cell.operator()<float>(c);
}

// Eight rows of eight floats (at src + k · src_stride) as eight columns (at dst + c · dst_stride):
// the 8 × 8 transpose in three rounds of shuffles (pairs of floats, pairs of pairs, halves).
static_assert(kConeBlockRows == 8, "transpose8 moves 8 × 8 tiles");
[[gnu::always_inline]] inline void transpose8(const float* src, std::ptrdiff_t src_stride,
                                              float* dst, std::ptrdiff_t dst_stride) {
  Lanes r[8];
  for (int k = 0; k < 8; ++k) r[k] = load<Lanes>(src + k * src_stride);
  Lanes t[8];
  for (int k = 0; k < 8; k += 2) {
    t[k] = __builtin_shufflevector(r[k], r[k + 1], 0, 8, 1, 9, 4, 12, 5, 13);
    t[k + 1] = __builtin_shufflevector(r[k], r[k + 1], 2, 10, 3, 11, 6, 14, 7, 15);
  }
  // s[q] holds columns q and q + 4 of rows 0-3 (q < 4) or of rows 4-7 (s[q + 4]).
  Lanes s[8];
  for (int h = 0; h < 8; h += 4) {
    s[h] = __builtin_shufflevector(t[h], t[h + 2], 0, 1, 8, 9, 4, 5, 12, 13);
    s[h + 1] = __builtin_shufflevector(t[h], t[h + 2], 2, 3, 10, 11, 6, 7, 14, 15);
    s[h + 2] = __builtin_shufflevector(t[h + 1], t[h + 3], 0, 1, 8, 9, 4, 5, 12, 13);
    s[h + 3] = __builtin_shufflevector(t[h + 1], t[h + 3], 2, 3, 10, 11, 6, 7, 14, 15);
  }
  for (int q = 0; q < 4; ++q) {
    store(dst + q * dst_stride, __builtin_shufflevector(s[q], s[q + 4], 0, 1, 2, 3, 8, 9, 10, 11));
    store(dst + (q + 4) * dst_stride,
          __builtin_shufflevector(s[q], s[q + 4], 4, 5, 6, 7, 12, 13, 14, 15));
  }
}

}  // namespace

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("avx2", "default")))
#endif
void coneRowSweeps(const ConeSweepInput& in, std::size_t r_lo, std::size_t r_hi, float* cone,
                   float* reach, float* trend, float* gap, float* scratch) {
  constexpr std::ptrdiff_t kRows = static_cast<std::ptrdiff_t>(kConeBlockRows);
  const int n = in.n;
  const int split = n - in.col0;
  const std::size_t under_row = static_cast<std::size_t>(n / 2 - 1);
  const std::size_t under_col = static_cast<std::size_t>(n / 2 - 1);
  // Column c of the block at [c · kRows, (c + 1) · kRows).
  float* const t_cone = scratch;
  float* const t_reach = t_cone + kRows * n;
  float* const t_low = t_reach + kRows * n;
  float* const t_trend = t_low + kRows * n;
  float* const t_gap = t_trend + kRows * n;
  for (std::size_t r0 = r_lo; r0 < r_hi; r0 += kConeBlockRows) {
    const std::size_t rows = std::min(kConeBlockRows, r_hi - r0);
    for (std::size_t k = 0; k < kConeBlockRows; ++k) {
      if (k >= rows) {
        // Lanes without a row: any finite value, never written back.
        for (int c = 0; c < n; ++c) {
          t_cone[c * kRows + k] = t_reach[c * kRows + k] = t_low[c * kRows + k] = kMax;
        }
        continue;
      }
      // The seeds into the row's own cells (contiguous, on vector lanes); the block is filled
      // from the rows below.
      const float* low = in.low + (r0 + k) * n;
      float* cone_row = cone + (r0 + k) * n;
      float* reach_row = reach + (r0 + k) * n;
      // The ring buffer's columns are two contiguous runs: c → c + col0 up to the wrap, then
      // c → c − split.
      const std::size_t ro = static_cast<std::size_t>(in.row_offset[r0 + k]);
      seedRun(in.height + ro + in.col0, in.confidence + ro + in.col0, low, in.confident, split,
              cone_row, reach_row);
      seedRun(in.height + ro, in.confidence + ro, low + split, in.confident, n - split,
              cone_row + split, reach_row + split);
      if (r0 + k == under_row) reach_row[under_col] = std::min(reach_row[under_col], in.base_z);
    }
    // Rows r0 … of an N-wide array into a block and back: 8 × 8 tiles on vector lanes when the
    // block is full, the rest one float at a time.
    auto toBlock = [&](const float* rows_at, float* block) __attribute__((always_inline)) {
      int c = 0;
      if (rows == kConeBlockRows) {
        for (; c + kRows <= n; c += kRows) transpose8(rows_at + c, n, block + c * kRows, kRows);
      }
      for (; c < n; ++c) {
        for (std::size_t k = 0; k < rows; ++k) block[c * kRows + k] = rows_at[k * n + c];
      }
    };
    auto fromBlock = [&](const float* block, float* rows_at) __attribute__((always_inline)) {
      int c = 0;
      if (rows == kConeBlockRows) {
        for (; c + kRows <= n; c += kRows) transpose8(block + c * kRows, kRows, rows_at + c, n);
      }
      for (; c < n; ++c) {
        for (std::size_t k = 0; k < rows; ++k) rows_at[k * n + c] = block[c * kRows + k];
      }
    };
    toBlock(in.low + r0 * n, t_low);
    toBlock(cone + r0 * n, t_cone);
    toBlock(reach + r0 * n, t_reach);
    // The reach's trend and gap start at 0 on every lane (a seed is ground; the rest is unreached).
    std::fill(t_trend, t_trend + kRows * n, 0.f);
    std::fill(t_gap, t_gap + kRows * n, 0.f);
    for (std::ptrdiff_t c = 1; c < n; ++c)
      sweepCell<Lanes>(t_cone, t_reach, t_trend, t_gap, t_low, c * kRows, (c - 1) * kRows, in);
    for (std::ptrdiff_t c = n - 2; c >= 0; --c)
      sweepCell<Lanes>(t_cone, t_reach, t_trend, t_gap, t_low, c * kRows, (c + 1) * kRows, in);
    fromBlock(t_cone, cone + r0 * n);
    fromBlock(t_reach, reach + r0 * n);
    fromBlock(t_trend, trend + r0 * n);
    fromBlock(t_gap, gap + r0 * n);
  }
}

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("avx2", "default")))
#endif
void coneColumnSweeps(const ConeSweepInput& in, std::size_t c_lo, std::size_t c_hi, float* cone,
                      float* reach, float* trend, float* gap, float* pure) {
  constexpr std::size_t kLanes = sizeof(Lanes) / sizeof(float);
  const std::ptrdiff_t n = in.n;
  const float* const low = in.low;
  const float rise = in.rise;
  // (Every helper lambda here is always_inline: one left outlined is compiled for the default
  // instruction set, not the AVX2 clone, and its eight-lane vectors go through memory.)
  // Each row of columns [c_lo, c_hi): eight at a time, then one at a time.
  auto alongRow = [&](auto&& vectors, auto&& scalar) __attribute__((always_inline)) {
    std::size_t c = c_lo;
    for (; c + kLanes <= c_hi; c += kLanes) vectors(static_cast<std::ptrdiff_t>(c));
    for (; c < c_hi; ++c) scalar(static_cast<std::ptrdiff_t>(c));
  };
  for (std::ptrdiff_t r = 1; r < n; ++r) {
    const std::ptrdiff_t row = r * n;
    alongRow(
        [&](std::ptrdiff_t c) __attribute__((always_inline)) {
          sweepCell<Lanes>(cone, reach, trend, gap, low, row + c, row - n + c, in);
        },
        [&](std::ptrdiff_t c) __attribute__((always_inline)) {
          sweepCell<float>(cone, reach, trend, gap, low, row + c, row - n + c, in);
        });
  }
  // Backward: the cone's own sweep carries its own value (pure) from row to row; what is stored is
  // the lower of it and the reach.
  auto lastRow = [&]<class V>(std::ptrdiff_t c) __attribute__((always_inline)) {
    const std::ptrdiff_t at = (n - 1) * n + c;
    const V own = load<V>(cone + at);
    store(pure + c, own);
    store(cone + at, minOf(own, load<V>(reach + at)));
  };
  alongRow(
      [&](std::ptrdiff_t c) __attribute__((always_inline)) { lastRow.operator()<Lanes>(c); },
      [&](std::ptrdiff_t c) __attribute__((always_inline)) { lastRow.operator()<float>(c); });
  for (std::ptrdiff_t r = n - 2; r >= 0; --r) {
    const std::ptrdiff_t row = r * n;
    auto cell = [&]<class V>(std::ptrdiff_t c) __attribute__((always_inline)) {
      const std::ptrdiff_t at = row + c;
      const V own = minOf(load<V>(cone + at), load<V>(pure + c) + rise);
      walkTo<V>(reach, trend, gap, low, at, at + n, in);
      const V reached = load<V>(reach + at);
      store(pure + c, own);
      store(cone + at, minOf(own, reached));
    };
    alongRow(
        [&](std::ptrdiff_t c) __attribute__((always_inline)) { cell.operator()<Lanes>(c); },
        [&](std::ptrdiff_t c) __attribute__((always_inline)) { cell.operator()<float>(c); });
  }
}

}  // namespace terragrid
