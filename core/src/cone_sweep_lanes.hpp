#pragma once
// The cone's and the reach's per-cell rule on vector lanes (cone_sweeps.cpp's sweeps): shared by
// the sweeps of eight lanes (compiled for the default instruction set and AVX2) and the column
// sweeps of sixteen lanes (cone_sweeps_wide.cpp, compiled for AVX-512). Internal to those two
// files: every helper has internal linkage, so each file's copies keep its own instruction set.
// Every lane does the scalar rule's float operations in the same order (min, add, multiply,
// divide, no contraction), so the floats are the same for every lane count and instruction set.
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>

#if defined(__AVX512F__) && defined(__AVX512BW__) && defined(__AVX512VL__)
#include <immintrin.h>
#endif

#include "cone_sweeps.hpp"

namespace terragrid {

// The row sweeps (coneRowSweeps) and the column sweeps (coneColumnSweeps) on sixteen lanes,
// compiled for AVX-512 (cone_sweeps_wide.cpp); false (and nothing done) where that file was built
// without it. Call only on a CPU with AVX-512 F, BW, DQ and VL.
bool wideConeRowSweeps(const ConeSweepInput& in, std::size_t r_lo, std::size_t r_hi, float* cone,
                       float* reach, float* trend, float* gap, float* scratch,
                       std::uint64_t* active, std::int32_t* first_seen, std::size_t block_groups);
bool wideConeColumnSweeps(const ConeSweepInput& in, std::size_t c_lo, std::size_t c_hi, float* cone,
                          float* reach, float* trend, float* gap, float* pure,
                          const std::uint64_t* active, const std::int32_t* first_seen,
                          std::size_t parts);

namespace {

using Lanes = float __attribute__((vector_size(4 * kConeLaneRows)));
using WallBytes = std::uint8_t __attribute__((vector_size(kConeLaneRows)));  // one per lane
constexpr float kMax = __FLT_MAX__;
// kMax's bits: a cell is unreached where its reach has exactly these (anyReached, seedRun,
// markActive compare bits, not floats).
constexpr std::uint32_t kMaxBits = 0x7f7fffffu;
static_assert(sizeof(float) == sizeof(kMaxBits) && __FLT_MAX__ == 0x1.fffffep127f);
// Sixteen lanes (AVX-512's registers) for the column sweeps on CPUs that have them (chosen at
// load time, coneColumnSweeps): every lane does the float operations of eight lanes or one.
using WideLanes = float __attribute__((vector_size(2 * sizeof(Lanes))));

template <class V>
[[gnu::always_inline]] inline V load(const float* p) {
  V v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
// A cell's wall flag as 0 or 1 on every lane: from the row sweep's transposed block (bit 16 of
// the 32-bit integer it holds per cell, beside the shadow's codes, see loadShadow) or from the
// bytes of the flags in memory (the column sweeps).
template <class V>
[[gnu::always_inline]] inline V loadWall(const float* p);
template <class V>
[[gnu::always_inline]] inline V loadWall(const std::uint8_t* p) {
  if constexpr (sizeof(V) == sizeof(float)) {
    return static_cast<float>(*p);
  } else if constexpr (sizeof(V) == sizeof(WideLanes)) {
    // Sixteen bytes as two 64-bit words in the vector's low quarter (the rest zeros), each
    // spread to the low byte of a 32-bit lane by one shuffle (byte 16 is a zero), converted.
    using Words = std::uint64_t __attribute__((vector_size(sizeof(WideLanes))));
    using Bytes = std::uint8_t __attribute__((vector_size(sizeof(WideLanes))));
    using Ints = std::int32_t __attribute__((vector_size(sizeof(WideLanes))));
    std::uint64_t lo, hi;
    std::memcpy(&lo, p, sizeof lo);
    std::memcpy(&hi, p + sizeof lo, sizeof hi);
    const Words words = {lo, hi, 0, 0, 0, 0, 0, 0};
    Bytes b;
    std::memcpy(&b, &words, sizeof b);
    const Bytes spread = __builtin_shufflevector(
        b, b, 0, 16, 16, 16, 1, 16, 16, 16, 2, 16, 16, 16, 3, 16, 16, 16, 4, 16, 16, 16, 5, 16, 16,
        16, 6, 16, 16, 16, 7, 16, 16, 16, 8, 16, 16, 16, 9, 16, 16, 16, 10, 16, 16, 16, 11, 16, 16,
        16, 12, 16, 16, 16, 13, 16, 16, 16, 14, 16, 16, 16, 15, 16, 16, 16);
    Ints ints;
    std::memcpy(&ints, &spread, sizeof ints);
    return __builtin_convertvector(ints, V);
  } else {
    static_assert(sizeof(V) == sizeof(Lanes));
    // The eight bytes as one 64-bit word in a vector's low half, spread to the low byte of each
    // 32-bit lane by a shuffle with zeros, then converted: the same 0.0 / 1.0 per lane. (GCC
    // compiled __builtin_convertvector of the eight bytes lane by lane, eight scalar conversions
    // with shifts: a third of the column sweeps' instructions. The word, not an 8-byte copy into
    // a 16-byte vector, which was stored and reloaded wider: a stalled store forwarding.)
    using Word = std::uint64_t __attribute__((vector_size(16)));
    using Bytes = std::uint8_t __attribute__((vector_size(16)));
    using LaneBytes = std::uint8_t __attribute__((vector_size(4 * kConeLaneRows)));
    using LaneInts = std::int32_t __attribute__((vector_size(4 * kConeLaneRows)));
    static_assert(sizeof(WallBytes) == sizeof(std::uint64_t));
    std::uint64_t flags;
    std::memcpy(&flags, p, sizeof flags);
    const Word word = {flags, 0};
    Bytes b;
    std::memcpy(&b, &word, sizeof b);
    const LaneBytes spread =
        __builtin_shufflevector(b, Bytes{}, 0, 16, 16, 16, 1, 16, 16, 16, 2, 16, 16, 16, 3, 16, 16,
                                16, 4, 16, 16, 16, 5, 16, 16, 16, 6, 16, 16, 16, 7, 16, 16, 16);
    LaneInts ints;
    std::memcpy(&ints, &spread, sizeof ints);
    return __builtin_convertvector(ints, V);
  }
}
template <class V>
[[gnu::always_inline]] inline void store(float* p, const V& v) {
  std::memcpy(p, &v, sizeof v);
}

// A cell's shadow (ConeSweepInput::shadow) as one 32-bit integer per lane, ray code << 8 | far
// ground code: from the row sweep's transposed block (its low 16 bits; bit 16 the wall flag: the
// integers' bits in the block's floats, moved, never computed with as floats, so the row sweep's
// scratch holds no block more than without shadows) or from the two bytes per cell in memory
// (the column sweeps).
using LaneInts = std::int32_t __attribute__((vector_size(4 * kConeLaneRows)));
using WideLaneInts = std::int32_t __attribute__((vector_size(sizeof(WideLanes))));
template <class V>
using IntsOf =
    std::conditional_t<sizeof(V) == sizeof(float), std::int32_t,
                       std::conditional_t<sizeof(V) == sizeof(Lanes), LaneInts, WideLaneInts>>;
template <class V>
[[gnu::always_inline]] inline IntsOf<V> blockBits(const float* p) {
  IntsOf<V> x;
  std::memcpy(&x, p, sizeof x);
  return x;
}
template <class V>
[[gnu::always_inline]] inline IntsOf<V> loadShadow(const float* p) {
  return blockBits<V>(p) & 0xffff;
}
template <class V>
[[gnu::always_inline]] inline IntsOf<V> loadShadow(const std::uint16_t* p) {
  if constexpr (sizeof(V) == sizeof(float)) {
    return *p;
  } else if constexpr (sizeof(V) == sizeof(WideLanes)) {
    // Sixteen codes, as the eight below (byte 32 is the zero operand's).
    using Bytes = std::uint8_t __attribute__((vector_size(sizeof(Lanes))));
    using WideBytes = std::uint8_t __attribute__((vector_size(sizeof(WideLanes))));
    Bytes b;
    std::memcpy(&b, p, sizeof b);
    const WideBytes spread = __builtin_shufflevector(
        b, Bytes{}, 0, 1, 32, 32, 2, 3, 32, 32, 4, 5, 32, 32, 6, 7, 32, 32, 8, 9, 32, 32, 10, 11,
        32, 32, 12, 13, 32, 32, 14, 15, 32, 32, 16, 17, 32, 32, 18, 19, 32, 32, 20, 21, 32, 32, 22,
        23, 32, 32, 24, 25, 32, 32, 26, 27, 32, 32, 28, 29, 32, 32, 30, 31, 32, 32);
    WideLaneInts ints;
    std::memcpy(&ints, &spread, sizeof ints);
    return ints;
  } else {
    // The eight 16-bit codes spread to the low half of each 32-bit lane by a shuffle with zeros
    // (as loadWall's bytes).
    using Bytes = std::uint8_t __attribute__((vector_size(16)));
    using LaneBytes = std::uint8_t __attribute__((vector_size(4 * kConeLaneRows)));
    Bytes b;
    std::memcpy(&b, p, sizeof b);
    const LaneBytes spread =
        __builtin_shufflevector(b, Bytes{}, 0, 1, 16, 16, 2, 3, 16, 16, 4, 5, 16, 16, 6, 7, 16, 16,
                                8, 9, 16, 16, 10, 11, 16, 16, 12, 13, 16, 16, 14, 15, 16, 16);
    LaneInts ints;
    std::memcpy(&ints, &spread, sizeof ints);
    return ints;
  }
}
template <class V>
[[gnu::always_inline]] inline V toFloats(const IntsOf<V>& x) {
  if constexpr (sizeof(V) == sizeof(float)) {
    return static_cast<float>(x);
  } else {
    return __builtin_convertvector(x, V);
  }
}
template <class V>
[[gnu::always_inline]] inline V loadWall(const float* p) {
  return toFloats<V>(blockBits<V>(p) >> 16);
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
// std::min of two sizes or floats (no std:: template here: cone_sweeps_wide.cpp is compiled for
// AVX-512, and a copy of an outlined std::min could be the one the linker keeps for every file).
template <class T>
[[gnu::always_inline]] inline T lesserOf(T a, T b) {
  return b < a ? b : a;
}

template <class V>
[[gnu::always_inline]] inline V minOf(V a, V b) {
  return b < a ? b : a;
}

// std::max(a, b) lane by lane: b if a < b, else a.
template <class V>
[[gnu::always_inline]] inline V maxOf(V a, V b) {
  return a < b ? b : a;
}

// Whether any of floats [lo, hi) of `reach` (a row's seeds or reach, float max where none) is
// other than float max, compared as bits.
[[gnu::always_inline]] inline bool anyReached(const float* reach, std::size_t lo, std::size_t hi) {
  std::uint32_t x = 0;
  for (std::size_t c = lo; c < hi; ++c) {
    std::uint32_t b;
    std::memcpy(&b, reach + c, sizeof b);
    x |= b ^ kMaxBits;
  }
  return x != 0;
}

// The sweeps' constants as vectors, built once per call: read through `in` inside the loops they
// were loaded again for every cell (a store through a float pointer may alias the input's floats).
template <class V>
struct SweepConstants {
  V max, inf, zero, one, minus_one, minus_one_half, minus_two, rise, accept, gap_rise, gap_cells,
      trend_noise, half, shadow_base, shadow_step, shadow_over;
  [[gnu::always_inline]] explicit SweepConstants(const ConeSweepInput& in)
      : max(splat<V>(kMax)),
        inf(splat<V>(__builtin_inff())),
        zero(splat<V>(0.f)),
        one(splat<V>(1.f)),
        minus_one(splat<V>(-1.f)),
        minus_one_half(splat<V>(-1.5f)),
        minus_two(splat<V>(-2.f)),
        rise(splat<V>(in.rise)),
        accept(splat<V>(in.accept)),
        gap_rise(splat<V>(in.gap_rise)),
        gap_cells(splat<V>(in.gap_cells)),
        trend_noise(splat<V>(in.trend_noise)),
        half(splat<V>(0.5f)),
        shadow_base(splat<V>(in.shadow_base)),
        shadow_step(splat<V>(in.shadow_step)),
        shadow_over(splat<V>(in.shadow_over)) {}
};

// A cell's reach r, trend t (rise per cell of the ground last seen before the gap) and gap k
// (unseen cells since it).
template <class V>
struct ReachState {
  V r, t, k;
};

template <class V>
[[gnu::always_inline]] inline ReachState<V> loadReach(const float* reach, const float* trend,
                                                      const float* gap, std::ptrdiff_t at) {
  return {load<V>(reach + at), load<V>(trend + at), load<V>(gap + at)};
}

template <class V>
[[gnu::always_inline]] inline void storeReach(float* reach, float* trend, float* gap,
                                              std::ptrdiff_t at, const ReachState<V>& s) {
  store(reach + at, s.r);
  store(trend + at, s.t);
  store(gap + at, s.k);
}

// The rise through a gap of k unseen cells after ground of trend t (reachFrom): min(k · rise,
// gap_rise) without a trend, k · rise past gap_cells (the min with +inf is k · rise: minOf keeps
// its first operand unless the second is lower), else min(k · rise, k · t + gap_rise): the same
// floats with one min instead of two. A marked gap (t < −1.5) follows its trend −2 − t, also past
// gap_cells.
template <class V>
[[gnu::always_inline]] inline V gapRiseOf(V k, V t, const SweepConstants<V>& q) {
  const auto marked = t < q.minus_one_half;
  const V trend = marked ? q.minus_two - t : t;
  const auto long_gap = (k > q.gap_cells) & (marked == 0);
  return minOf(k * q.rise, ((t < q.zero) & (marked == 0))
                               ? q.gap_rise
                               : (long_gap ? q.inf : k * trend + q.gap_rise));
}

// The reach from a neighbour (state p) into a cell (state c, low point l). The neighbour's anchor
// is the ground before its gap: its reach less the rise through its gap. Into a cell without
// points (l = float max) the gap grows and the reach follows the anchor's trend, at most gap_rise
// above that line and never steeper than the slope limit (a gap longer than gap_cells: the slope
// limit); into a cell whose low point is at most `accept` above the neighbour's reach, the low
// point or a rise at the slope limit, the trend measured from the anchor (less trend_noise,
// within 0 ... rise); under a higher surface level. Nothing from an unreached neighbour. A cell
// already as low keeps its state; if it is ground (gap 0, reached), its trend is the steeper of
// its sides'. A ground cell whose wall flag w is 1 (ConeSweepInput::wall: an object's side,
// points spread evenly, not two layers) has trend -1 instead, and keeps it: no trend, a gap after
// it rises at most gap_rise, also past gap_cells. (A dock top's scan lines are one long gap entered
// over its wall, and the long-gap rule lifted the reach onto the top; a slope's long gaps start
// on compact cells, and a bush's or a crown's cells are two layers. Measured: platform F1
// +0.0021..+0.0063, offroad recall -0.0004 / -0.0012 on OS-128 / OS1-64; the test on the variance
// alone, without the two-layer exception, took offroad OS-128 recall to 0.9696.)
// An unseen cell in a shadow `s` (its codes, ConeSweepInput::shadow) whose ray stands more than
// shadow_over above the neighbour's anchor and whose far ground is at most gap_rise above it
// marks the gap: trend t becomes −2 − t (below −1.5; a wall's −1 and a trend ≥ 0 are not), and a
// marked gap follows its trend −2 − t but never takes the long-gap rise, until the path stands on
// ground again (its trend then measured anew). Unmarked, every value is main's float for float.
// (A dock top's far edge casts such a shadow, and the path onto the top ran through it and then
// under the top's grazing scan lines at the long-gap rise: platform F1 +0.006 … +0.015, see
// ray_shadows.hpp.) Every lane does the scalar rule's float operations in the same order.
template <class V>
[[gnu::always_inline]] inline ReachState<V> reachFrom(const ReachState<V>& p, V l, V w,
                                                      const IntsOf<V>& s, const ReachState<V>& c,
                                                      const SweepConstants<V>& q) {
  auto gap_rise_of = [&](V k, V t) __attribute__((always_inline)) { return gapRiseOf(k, t, q); };
  auto trend_of = [&](V r, V a, V k) __attribute__((always_inline)) {
    return minOf(maxOf((r - a) / (k + q.one) - q.trend_noise, q.zero), q.rise);
  };
  const V anchor = p.r - gap_rise_of(p.k, p.t);
  const V k_unseen = p.k + q.one;
  const auto unseen = l == q.max;
  const V over = toFloats<V>(s >> 8) * q.shadow_step + q.shadow_base;
  const V far_ground = toFloats<V>(s & 255) * q.shadow_step + q.shadow_base;
  const auto shadow =
      unseen & (far_ground <= anchor + q.gap_rise) & (over - anchor > q.shadow_over);
  const V t_unseen = (shadow & (p.t >= q.zero)) ? q.minus_two - p.t : p.t;
  const V r_unseen = anchor + gap_rise_of(k_unseen, t_unseen);
  const V r_ground = minOf(l, p.r + q.rise);
  const auto ground = l <= p.r + q.accept;
  const V cr = unseen ? r_unseen : (ground ? r_ground : p.r);
  const auto wall = (unseen == 0) & (w > q.half);
  const V ct =
      unseen ? t_unseen : (ground ? (wall ? q.minus_one : trend_of(r_ground, anchor, p.k)) : p.t);
  const V ck = unseen ? k_unseen : (ground ? q.zero : p.k);
  const auto valid = p.r != q.max;
  const auto better = valid & (cr < c.r);
  const auto stand = valid & (better == 0) & (c.k == q.zero) & (c.r != q.max);
  return {better ? cr : c.r,
          better ? ct : ((stand & (wall == 0)) ? maxOf(c.t, trend_of(c.r, anchor, p.k)) : c.t),
          better ? ck : c.k};
}

// reachFrom into cells of a quiet chunk (coneRowSweeps' `active` bits clear): no low point (l is
// float max on every lane), no shadow (every code kNoShadow, whose ray no anchor passes, see
// RayShadows::kNoShadow) and no seed (neither confident old terrain nor the cell under the
// vehicle), so the cell is unseen, its gap not marked, and it cannot stand (a gap of 0 with a
// reach below float max is ground or a seed). The same floats as reachFrom on such cells, without
// the low point's, the wall's, the shadow's and the trends' operations (both divisions).
template <class V>
[[gnu::always_inline]] inline ReachState<V> reachQuiet(const ReachState<V>& p,
                                                       const ReachState<V>& c,
                                                       const SweepConstants<V>& q) {
  const V anchor = p.r - gapRiseOf(p.k, p.t, q);
  const V k_unseen = p.k + q.one;
  const V r_unseen = anchor + gapRiseOf(k_unseen, p.t, q);
  const auto better = (p.r != q.max) & (r_unseen < c.r);
  return {better ? r_unseen : c.r, better ? p.t : c.t, better ? k_unseen : c.k};
}

// The reach from neighbour `from` into cell `at`, in memory.
template <class V, class W, class S>
[[gnu::always_inline]] inline void walkTo(float* reach, float* trend, float* gap, const float* low,
                                          const W* wall, const S* shadow, std::ptrdiff_t at,
                                          std::ptrdiff_t from, const SweepConstants<V>& q) {
  storeReach(
      reach, trend, gap, at,
      reachFrom(loadReach<V>(reach, trend, gap, from), load<V>(low + at), loadWall<V>(wall + at),
                loadShadow<V>(shadow + at), loadReach<V>(reach, trend, gap, at), q));
}

// Cell `at` of the cone and the reach after a neighbour (`from`) with the low point of `at`.
template <class V, class W, class S>
[[gnu::always_inline]] inline void sweepCell(float* cone, float* reach, float* trend, float* gap,
                                             const float* low, const W* wall, const S* shadow,
                                             std::ptrdiff_t at, std::ptrdiff_t from,
                                             const SweepConstants<V>& q) {
  store(cone + at, minOf(load<V>(cone + at), load<V>(cone + from) + q.rise));
  walkTo<V>(reach, trend, gap, low, wall, shadow, at, from, q);
}

// sweepCell into a quiet chunk's cells (reachQuiet).
template <class V>
[[gnu::always_inline]] inline void quietCell(float* cone, float* reach, float* trend, float* gap,
                                             std::ptrdiff_t at, std::ptrdiff_t from,
                                             const SweepConstants<V>& q) {
  store(cone + at, minOf(load<V>(cone + at), load<V>(cone + from) + q.rise));
  storeReach(
      reach, trend, gap, at,
      reachQuiet(loadReach<V>(reach, trend, gap, from), loadReach<V>(reach, trend, gap, at), q));
}

// The column sweeps with W's lanes along a row (eight or sixteen), then eight, then one at a time.
template <class W>
[[gnu::always_inline]] inline void columnSweeps(const ConeSweepInput& in, std::size_t c_lo,
                                                std::size_t c_hi, float* cone, float* reach,
                                                float* trend, float* gap, float* pure,
                                                const std::uint64_t* active,
                                                const std::int32_t* first_seen, std::size_t parts) {
  constexpr std::size_t kWide = sizeof(W) / sizeof(float);
  constexpr std::size_t kLanes = sizeof(Lanes) / sizeof(float);
  const std::ptrdiff_t n = in.n;
  const float* const low = in.low;
  const std::uint8_t* const wall = in.wall;
  const std::uint16_t* const shadow = in.shadow;
  const SweepConstants<W> qw(in);
  const SweepConstants<Lanes> q(in);
  const SweepConstants<float> q1(in);
  const std::size_t words = coneActiveWords(static_cast<int>(n));
  // Whether the chunks of columns [c, c + lanes) of row r are clear in `active` (c a multiple of
  // the chunk's cells: c_lo is, and W's and eight lanes are whole chunks).
  auto quietAt = [&](std::ptrdiff_t r, std::size_t c, std::size_t lanes)
      __attribute__((always_inline)) {
    const std::size_t j = c / kConeChunkCells;
    const std::uint64_t* w = active + static_cast<std::size_t>(r) * words;
    if (lanes == kConeChunkCells) return ((w[j / 64] >> (j % 64)) & 1) == 0;
    // Sixteen lanes: chunks j and j + 1 (in two words where j is a word's last bit).
    return (((w[j / 64] >> (j % 64)) | (w[(j + 1) / 64] >> ((j + 1) % 64))) & 1) == 0;
  };
  // The rows each chunk of columns is swept from (coneColumnSweeps: the cone is read only within
  // two cells of a low point). Chunk j's top is two rows above the first row with a low point
  // within two columns of its cells (the lowest of the row sweeps' parts' `first_seen`, N where a
  // part's rows hold none), or N where no row has one: the forward sweep leaves such a chunk out,
  // the backward sweep the rows above its top (what they would write is read by no later row of
  // the sweep, and by nothing after it). The forward sweep takes every row of the other chunks:
  // the backward sweep's rows from the top down read the forward sweep's rows below them, and
  // those the rows above. Counted on the KITTI scans of bench_segmentation: 17.9 of the 22 strips
  // of 16 columns have a top, on average 168 rows down (docs/benchmarks.md, twentieth session).
  // Without `first_seen`, or with more chunks than the stack holds (N > 8192), every chunk's top
  // is row 0.
  const std::size_t chunks = coneChunks(static_cast<int>(n));
  const bool bounded = first_seen != nullptr && words <= kConeMaxActiveWords;
  const std::size_t j_lo = c_lo / kConeChunkCells;
  const std::size_t j_hi = (c_hi + kConeChunkCells - 1) / kConeChunkCells;
  std::ptrdiff_t tops[kConeMaxActiveWords * 64];
  std::ptrdiff_t first_top = bounded ? n : 0;
  if (bounded) {
    for (std::size_t j = j_lo; j < j_hi; ++j) {
      std::ptrdiff_t first = n;
      for (std::size_t part = 0; part < parts; ++part) {
        first = lesserOf(first, static_cast<std::ptrdiff_t>(first_seen[part * chunks + j]));
      }
      tops[j] = first >= n ? n : (first < 2 ? 0 : first - 2);
      first_top = lesserOf(first_top, tops[j]);
    }
  }
  // The top of columns [c, c + lanes) (c a multiple of the chunk's cells, or a scalar column).
  auto topAt = [&](std::size_t c, std::size_t lanes) __attribute__((always_inline)) {
    if (!bounded) return std::ptrdiff_t{0};
    const std::size_t j = c / kConeChunkCells;
    return lanes > kConeChunkCells ? lesserOf(tops[j], tops[j + 1]) : tops[j];
  };
  // (Every helper lambda here is always_inline: one left outlined is compiled for the default
  // instruction set, not the AVX2 or AVX-512 function, and its vectors go through memory.)
  // Each row r of columns [c_lo, c_hi) whose top is r or above: W's lanes at a time, then eight,
  // then one at a time.
  auto alongRow = [&](std::ptrdiff_t r, auto&& wide, auto&& vectors, auto&& scalar)
      __attribute__((always_inline)) {
    std::size_t c = c_lo;
    if constexpr (kWide != kLanes) {
      for (; c + kWide <= c_hi; c += kWide) {
        if (topAt(c, kWide) <= r) wide(static_cast<std::ptrdiff_t>(c));
      }
    }
    for (; c + kLanes <= c_hi; c += kLanes) {
      if (topAt(c, kLanes) <= r) vectors(static_cast<std::ptrdiff_t>(c));
    }
    for (; c < c_hi; ++c) {
      if (topAt(c, 1) <= r) scalar(static_cast<std::ptrdiff_t>(c));
    }
  };
  if (first_top >= n) return;
  // The forward sweep takes every row of a chunk with a top (`n - 1`: at or below every top).
  const std::ptrdiff_t every = n - 1;
  // Forward, the rows while the row above holds no reached cell in [c_lo, c_hi): from an unreached
  // neighbour reachFrom keeps the cell's state, so the cone alone (on KITTI the rows above the
  // first with a seed: the row sweeps reach every cell of a row with one, none of a row without).
  std::ptrdiff_t r = 1;
  for (; r < n && !anyReached(reach + (r - 1) * n, c_lo, c_hi); ++r) {
    const std::ptrdiff_t row = r * n;
    auto coneCell = [&]<class V>(std::ptrdiff_t c, const SweepConstants<V>& k)
        __attribute__((always_inline)) {
      const std::ptrdiff_t at = row + c;
      store(cone + at, minOf(load<V>(cone + at), load<V>(cone + at - n) + k.rise));
    };
    alongRow(
        every,
        [&](std::ptrdiff_t c)
            __attribute__((always_inline)) { coneCell.template operator()<W>(c, qw); },
        [&](std::ptrdiff_t c)
            __attribute__((always_inline)) { coneCell.template operator()<Lanes>(c, q); },
        [&](std::ptrdiff_t c)
            __attribute__((always_inline)) { coneCell.template operator()<float>(c, q1); });
  }
  for (; r < n; ++r) {
    const std::ptrdiff_t row = r * n;
    auto cell = [&]<class V>(std::ptrdiff_t c, bool quiet, const SweepConstants<V>& k)
        __attribute__((always_inline)) {
      if (quiet) {
        quietCell<V>(cone, reach, trend, gap, row + c, row - n + c, k);
      } else {
        sweepCell<V>(cone, reach, trend, gap, low, wall, shadow, row + c, row - n + c, k);
      }
    };
    alongRow(
        every,
        [&](std::ptrdiff_t c) __attribute__((always_inline)) {
          cell.template operator()<W>(c, quietAt(r, static_cast<std::size_t>(c), kWide), qw);
        },
        [&](std::ptrdiff_t c) __attribute__((always_inline)) {
          cell.template operator()<Lanes>(c, quietAt(r, static_cast<std::size_t>(c), kLanes), q);
        },
        [&](std::ptrdiff_t c)
            __attribute__((always_inline)) { cell.template operator()<float>(c, false, q1); });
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
      every,
      [&](std::ptrdiff_t c) __attribute__((always_inline)) { lastRow.template operator()<W>(c); },
      [&](std::ptrdiff_t c)
          __attribute__((always_inline)) { lastRow.template operator()<Lanes>(c); },
      [&](std::ptrdiff_t c)
          __attribute__((always_inline)) { lastRow.template operator()<float>(c); });
  for (std::ptrdiff_t r = n - 2; r >= first_top; --r) {
    const std::ptrdiff_t row = r * n;
    auto cell = [&]<class V>(std::ptrdiff_t c, bool quiet, const SweepConstants<V>& k)
        __attribute__((always_inline)) {
      const std::ptrdiff_t at = row + c;
      const V own = minOf(load<V>(cone + at), load<V>(pure + c) + k.rise);
      const ReachState<V> s =
          quiet ? reachQuiet(loadReach<V>(reach, trend, gap, at + n),
                             loadReach<V>(reach, trend, gap, at), k)
                : reachFrom(loadReach<V>(reach, trend, gap, at + n), load<V>(low + at),
                            loadWall<V>(wall + at), loadShadow<V>(shadow + at),
                            loadReach<V>(reach, trend, gap, at), k);
      storeReach(reach, trend, gap, at, s);
      store(pure + c, own);
      store(cone + at, minOf(own, s.r));
    };
    alongRow(
        r,
        [&](std::ptrdiff_t c) __attribute__((always_inline)) {
          cell.template operator()<W>(c, quietAt(r, static_cast<std::size_t>(c), kWide), qw);
        },
        [&](std::ptrdiff_t c) __attribute__((always_inline)) {
          cell.template operator()<Lanes>(c, quietAt(r, static_cast<std::size_t>(c), kLanes), q);
        },
        [&](std::ptrdiff_t c)
            __attribute__((always_inline)) { cell.template operator()<float>(c, false, q1); });
  }
}

// The reach's seeds of `count` cells: old terrain where it is confident, else float max. Whether
// any seed it wrote is other than float max, compared as bits (anyReached of what it wrote, without
// reading the row again).
[[gnu::always_inline]] inline bool seedRun(const float* height, const float* confidence,
                                           float confident, int count, float* reach) {
  constexpr int kLanes = static_cast<int>(sizeof(Lanes) / sizeof(float));
  constexpr auto kBits = static_cast<std::int32_t>(kMaxBits);
  LaneInts lanes_any = {};
  std::int32_t any = 0;
  int c = 0;
  for (; c + kLanes <= count; c += kLanes) {
    const Lanes seed =
        load<Lanes>(confidence + c) > confident ? load<Lanes>(height + c) : splat<Lanes>(kMax);
    store(reach + c, seed);
    LaneInts bits;
    std::memcpy(&bits, &seed, sizeof bits);
    lanes_any |= bits ^ kBits;
  }
  for (; c < count; ++c) {
    const float seed = confidence[c] > confident ? height[c] : kMax;
    reach[c] = seed;
    std::int32_t bits;
    std::memcpy(&bits, &seed, sizeof bits);
    any |= bits ^ kBits;
  }
  for (int k = 0; k < kLanes; ++k) any |= lanes_any[k];
  return any != 0;
}

// Eight rows of eight floats (at src + k · src_stride) as eight columns (at dst + c · dst_stride):
// the 8 × 8 transpose in three rounds of shuffles (pairs of floats, pairs of pairs, halves).
static_assert(kConeLaneRows == 8, "transpose8 moves 8 × 8 tiles");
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

// Row's active words (coneRowSweeps' `active`): bit j set where cells [8j, 8j + 8) hold a low
// point, a shadow code other than kNoShadow or a seed (`seeds`: the row's reach seeds, float max
// where none), compared as bits (anything but float max's or kNoShadow's bits is active); and its
// seen words (`seen_words`, whence coneRowSweeps' first rows): bit j set where cells
// [8j − 2, 8j + 10) hold a low point (the chunk's own, its left neighbour's last two cells, its
// right neighbour's first two: every cell within two columns of the chunk's); none where
// seen_words is nullptr.
[[gnu::always_inline]] inline void markActive(const float* low, const std::uint16_t* shadow,
                                              const float* seeds, int n, std::uint64_t* words,
                                              std::uint64_t* seen_words) {
  constexpr std::uint64_t kMaxPair = std::uint64_t{kMaxBits} << 32 | kMaxBits;
  constexpr std::uint64_t kNoShadowQuad = 0x0001000100010001ull * kConeNoShadow;
  const std::size_t count = coneActiveWords(n);
  for (std::size_t w = 0; w < count; ++w) words[w] = 0;
  for (std::size_t w = 0; w < count && seen_words; ++w) seen_words[w] = 0;
  // The seen bits v of chunks j, j + 1, … into the row's words, across a word's end; chunk −1
  // (the first chunk's left neighbour) and bits past the row's last chunk are left out.
  const std::size_t chunks = coneChunks(n);
  auto seenBits = [&](std::ptrdiff_t j, std::uint64_t v) __attribute__((always_inline)) {
    if (seen_words == nullptr) return;
    if (j < 0) {
      v >>= 1;
      j = 0;
    }
    const std::size_t at = static_cast<std::size_t>(j);
    if (at >= chunks) return;
    seen_words[at / 64] |= v << (at % 64);
    if (at % 64 != 0 && at / 64 + 1 < count) seen_words[at / 64 + 1] |= v >> (64 - at % 64);
  };
  // The seen bits from chunk j − 1 on, given a bit per chunk j, j + 1, … for a low point in its
  // cells (`own`), in its first two (its left neighbour sees it) and in its last two (its right
  // neighbour sees it).
  auto seenFrom = [&](std::uint64_t own, std::uint64_t first_two, std::uint64_t last_two)
      __attribute__((always_inline)) {
    return first_two | (own << 1) | (last_two << 2);
  };
  std::size_t j = 0;
  int c = 0;
#if defined(__AVX512F__) && defined(__AVX512BW__) && defined(__AVX512VL__)
  // On AVX-512 (cone_sweeps_wide.cpp) eight chunks at a time: a bit per cell that is not float
  // max's or kNoShadow's, then a bit per chunk whose eight cells' byte of them is not zero: the
  // same bits as the scalar loop's 64-bit compares below, which took 6 % of the row sweeps' time
  // (docs/benchmarks.md, eighteenth session). Eight chunks start at a multiple of 8 bits of a
  // word: they never straddle two.
  {
    const __m512i max_bits = _mm512_set1_epi32(static_cast<int>(kMaxBits));
    const __m256i no_shadow = _mm256_set1_epi16(static_cast<short>(kConeNoShadow));
    for (; c + 64 <= n; c += 64, j += 8) {
      std::uint64_t cells = 0, points = 0;
      for (int h = 0; h < 4; ++h) {
        const int at = c + 16 * h;
        const __m512i l = _mm512_xor_si512(_mm512_loadu_si512(low + at), max_bits);
        const __mmask16 point = _mm512_test_epi32_mask(l, l);
        const __m512i x =
            _mm512_or_si512(l, _mm512_xor_si512(_mm512_loadu_si512(seeds + at), max_bits));
        const __mmask16 seen = _mm512_test_epi32_mask(x, x);
        const __mmask16 shaded = _mm256_cmpneq_epi16_mask(
            _mm256_loadu_si256(reinterpret_cast<const __m256i*>(shadow + at)), no_shadow);
        cells |= static_cast<std::uint64_t>(static_cast<unsigned>(seen | shaded)) << (16 * h);
        points |= static_cast<std::uint64_t>(static_cast<unsigned>(point)) << (16 * h);
      }
      const __mmask16 chunks = _mm_test_epi8_mask(_mm_cvtsi64_si128(static_cast<long long>(cells)),
                                                  _mm_cvtsi64_si128(-1));
      const __m128i bits = _mm_cvtsi64_si128(static_cast<long long>(points));
      const unsigned own = _mm_test_epi8_mask(bits, _mm_cvtsi64_si128(-1)) & 0xffu;
      const unsigned first_two = _mm_test_epi8_mask(bits, _mm_set1_epi8(0x03)) & 0xffu;
      const unsigned last_two =
          _mm_test_epi8_mask(bits, _mm_set1_epi8(static_cast<char>(0xc0))) & 0xffu;
      words[j / 64] |= static_cast<std::uint64_t>(chunks & 0xffu) << (j % 64);
      seenBits(static_cast<std::ptrdiff_t>(j) - 1, seenFrom(own, first_two, last_two));
    }
    // Then two chunks at a time (j even: the pair's bits in one word).
    for (; c + 16 <= n; c += 16, j += 2) {
      const __m512i l = _mm512_xor_si512(_mm512_loadu_si512(low + c), max_bits);
      const __m512i x =
          _mm512_or_si512(l, _mm512_xor_si512(_mm512_loadu_si512(seeds + c), max_bits));
      const unsigned points = static_cast<unsigned>(_mm512_test_epi32_mask(l, l));
      const unsigned cells =
          static_cast<unsigned>(_mm512_test_epi32_mask(x, x)) |
          static_cast<unsigned>(_mm256_cmpneq_epi16_mask(
              _mm256_loadu_si256(reinterpret_cast<const __m256i*>(shadow + c)), no_shadow));
      const std::uint64_t pair = ((cells & 0xffu) != 0) | (std::uint64_t{(cells >> 8) != 0} << 1);
      const std::uint64_t own = ((points & 0xffu) != 0) | (std::uint64_t{(points >> 8) != 0} << 1);
      const std::uint64_t first_two =
          ((points & 0x03u) != 0) | (std::uint64_t{(points & 0x0300u) != 0} << 1);
      const std::uint64_t last_two =
          ((points & 0xc0u) != 0) | (std::uint64_t{(points & 0xc000u) != 0} << 1);
      words[j / 64] |= pair << (j % 64);
      seenBits(static_cast<std::ptrdiff_t>(j) - 1, seenFrom(own, first_two, last_two));
    }
  }
#endif
  for (; c + static_cast<int>(kConeChunkCells) <= n; c += kConeChunkCells, ++j) {
    std::uint64_t x = 0, points = 0, first_two = 0, last_two = 0;
    for (int k = 0; k < 8; k += 2) {
      std::uint64_t a, b;
      std::memcpy(&a, low + c + k, sizeof a);
      std::memcpy(&b, seeds + c + k, sizeof b);
      points |= a ^ kMaxPair;
      if (k == 0) first_two = a ^ kMaxPair;
      if (k == 6) last_two = a ^ kMaxPair;
      x |= (a ^ kMaxPair) | (b ^ kMaxPair);
    }
    for (int k = 0; k < 8; k += 4) {
      std::uint64_t codes;
      std::memcpy(&codes, shadow + c + k, sizeof codes);
      x |= codes ^ kNoShadowQuad;
    }
    words[j / 64] |= std::uint64_t{x != 0} << (j % 64);
    seenBits(static_cast<std::ptrdiff_t>(j) - 1,
             seenFrom(points != 0, first_two != 0, last_two != 0));
  }
  if (c < n) {
    // The last chunk, short: no right neighbour to see its last cells.
    bool any = false, point = false, first_two = false;
    for (int k = 0; c < n; ++c, ++k) {
      std::uint32_t a, b;
      std::memcpy(&a, low + c, sizeof a);
      std::memcpy(&b, seeds + c, sizeof b);
      point |= a != kMaxBits;
      if (k < 2) first_two |= a != kMaxBits;
      any |= a != kMaxBits || b != kMaxBits || shadow[c] != kConeNoShadow;
    }
    words[j / 64] |= std::uint64_t{any} << (j % 64);
    seenBits(static_cast<std::ptrdiff_t>(j) - 1, seenFrom(point, first_two, false));
  }
  // The last chunk's right neighbour, past the row.
  if (seen_words && chunks % 64 != 0)
    seen_words[count - 1] &= (std::uint64_t{1} << (chunks % 64)) - 1;
}

// The row sweeps (coneRowSweeps) with W's lanes per step along the block (eight, or sixteen:
// two groups of eight rows side by side), the transposes and seeds on eight.
// How many rows ahead the row sweeps ask for the seeds' lines (rowSweeps).
constexpr std::size_t kSeedAhead = 2;

template <class W>
[[gnu::always_inline]] inline void rowSweeps(const ConeSweepInput& in, std::size_t r_lo,
                                             std::size_t r_hi, float* cone, float* reach,
                                             float* trend, float* gap, float* scratch,
                                             std::uint64_t* active, std::int32_t* first_seen,
                                             std::size_t block_groups) {
  constexpr std::ptrdiff_t kLaneRows = static_cast<std::ptrdiff_t>(kConeLaneRows);
  const int n = in.n;
  const int split = n - in.col0;
  const std::size_t under_row = static_cast<std::size_t>(n / 2 - 1);
  const std::size_t under_col = static_cast<std::size_t>(n / 2 - 1);
  const std::size_t words = coneActiveWords(n);
  const bool quiet_ok = words <= kConeMaxActiveWords;
  // Each row's seen bits (markActive, on the stack: with more words than it holds, as for the
  // quiet chunks, every chunk's first row is r_lo: the column sweeps take every cell).
  std::uint64_t seen_stack[kConeMaxActiveWords] = {};
  std::uint64_t* const seen = quiet_ok ? seen_stack : nullptr;
  std::uint64_t found[kConeMaxActiveWords] = {};
  for (std::size_t j = 0; j < coneChunks(n); ++j) {
    first_seen[j] = quiet_ok ? n : static_cast<std::int32_t>(r_lo);
  }
  using V = Lanes;
  const SweepConstants<V> q(in);
  const SweepConstants<W> qw(in);
  // The groups at `base` of a column: W's lanes (two groups of eight rows on sixteen) at a time,
  // then eight. step<V>(at, constants) for each.
  constexpr std::ptrdiff_t kWideGroups = static_cast<std::ptrdiff_t>(sizeof(W) / sizeof(Lanes));
  const std::size_t block_rows =
      kConeLaneRows * lesserOf(kConeMaxBlockGroups, block_groups > 0 ? block_groups : 1);
  for (std::size_t r0 = r_lo; r0 < r_hi; r0 += block_rows) {
    const std::size_t rows = lesserOf(block_rows, r_hi - r0);
    // Groups with a row; lanes without one in the last: any finite value, never written back.
    const std::ptrdiff_t groups =
        static_cast<std::ptrdiff_t>((rows + kConeLaneRows - 1) / kConeLaneRows);
    // The block: column c at [c · kRows, (c + 1) · kRows), group g of it (rows r0 + 8g …) at
    // c · kRows + 8g; kRows × N floats, at most the floats of this block's rows in an N-wide
    // array (rounded up to the lanes). Four of the five blocks live in the rows of the outputs
    // that the block writes last: the low points in trend's, the cone in gap's, the trend in
    // cone's, the gap in reach's, the reach in `scratch`. Each is written back into rows whose
    // block was read for the last time (trend, then cone, gap, reach), and the seeds go through
    // cone's and reach's rows before the trend and gap take them.
    const std::ptrdiff_t kRows = groups * kLaneRows;
    float* const t_low = trend + r0 * n;
    float* const t_cone = gap + r0 * n;
    float* const t_trend = cone + r0 * n;
    float* const t_gap = reach + r0 * n;
    float* const t_reach = scratch;
    float* const t_wall = scratch + block_rows * static_cast<std::size_t>(n);
    // Groups of eight rows that hold a seed (confident old terrain, the cell under the vehicle).
    // Along a row the reach starts only at a seed (into a cell from an unreached neighbour
    // reachFrom keeps the cell's state), so a group without one leaves the row sweeps unreached
    // on every lane: reach float max, trend and gap 0. Its steps sweep the cone alone, its
    // blocks of the reach, trend and gap are those constants (not transposed), and its wall and
    // shadow bits are not built (a step over unreached lanes of a reached pair reads them but
    // keeps those lanes' state whatever they hold: reachFrom's `valid`). Counted on the KITTI
    // scans of bench_segmentation: 61 % of the groups (docs/benchmarks.md, fifteenth session).
    bool group_reached[kConeMaxBlockGroups] = {};
    for (std::size_t k = 0; k < rows; ++k) {
      // The reach's seeds into the row's own cells (contiguous, on vector lanes); the block is
      // filled from the rows below, and the cone's block from it and the low points' block.
      float* reach_row = reach + (r0 + k) * n;
      // The ring buffer's columns are two contiguous runs: c → c + col0 up to the wrap, then
      // c → c − split.
      const std::size_t ro = static_cast<std::size_t>(in.row_offset[r0 + k]);
      // The grid's height and confidence are cold here (their last reader was the last scan's
      // spiral): the lines of the row kSeedAhead rows on are asked for while this one is read.
      if (r0 + k + kSeedAhead < r_hi) {
        const std::size_t ahead = static_cast<std::size_t>(in.row_offset[r0 + k + kSeedAhead]);
        for (int c = 0; c < n; c += 16) {
          __builtin_prefetch(in.height + ahead + c);
          __builtin_prefetch(in.confidence + ahead + c);
        }
      }
      // Either run may hold the row's seeds (seedRun: whether it wrote one).
      const bool seeded =
          seedRun(in.height + ro + in.col0, in.confidence + ro + in.col0, in.confident, split,
                  reach_row) |
          seedRun(in.height + ro, in.confidence + ro, in.confident, n - split, reach_row + split);
      markActive(in.low + (r0 + k) * n, in.shadow + (r0 + k) * n, reach_row, n,
                 active + (r0 + k) * words, seen);
      // The chunks' first rows with a seen bit (the rows go down in order).
      for (std::size_t w = 0; w < words && quiet_ok; ++w) {
        for (std::uint64_t fresh = seen[w] & ~found[w]; fresh != 0; fresh &= fresh - 1) {
          first_seen[w * 64 + static_cast<std::size_t>(__builtin_ctzll(fresh))] =
              static_cast<std::int32_t>(r0 + k);
        }
        found[w] |= seen[w];
      }
      group_reached[k / kConeLaneRows] |= seeded;
    }
    const bool under_here = under_row >= r0 && under_row < r0 + rows;
    if (under_here) {
      const std::size_t j = under_col / kConeChunkCells;
      active[under_row * words + j / 64] |= std::uint64_t{1} << (j % 64);
      group_reached[(under_row - r0) / kConeLaneRows] = true;
    }
    // Whether any of groups [g, g + count) holds a seed.
    auto reachedAt = [&](std::ptrdiff_t g, std::ptrdiff_t count) __attribute__((always_inline)) {
      bool any = false;
      for (std::ptrdiff_t h = g; h < g + count; ++h) any |= group_reached[h];
      return any;
    };
    // Each group's active words (the OR of its rows'): a step whose column's chunk is clear in
    // them is quiet (reachQuiet). With more words than the stack holds, every step is active.
    std::uint64_t group_active[kConeMaxBlockGroups][kConeMaxActiveWords] = {};
    for (std::size_t k = 0; k < rows && quiet_ok; ++k) {
      for (std::size_t w = 0; w < words; ++w) {
        group_active[k / kConeLaneRows][w] |= active[(r0 + k) * words + w];
      }
    }
    // Whether the chunk of column c is clear in groups [g, g + count).
    auto quietAt = [&](std::ptrdiff_t g, std::ptrdiff_t count, std::ptrdiff_t c)
        __attribute__((always_inline)) {
      if (!quiet_ok) return false;
      const std::size_t j = static_cast<std::size_t>(c) / kConeChunkCells;
      std::uint64_t bits = 0;
      for (std::ptrdiff_t h = g; h < g + count; ++h) bits |= group_active[h][j / 64];
      return ((bits >> (j % 64)) & 1) == 0;
    };
    // Rows r0 … of an N-wide array into a block and back: 8 × 8 tiles on vector lanes for each
    // group of eight rows, the rest one float at a time.
    // A quiet tile (eight rows of a full group by a chunk's eight columns, quiet for the steps
    // that take it: the group's pair on W's lanes, or the group alone) is read by no step's low
    // point or wall (reachQuiet, and its cone seed is float max): toBlock leaves it out of those
    // blocks (Tiles::kSkipQuiet) and writes float max into the reach's (Tiles::kMaxQuiet: no
    // seed there).
    const std::ptrdiff_t paired = kWideGroups > 1 ? groups / kWideGroups * kWideGroups : 0;
    auto quietTile = [&](std::ptrdiff_t g, std::ptrdiff_t c) __attribute__((always_inline)) {
      return g < paired ? quietAt(g - g % kWideGroups, kWideGroups, c) : quietAt(g, 1, c);
    };
    // Tiles::kMaxQuiet (the reach's seeds) writes float max into an unreached group's columns
    // without reading its rows (they hold no seed), Tiles::kSkipUnreached (the walls' and
    // shadows' bits) leaves that group out as well as the quiet tiles.
    enum class Tiles { kAll, kSkipQuiet, kMaxQuiet, kSkipUnreached };
    auto toBlock = [&](const float* rows_at, float* block, Tiles tiles)
        __attribute__((always_inline)) {
      for (std::size_t g = 0; g * kConeLaneRows < rows; ++g) {
        const std::size_t lanes = lesserOf(kConeLaneRows, rows - g * kConeLaneRows);
        const float* src = rows_at + g * kConeLaneRows * n;
        float* dst = block + g * kConeLaneRows;
        if (!group_reached[g] && tiles == Tiles::kSkipUnreached) continue;
        if (!group_reached[g] && tiles == Tiles::kMaxQuiet) {
          for (int c = 0; c < n; ++c) store(dst + c * kRows, q.max);
          continue;
        }
        int c = 0;
        if (lanes == kConeLaneRows) {
          for (; c + kLaneRows <= n; c += kLaneRows) {
            if (tiles != Tiles::kAll && quietTile(static_cast<std::ptrdiff_t>(g), c)) {
              if (tiles == Tiles::kMaxQuiet) {
                for (int k = 0; k < kLaneRows; ++k) store(dst + (c + k) * kRows, q.max);
              }
              continue;
            }
            transpose8(src + c, n, dst + c * kRows, kRows);
          }
        }
        for (; c < n; ++c) {
          for (std::size_t k = 0; k < lanes; ++k) dst[c * kRows + k] = src[k * n + c];
        }
      }
    };
    // `unreached`: what an unreached group's rows hold (the block's lanes are not read), or
    // nullptr (the cone: every group's block).
    auto fromBlock = [&](const float* block, float* rows_at, const float* unreached)
        __attribute__((always_inline)) {
      for (std::size_t g = 0; g * kConeLaneRows < rows; ++g) {
        const std::size_t lanes = lesserOf(kConeLaneRows, rows - g * kConeLaneRows);
        const float* src = block + g * kConeLaneRows;
        float* dst = rows_at + g * kConeLaneRows * n;
        if (unreached && !group_reached[g]) {
          const float value = *unreached;
          for (std::size_t k = 0; k < lanes * static_cast<std::size_t>(n); ++k) dst[k] = value;
          continue;
        }
        int c = 0;
        if (lanes == kConeLaneRows) {
          for (; c + kLaneRows <= n; c += kLaneRows) transpose8(src + c * kRows, kRows, dst + c, n);
        }
        for (; c < n; ++c) {
          for (std::size_t k = 0; k < lanes; ++k) dst[k * n + c] = src[c * kRows + k];
        }
      }
    };
    toBlock(in.low + r0 * n, t_low, Tiles::kSkipQuiet);
    toBlock(reach + r0 * n, t_reach, Tiles::kMaxQuiet);
    // The wall flags and the shadows' codes as one 32-bit integer per cell (wall << 16 | codes,
    // the bits in floats) into the cone's block's rows (not written before the cone's seeds), a
    // row at a time on vector lanes, then transposed like the rest (one float at a time into the
    // block was a scalar load, conversion and store per cell).
    {
      auto wallLanes = [&](const std::uint8_t* wall, const std::uint16_t* shadow, float* dst)
          __attribute__((always_inline)) {
        const LaneInts bits =
            (__builtin_convertvector(loadWall<V>(wall), LaneInts) << 16) | loadShadow<V>(shadow);
        std::memcpy(dst, &bits, sizeof bits);
      };
      float* const wall_rows = t_cone;
      for (std::size_t k = 0; k < rows; ++k) {
        const std::uint8_t* wall = in.wall + (r0 + k) * n;
        const std::uint16_t* shadow = in.shadow + (r0 + k) * n;
        float* dst = wall_rows + k * n;
        int c = 0;
        const bool full = (k / kConeLaneRows + 1) * kConeLaneRows <= rows;
        // An unreached group's rows are left out of the wall's block (toBlock).
        if (!group_reached[k / kConeLaneRows]) continue;
        for (; c + kLaneRows <= n; c += kLaneRows) {
          // Rows of a quiet tile are left out of the wall's block (toBlock).
          if (full && quietTile(static_cast<std::ptrdiff_t>(k / kConeLaneRows), c)) continue;
          wallLanes(wall + c, shadow + c, dst + c);
        }
        for (; c < n; ++c) {
          const std::int32_t bits = (std::int32_t{wall[c]} << 16) | std::int32_t{shadow[c]};
          std::memcpy(dst + c, &bits, sizeof bits);
        }
      }
      toBlock(wall_rows, t_wall, Tiles::kSkipUnreached);
    }
    for (std::size_t k = rows; k < static_cast<std::size_t>(kRows); ++k) {
      for (int c = 0; c < n; ++c) {
        t_reach[c * kRows + k] = t_low[c * kRows + k] = kMax;
        t_wall[c * kRows + k] = 0.f;  // no wall, shadow codes 0: the lane is never reached
      }
    }
    // The cone's seeds: the lower of the low point and the reach's seed, made in the block as
    // the forward sweep reaches each column (a pass of their own over the block before), and
    // before the cell under the vehicle takes the base height into the reach alone.
    // (Always_inline lambdas, as the steps below.) In a quiet tile both are float max and the
    // low points' block holds none (toBlock): the seed is the reach's float max.
    auto coneSeed = [&]<class U = V>(std::ptrdiff_t j, bool quiet) __attribute__((always_inline)) {
      return quiet ? load<U>(t_reach + j) : minOf(load<U>(t_low + j), load<U>(t_reach + j));
    };
    auto storeSeed = [&](std::ptrdiff_t g, std::ptrdiff_t c) __attribute__((always_inline)) {
      const std::ptrdiff_t j = c * kRows + g * kLaneRows;
      store(t_cone + j, coneSeed(j, quietTile(g, c)));
    };
    auto seedUnder = [&] {
      float& seed = t_reach[static_cast<std::ptrdiff_t>(under_col) * kRows +
                            static_cast<std::ptrdiff_t>(under_row - r0)];
      seed = lesserOf(seed, in.base_z);
    };
    for (std::ptrdiff_t g = 0; g < groups; ++g) storeSeed(g, 0);
    if (under_here && under_col == 0) seedUnder();
    // Along the block both ways, the groups side by side: each group's step depends on its last
    // one (a chain through a division), the groups' chains do not on each other. The reach's
    // trend and gap start at 0 on every lane (a seed is ground; the rest is unreached): the
    // forward sweep reads them as 0 and writes every column.
    for (std::ptrdiff_t g = 0; g < groups; ++g) {
      store(t_trend + g * kLaneRows, q.zero);
      store(t_gap + g * kLaneRows, q.zero);
    }
    // (The steps are always_inline lambdas, as in coneColumnSweeps: clang refuses eight-lane
    // vectors passed by value in the body of a function compiled without AVX, the default clone
    // and the sanitizer builds, and accepts them inside an inlined lambda.)
    // `stored`: the cone's seed is in the block already (the vehicle's column), else made here.
    // `reached`: a group of the step holds a seed; without, the cone alone (the reach's lanes
    // keep their state, fromBlock writes it).
    auto forwardStep = [&]<class U>(std::ptrdiff_t at, bool stored, bool quiet, bool reached,
                                    const SweepConstants<U>& k) __attribute__((always_inline)) {
      const std::ptrdiff_t from = at - kRows;
      const U seed = stored ? load<U>(t_cone + at) : coneSeed.template operator()<U>(at, quiet);
      store(t_cone + at, minOf(seed, load<U>(t_cone + from) + k.rise));
      if (!reached) return;
      if (quiet) {
        storeReach(t_reach, t_trend, t_gap, at,
                   reachQuiet(loadReach<U>(t_reach, t_trend, t_gap, from),
                              ReachState<U>{load<U>(t_reach + at), k.zero, k.zero}, k));
        return;
      }
      storeReach(t_reach, t_trend, t_gap, at,
                 reachFrom(loadReach<U>(t_reach, t_trend, t_gap, from), load<U>(t_low + at),
                           loadWall<U>(t_wall + at), loadShadow<U>(t_wall + at),
                           ReachState<U>{load<U>(t_reach + at), k.zero, k.zero}, k));
    };
    auto backwardStep = [&]<class U>(std::ptrdiff_t at, bool quiet, bool reached,
                                     const SweepConstants<U>& k) __attribute__((always_inline)) {
      if (!reached) {
        store(t_cone + at, minOf(load<U>(t_cone + at), load<U>(t_cone + at + kRows) + k.rise));
        return;
      }
      if (quiet) {
        quietCell<U>(t_cone, t_reach, t_trend, t_gap, at, at + kRows, k);
        return;
      }
      sweepCell<U>(t_cone, t_reach, t_trend, t_gap, t_low, t_wall, t_wall, at, at + kRows, k);
    };
    // Column c's groups: W's lanes at a time (two groups' rows on sixteen), then eight.
    auto eachGroup = [&](std::ptrdiff_t c, auto&& wide, auto&& eight)
        __attribute__((always_inline)) {
      std::ptrdiff_t g = 0;
      if constexpr (kWideGroups > 1) {
        for (; g + kWideGroups <= groups; g += kWideGroups) {
          wide(c * kRows + g * kLaneRows, quietAt(g, kWideGroups, c), reachedAt(g, kWideGroups));
        }
      }
      for (; g < groups; ++g) eight(c * kRows + g * kLaneRows, quietAt(g, 1, c), reachedAt(g, 1));
    };
    auto forward = [&](std::ptrdiff_t c, bool stored) __attribute__((always_inline)) {
      eachGroup(
          c,
          [&](std::ptrdiff_t at, bool quiet, bool reached) __attribute__((always_inline)) {
            forwardStep.template operator()<W>(at, stored, quiet, reached, qw);
          },
          [&](std::ptrdiff_t at, bool quiet, bool reached) __attribute__((always_inline)) {
            forwardStep.template operator()<V>(at, stored, quiet, reached, q);
          });
    };
    for (std::ptrdiff_t c = 1; c < n; ++c) {
      if (under_here && static_cast<std::size_t>(c) == under_col) {
        // The vehicle's column: the cone's seeds first, then the base height into the reach.
        for (std::ptrdiff_t g = 0; g < groups; ++g) storeSeed(g, c);
        seedUnder();
        forward(c, true);
        continue;
      }
      forward(c, false);
    }
    for (std::ptrdiff_t c = n - 2; c >= 0; --c) {
      eachGroup(
          c,
          [&](std::ptrdiff_t at, bool quiet, bool reached) __attribute__((always_inline)) {
            backwardStep.template operator()<W>(at, quiet, reached, qw);
          },
          [&](std::ptrdiff_t at, bool quiet, bool reached) __attribute__((always_inline)) {
            backwardStep.template operator()<V>(at, quiet, reached, q);
          });
    }
    const float zero = 0.f, unreached = kMax;
    fromBlock(t_trend, trend + r0 * n, &zero);
    fromBlock(t_cone, cone + r0 * n, nullptr);
    fromBlock(t_gap, gap + r0 * n, &zero);
    fromBlock(t_reach, reach + r0 * n, &unreached);
  }
}

}  // namespace

}  // namespace terragrid
