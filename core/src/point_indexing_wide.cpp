// Point indexing on eight lanes (point_indexing.cpp chooses it on a CPU with AVX-512). This file
// alone is compiled for AVX-512 (core/CMakeLists.txt), as the cone's wide sweeps are: the
// transform, the cell and the distance are in double precision, so four lanes filled a 256-bit
// register per operation and eight fill a 512-bit one, half the instructions per point. Every
// lane does indexPoints' scalar reference's IEEE operations in its order, without FMA
// contraction: the same bits as four lanes or one.
#include "avx512_unit.hpp"
#include "point_indexing_lanes.hpp"

#include <cstring>
#include <limits>

namespace terragrid {

#if TERRAGRID_AVX512_UNIT

namespace {

constexpr float kFloatMax = std::numeric_limits<float>::max();

using Floats16 = float __attribute__((vector_size(64)));
using Floats = float __attribute__((vector_size(32)));
using Ints = std::int32_t __attribute__((vector_size(32)));
using Doubles = double __attribute__((vector_size(64)));
using Longs = std::int64_t __attribute__((vector_size(64)));
using Bytes = std::uint8_t __attribute__((vector_size(8)));

template <typename V>
[[gnu::always_inline]] inline V load(const void* p) {
  V v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
template <typename V>
[[gnu::always_inline]] inline void store(void* p, const V& v) {
  std::memcpy(p, &v, sizeof v);
}

}  // namespace

std::size_t wideIndexLanes(const PointIndexing& g, const LidarPoint* in, std::size_t lo,
                           std::size_t hi, float* map, std::int32_t* cell, std::uint8_t* kind,
                           std::int32_t* offsets) {
  std::size_t i = lo;
  const Ints n_lanes = Ints{} + g.cells;
  const Ints abs_mask = Ints{} + 0x7fffffff;
  const Ints max_bits = reinterpret_cast<Ints>(Floats{} + kFloatMax);
  const double n = g.cells;
  for (; i + 8 <= hi; i += 8) {
    __builtin_prefetch(in + i + 64);
    __builtin_prefetch(in + i + 68);
    // Eight points (x, y, z, intensity) in two registers, to x, y, z lanes.
    const Floats16 p0 = load<Floats16>(in + i), p1 = load<Floats16>(in + i + 4);
    const Floats x_in = __builtin_shufflevector(p0, p1, 0, 4, 8, 12, 16, 20, 24, 28);
    const Floats y_in = __builtin_shufflevector(p0, p1, 1, 5, 9, 13, 17, 21, 25, 29);
    const Floats z_in = __builtin_shufflevector(p0, p1, 2, 6, 10, 14, 18, 22, 26, 30);
    const Doubles px = __builtin_convertvector(x_in, Doubles);
    const Doubles py = __builtin_convertvector(y_in, Doubles);
    const Doubles pz = __builtin_convertvector(z_in, Doubles);
    const Floats x =
        __builtin_convertvector(g.rot[0] * px + g.rot[1] * py + g.rot[2] * pz + g.tr[0], Floats);
    const Floats y =
        __builtin_convertvector(g.rot[3] * px + g.rot[4] * py + g.rot[5] * pz + g.tr[1], Floats);
    const Floats z =
        __builtin_convertvector(g.rot[6] * px + g.rot[7] * py + g.rot[8] * pz + g.tr[2], Floats);
    // Back to (x, y, z) triples: 24 floats in two stores, from x0…x7 y0…y7 and z0…z7 twice.
    const Floats16 xy =
        __builtin_shufflevector(x, y, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    const Floats16 zz =
        __builtin_shufflevector(z, z, 0, 1, 2, 3, 4, 5, 6, 7, 0, 1, 2, 3, 4, 5, 6, 7);
    float* dst = map + 3 * i;
    store(dst,
          __builtin_shufflevector(xy, zz, 0, 8, 16, 1, 9, 17, 2, 10, 18, 3, 11, 19, 4, 12, 20, 5));
    store(dst + 16, __builtin_shufflevector(xy, zz, 13, 21, 6, 14, 22, 7, 15, 23));

    const Doubles u = (g.edge_x - __builtin_convertvector(x, Doubles)) * g.inv_res;
    const Doubles v = (g.edge_y - __builtin_convertvector(y, Doubles)) * g.inv_res;
    const Longs inside_uv = (u >= 0.0) & (v >= 0.0) & (u < n) & (v < n);
    const Ints finite_z = (reinterpret_cast<Ints>(z) & abs_mask) <= max_bits;
    const Ints inside = __builtin_convertvector(inside_uv, Ints) & finite_z;
    // Truncation of in-range values only (outside lanes index cell 0 and are discarded).
    const Longs inside_l = __builtin_convertvector(inside, Longs);
    const Ints r = __builtin_convertvector(inside_l ? u : 0.0, Ints);
    const Ints c = __builtin_convertvector(inside_l ? v : 0.0, Ints);
    Ints pr = r + g.row0, pc = c + g.col0;
    pr -= (pr >= n_lanes) & n_lanes;
    pc -= (pc >= n_lanes) & n_lanes;
    store(cell + i, inside ? r * g.cells + c : Ints{} - 1);
    store(offsets + (i - lo), pr * g.cells + pc);
    const Doubles dxd = __builtin_convertvector(x - g.origin_x, Doubles);
    const Doubles dyd = __builtin_convertvector(y - g.origin_y, Doubles);
    Ints ignored = __builtin_convertvector(dxd * dxd + dyd * dyd < g.min_dist_sq, Ints);
    if (g.rings) {
      using Shorts = std::uint16_t __attribute__((vector_size(16)));
      ignored |= __builtin_convertvector(load<Shorts>(g.rings + i), Ints) > g.max_ring;
    }
    // The step 3 pre-check is indexPoints' loop after the lanes.
    const Ints what = inside ? (ignored ? Ints{} + int{kIgnored} : Ints{} + int{kStatistics})
                             : Ints{} + int{kOutside};
    store(kind + i, __builtin_convertvector(what, Bytes));
  }
  return i;
}

#else

std::size_t wideIndexLanes(const PointIndexing&, const LidarPoint*, std::size_t lo, std::size_t,
                           float*, std::int32_t*, std::uint8_t*, std::int32_t*) {
  return lo;
}

#endif

}  // namespace terragrid
