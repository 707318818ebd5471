#include "cell_statistics.hpp"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstring>
#include <limits>

#include "point_indexing.hpp"

namespace terragrid {

namespace {

// How far ahead the pass asks for a point's cell.
constexpr std::size_t kPrefetchAhead = 16;

// The open cell's plane moments on the lanes of one vector (sx, sy, sxx, syy, sxy, syz, sxz, and
// a lane that is never kept), so a point adds them with one multiply and one add: as seven scalars
// they did not fit the registers beside the statistics and were spilled and reloaded per point.
// Every lane does the scalar sum's operations (x · 1 is x, products commute), so the same bits.
using MomentLanes = float __attribute__((vector_size(32)));
using MomentInts = std::int32_t __attribute__((vector_size(32)));
using PairLanes = double __attribute__((vector_size(32)));
// In the record the moments and the highest point are 32 contiguous bytes: loaded and stored as
// one vector, the highest point written after it.
static_assert(offsetof(PlaneCellStats, max_z) ==
              offsetof(PlaneCellStats, moments) + sizeof(PlaneMoments));
static_assert(sizeof(PlaneMoments) + sizeof(float) == sizeof(MomentLanes));

[[gnu::always_inline]] inline MomentLanes loadMoments(const PlaneCellStats& record) {
  MomentLanes m;
  std::memcpy(&m, reinterpret_cast<const char*>(&record) + offsetof(PlaneCellStats, moments),
              sizeof m);
  return m;
}
[[gnu::always_inline]] inline void storeMoments(PlaneCellStats& record, const MomentLanes& m,
                                                float max_z) {
  std::memcpy(reinterpret_cast<char*>(&record) + offsetof(PlaneCellStats, moments), &m, sizeof m);
  record.max_z = max_z;
}

template <bool kPlane>
[[gnu::always_inline]] inline void addPoints(CellStatistics& acc, const std::uint8_t* kinds,
                                             const std::int32_t* cells, const Eigen::Vector3f* pts,
                                             std::size_t lo, std::size_t hi) {
  // Locals, not members: they stay in registers across the loop.
  int current = acc.current;
  CellStats s = acc.open;
  // Built from the scalars, not copied in: a copy of 28 of the 32 bytes kept the lanes in memory,
  // stored and loaded again for every point.
  const PlaneMoments& om = acc.open_moments;
  MomentLanes pm = {om.sx, om.sy, om.sxx, om.syy, om.sxy, om.syz, om.sxz, 0.f};
  float top = acc.open_max;
  PlaneCellStats* const plane = acc.plane_stats;
  const PlaneFrame frame = acc.frame;
  // PlaneFrame::add's x and y on the moments' lanes, x on the even and y on the odd: the moments'
  // order (sx, sy, sxx, syy, sxy, syz, sxz) has x as the first factor of the even ones and y of
  // the odd, so the lanes are the first factors and the second (1, 1, x, y, y, z, z) is one
  // shuffle of them. Every lane does the scalar's operations on its coordinate: the same bits.
  const MomentLanes edge = {frame.edge_x, frame.edge_y, frame.edge_x, frame.edge_y,
                            frame.edge_x, frame.edge_y, frame.edge_x, frame.edge_y};
  const MomentLanes inv_res = frame.inv_res - MomentLanes{};
  const MomentLanes res = frame.res - MomentLanes{};
  int* touched = acc.touched;
  CellStats* const stats = acc.stats;
  const float oz = acc.origin_z;
  const int cell_lo = acc.cell_lo, cell_hi = acc.cell_hi;
  for (std::size_t i = lo; i < hi; ++i) {
    // The cell a few points ahead: its lines are on the way while this chain runs (a ring's
    // cells are scattered over the 2 MB of statistics; −1 outside fetches cell 0).
    if (i + kPrefetchAhead < hi) {
      const int ahead = std::max(cells[i + kPrefetchAhead], 0);
      if constexpr (kPlane) {
        // A 48-byte record: its first and last byte may sit on two lines.
        __builtin_prefetch(plane + ahead);
        __builtin_prefetch(reinterpret_cast<const char*>(plane + ahead + 1) - 1);
      } else {
        __builtin_prefetch(stats + ahead);
      }
    }
    const int cell = cells[i];
    if (kinds[i] != kStatistics || cell < cell_lo || cell >= cell_hi) continue;
    if (cell != current) {
      if (current >= 0) {
        if constexpr (kPlane) {
          plane[current].stats = s;
          storeMoments(plane[current], pm, top);
        } else {
          stats[current] = s;
        }
      }
      current = cell;
      if constexpr (kPlane) {
        s = plane[cell].stats;
        pm = loadMoments(plane[cell]);
        // The highest point restarts with the cell's first point of the scan: below any z, so
        // the point's max takes it (the select per point before gave the same floats).
        top = s.count == 0.f ? -std::numeric_limits<float>::infinity() : plane[cell].max_z;
      } else {
        s = stats[cell];
      }
      if (s.count == 0.f) *touched++ = cell;
    }
    if constexpr (kPlane) {
      // PlaneFrame::add's x, y and z, then its seven sums on the lanes: (x, y, x, y, x, y, x, y)
      // times (1, 1, x, y, y, z, z, 1); the last lane is the record's highest point, not kept.
      const Eigen::Vector3f& p = pts[i];
      // The point's x and y as one 8-byte word on every pair of lanes (one broadcast load).
      double xy;
      std::memcpy(&xy, p.data(), sizeof xy);
      const MomentLanes u = (edge - reinterpret_cast<MomentLanes>(xy - PairLanes{})) * inv_res;
      // std::floor on the lanes: truncated, then one less where that rose above u (exact for
      // |u| < 2^31, and a point of the grid's cells has 0 <= u <= N within rounding).
      const MomentLanes t =
          __builtin_convertvector(__builtin_convertvector(u, MomentInts), MomentLanes);
      const MomentLanes floor_u = t > u ? t - 1.f : t;
      const MomentLanes first = res * (floor_u + 0.5f - u);
      const MomentLanes z1 = {p.z() - frame.origin_z, 1.f};
      pm += first * __builtin_shufflevector(first, z1, 9, 9, 0, 1, 1, 8, 8, 9);
    }
    const float z = pts[i].z();
    if constexpr (kPlane) top = std::max(top, z);
    const float plane_dist = z - oz;
    float mean = s.mean;
    // Welford seeded by the first point (Appendix A.5: whenever the mean is 0). For an empty
    // cell (mean 0) the seed changes no bit: delta = d − 0 and d / 1 give mean d, and m2 adds
    // d · 0 = ±0 to 0 either way. So only a mean that returned to exactly 0 is seeded, on a
    // branch that is almost never taken: the select stays off the division chain, which is the
    // pass's critical path (a cmove through an integer register added ~7 cycles per point).
    if (__builtin_expect(mean == 0.f && s.count != 0.f, 0)) mean = plane_dist;
    const float delta = plane_dist - mean;
    mean += delta / (s.count + 1.f);
    s.mean = mean;
    s.m2 += delta * (plane_dist - mean);
    s.min_z = std::min(s.min_z, z - 0.0001f);
    s.count += 1.f;
  }
  acc.current = current;
  acc.open = s;
  if constexpr (kPlane) {
    acc.open_moments.sx = pm[0], acc.open_moments.sy = pm[1], acc.open_moments.sxx = pm[2];
    acc.open_moments.syy = pm[3], acc.open_moments.sxy = pm[4], acc.open_moments.syz = pm[5];
    acc.open_moments.sxz = pm[6];
  }
  acc.open_max = top;
  acc.touched = touched;
}

}  // namespace

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("arch=x86-64-v4", "avx2", "default")))
#endif
void addCellStatistics(CellStatistics& acc, const std::uint8_t* kinds, const std::int32_t* cells,
                       const Eigen::Vector3f* points, std::size_t lo, std::size_t hi) {
  if (acc.plane_stats) {
    addPoints<true>(acc, kinds, cells, points, lo, hi);
  } else {
    addPoints<false>(acc, kinds, cells, points, lo, hi);
  }
}

int* finishCellStatistics(CellStatistics& acc) {
  if (acc.current >= 0) {
    if (acc.plane_stats) {
      acc.plane_stats[acc.current].stats = acc.open;
      acc.plane_stats[acc.current].moments = acc.open_moments;
      acc.plane_stats[acc.current].max_z = acc.open_max;
    } else {
      acc.stats[acc.current] = acc.open;
    }
  }
  acc.current = -1;
  return acc.touched;
}

}  // namespace terragrid
