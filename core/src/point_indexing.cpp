#include "point_indexing.hpp"

#include <cmath>
#include <cstring>
#include <limits>

#include "wide_lanes.hpp"

namespace terragrid {

namespace {

constexpr float kFloatMax = std::numeric_limits<float>::max();

// One point, the reference for the lanes below (Appendix A.8: to the map frame in double
// precision, stored as float; A.1: inside when 0 <= u, v < N, index by truncation).
[[gnu::always_inline]] inline std::size_t indexOne(const PointIndexing& g, const LidarPoint& p,
                                                   std::size_t i, const PointRecords& out) {
  const double px = p.x, py = p.y, pz = p.z;
  const float x = static_cast<float>(g.rot[0] * px + g.rot[1] * py + g.rot[2] * pz + g.tr[0]);
  const float y = static_cast<float>(g.rot[3] * px + g.rot[4] * py + g.rot[5] * pz + g.tr[1]);
  const float z = static_cast<float>(g.rot[6] * px + g.rot[7] * py + g.rot[8] * pz + g.tr[2]);
  out.map[i] = Eigen::Vector3f(x, y, z);
  // Step 1: outside the square → not used, unclassified. A non-finite input makes x or y NaN
  // or infinite (or z, with an axis-aligned pose), which fails these tests too.
  const double u = (g.edge_x - x) * g.inv_res;
  const double v = (g.edge_y - y) * g.inv_res;
  const double n = g.cells;
  if (!(u >= 0.0 && v >= 0.0 && u < n && v < n && std::fabs(z) <= kFloatMax)) {
    out.cell[i] = -1;
    out.kind[i] = kOutside;
    return 0;
  }
  const int r = static_cast<int>(u);
  const int c = static_cast<int>(v);
  int pr = r + g.row0, pc = c + g.col0;
  if (pr >= g.cells) pr -= g.cells;
  if (pc >= g.cells) pc -= g.cells;
  const int o = pr * g.cells + pc;
  out.cell[i] = r * g.cells + c;
  const float dx = x - g.origin_x;
  const float dy = y - g.origin_y;
  const double sqdist = static_cast<double>(dx) * dx + static_cast<double>(dy) * dy;
  // Step 2: self-hits and high rings are ignored for the statistics.
  if ((g.rings && g.rings[i] > g.max_ring) || sqdist < g.min_dist_sq) {
    out.kind[i] = kIgnored;
    return 0;
  }
  // Step 3 pre-check against the previous state.
  const bool candidate = z < g.height[o] - g.precheck;
  out.kind[i] = candidate ? kCandidate : kStatistics;
  return candidate;
}

using Floats = float __attribute__((vector_size(16)));
using Ints = std::int32_t __attribute__((vector_size(16)));
using Doubles = double __attribute__((vector_size(32)));
using Longs = std::int64_t __attribute__((vector_size(32)));
using Bytes = std::uint8_t __attribute__((vector_size(4)));

[[gnu::always_inline]] inline Floats loadFloats(const void* p) {
  Floats v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
template <typename V>
[[gnu::always_inline]] inline void store(void* p, const V& v) {
  std::memcpy(p, &v, sizeof v);
}

// Points per piece of a call: the piece's physical offsets (for the pre-check) stay on the stack.
constexpr std::size_t kPiece = 1024;

// Points [lo, hi), at most kPiece of them; `offsets` holds their cells' physical offsets for the
// pre-check (indexed from lo).
[[gnu::always_inline]] inline std::size_t indexPiece(const PointIndexing& g, const LidarPoint* in,
                                                     std::size_t lo, std::size_t hi,
                                                     const PointRecords& out, std::int32_t* offsets,
                                                     IndexLanes lanes) {
  std::size_t below = 0;
  std::size_t i = lo;
  if (lanes == IndexLanes::kScalar) {
    for (; i < hi; ++i) below += indexOne(g, in[i], i, out);
    return below;
  }
  // Eight lanes first where the CPU has them; the four-lane loop takes what is left of eight.
  static_assert(sizeof(Eigen::Vector3f) == 3 * sizeof(float), "map points are x, y, z triples");
  if (lanes == IndexLanes::kWidest && wideIndexing()) {
    i = wideIndexLanes(g, in, lo, hi, out.map[0].data(), out.cell, out.kind, offsets);
  }
  const Ints n_lanes = {g.cells, g.cells, g.cells, g.cells};
  const Ints abs_mask = {0x7fffffff, 0x7fffffff, 0x7fffffff, 0x7fffffff};
  const double n = g.cells;
  for (; i + 4 <= hi; i += 4) {
    // Four points (x, y, z, intensity) transposed to x, y, z lanes.
    const Floats p0 = loadFloats(in + i), p1 = loadFloats(in + i + 1);
    const Floats p2 = loadFloats(in + i + 2), p3 = loadFloats(in + i + 3);
    const Floats t0 = __builtin_shufflevector(p0, p1, 0, 4, 1, 5);  // x0 x1 y0 y1
    const Floats t1 = __builtin_shufflevector(p2, p3, 0, 4, 1, 5);  // x2 x3 y2 y3
    const Floats t2 = __builtin_shufflevector(p0, p1, 2, 6, 3, 7);  // z0 z1 · ·
    const Floats t3 = __builtin_shufflevector(p2, p3, 2, 6, 3, 7);  // z2 z3 · ·
    const Doubles px =
        __builtin_convertvector(__builtin_shufflevector(t0, t1, 0, 1, 4, 5), Doubles);
    const Doubles py =
        __builtin_convertvector(__builtin_shufflevector(t0, t1, 2, 3, 6, 7), Doubles);
    const Doubles pz =
        __builtin_convertvector(__builtin_shufflevector(t2, t3, 0, 1, 4, 5), Doubles);
    const Floats x =
        __builtin_convertvector(g.rot[0] * px + g.rot[1] * py + g.rot[2] * pz + g.tr[0], Floats);
    const Floats y =
        __builtin_convertvector(g.rot[3] * px + g.rot[4] * py + g.rot[5] * pz + g.tr[1], Floats);
    const Floats z =
        __builtin_convertvector(g.rot[6] * px + g.rot[7] * py + g.rot[8] * pz + g.tr[2], Floats);
    // Back to (x, y, z) triples: 12 floats in three stores.
    const Floats xy01 = __builtin_shufflevector(x, y, 0, 4, 1, 5);      // x0 y0 x1 y1
    const Floats xy23 = __builtin_shufflevector(x, y, 2, 6, 3, 7);      // x2 y2 x3 y3
    const Floats z1xy2 = __builtin_shufflevector(z, xy23, 1, 4, 5, 6);  // z1 x2 y2 x3
    float* dst = out.map[i].data();
    store(dst, __builtin_shufflevector(xy01, z, 0, 1, 4, 2));          // x0 y0 z0 x1
    store(dst + 4, __builtin_shufflevector(xy01, z1xy2, 3, 4, 5, 6));  // y1 z1 x2 y2
    store(dst + 8, __builtin_shufflevector(xy23, z, 6, 2, 3, 7));      // z2 x3 y3 z3

    const Doubles u = (g.edge_x - __builtin_convertvector(x, Doubles)) * g.inv_res;
    const Doubles v = (g.edge_y - __builtin_convertvector(y, Doubles)) * g.inv_res;
    const Longs inside_uv = (u >= 0.0) & (v >= 0.0) & (u < n) & (v < n);
    const Ints finite_z =
        (reinterpret_cast<Ints>(z) & abs_mask) <=
        reinterpret_cast<Ints>(Floats{kFloatMax, kFloatMax, kFloatMax, kFloatMax});
    const Ints inside = __builtin_convertvector(inside_uv, Ints) & finite_z;
    // Truncation of in-range values only (outside lanes index cell 0 and are discarded).
    const Longs inside_l = __builtin_convertvector(inside, Longs);
    const Ints r = __builtin_convertvector(inside_l ? u : 0.0, Ints);
    const Ints c = __builtin_convertvector(inside_l ? v : 0.0, Ints);
    Ints pr = r + g.row0, pc = c + g.col0;
    pr -= (pr >= n_lanes) & n_lanes;
    pc -= (pc >= n_lanes) & n_lanes;
    const Ints o = pr * g.cells + pc;
    store(out.cell + i, inside ? r * g.cells + c : Ints{-1, -1, -1, -1});
    store(offsets + (i - lo), o);
    const Floats dx = x - g.origin_x;
    const Floats dy = y - g.origin_y;
    const Doubles dxd = __builtin_convertvector(dx, Doubles);
    const Doubles dyd = __builtin_convertvector(dy, Doubles);
    Ints ignored = __builtin_convertvector(dxd * dxd + dyd * dyd < g.min_dist_sq, Ints);
    if (g.rings) {
      const Ints ring = {g.rings[i], g.rings[i + 1], g.rings[i + 2], g.rings[i + 3]};
      ignored |= ring > g.max_ring;
    }
    // The step 3 pre-check comes in a loop of its own below.
    const Ints kind = inside ? (ignored ? Ints{kIgnored, kIgnored, kIgnored, kIgnored}
                                        : Ints{kStatistics, kStatistics, kStatistics, kStatistics})
                             : Ints{kOutside, kOutside, kOutside, kOutside};
    store(out.kind + i, __builtin_convertvector(kind, Bytes));
  }
  // Step 3 pre-check against the previous state, for the points above: a loop of loads and a
  // compare, so many height loads (scattered over the layer) are in flight at once; inside the
  // loop above they waited behind its arithmetic.
  for (std::size_t j = lo; j < i; ++j) {
    const std::uint8_t k = out.kind[j];
    const double h = g.height[offsets[j - lo]];  // every point's offset is a valid cell
    const bool candidate =
        (k == kStatistics) & (static_cast<double>(out.map[j].z()) < h - g.precheck);
    out.kind[j] = candidate ? static_cast<std::uint8_t>(kCandidate) : k;
    below += candidate;
  }
  for (; i < hi; ++i) below += indexOne(g, in[i], i, out);
  return below;
}

}  // namespace

bool wideIndexing() { return cpuHasWideLanes(); }

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("avx2", "default")))
#endif
std::size_t
indexPoints(const PointIndexing& indexing, const LidarPoint* in, std::size_t lo, std::size_t hi,
            const PointRecords& records, IndexLanes lanes) {
  // Local copies: the byte-wide kind stores could otherwise alias the inputs' pointers.
  const PointIndexing g = indexing;
  const PointRecords out = records;
  std::int32_t offsets[kPiece];
  std::size_t below = 0;
  for (std::size_t piece = lo; piece < hi; piece += kPiece) {
    const std::size_t end = hi - piece > kPiece ? piece + kPiece : hi;
    below += indexPiece(g, in, piece, end, out, offsets, lanes);
  }
  return below;
}

}  // namespace terragrid
