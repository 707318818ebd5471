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

// The open cell's plane moments on the lanes of one vector (sx, sy, sxx, sxy, syy, sxz, syz, and
// a lane that is never kept), so a point adds them with one multiply and one add: as seven scalars
// they did not fit the registers beside the statistics and were spilled and reloaded per point.
// Every lane does the scalar sum's operations (x · 1 is x, products commute), so the same bits.
using MomentLanes = float __attribute__((vector_size(32)));
using PointLanes = float __attribute__((vector_size(16)));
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
  MomentLanes pm = {};
  if constexpr (kPlane) std::memcpy(&pm, &acc.open_moments, sizeof(PlaneMoments));
  float top = acc.open_max;
  PlaneCellStats* const plane = acc.plane_stats;
  const PlaneFrame frame = acc.frame;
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
      // PlaneFrame::add's x, y and z, then its seven sums on the lanes: (x, y, x, x, y, x, y, 1)
      // times (1, 1, x, y, y, z, z, 1).
      const Eigen::Vector3f& p = pts[i];
      const float u = (frame.edge_x - p.x()) * frame.inv_res;
      const float v = (frame.edge_y - p.y()) * frame.inv_res;
      const float x = frame.res * (std::floor(u) + 0.5f - u);
      const float y = frame.res * (std::floor(v) + 0.5f - v);
      const PointLanes xyz1 = {x, y, p.z() - frame.origin_z, 1.f};
      pm += __builtin_shufflevector(xyz1, xyz1, 0, 1, 0, 0, 1, 0, 1, 3) *
            __builtin_shufflevector(xyz1, xyz1, 3, 3, 0, 1, 1, 2, 2, 3);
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
  if constexpr (kPlane) std::memcpy(&acc.open_moments, &pm, sizeof(PlaneMoments));
  acc.open_max = top;
  acc.touched = touched;
}

}  // namespace

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("avx2", "default")))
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
