#pragma once
// Which cells runs of consecutive points fall in, for the passes split by bands of rows on more
// threads. Each band's statistics and layer passes read the points in input order and take only
// those whose cell is the band's (so the floats do not depend on the thread count), but reading
// every point in every band cost each thread about a whole pass (on two threads the statistics
// took 1.4x one thread's samples, the layers' pass 2x). A scan's points come ring by ring, and a
// ring's run of points stays in one band for hundreds of points: with the lowest and highest cell
// of every group of kGroupPoints points, a band visits only the runs of groups that may hold one
// of its cells. A group left out has no point of the band, so the band's pass does what it did.
#include <algorithm>
#include <cstddef>
#include <cstdint>

namespace terragrid {

// The lowest cell of a group's points as unsigned (a point outside the grid has cell −1: the
// largest) and the highest as signed (−1 the smallest): a group of points outside the grid
// meets no band.
struct CellSpan {
  std::uint32_t lo = 0xffffffffu;
  std::int32_t hi = -1;
};

inline constexpr std::size_t kGroupPoints = 64;

inline std::size_t pointGroups(std::size_t points) {
  return (points + kGroupPoints - 1) / kGroupPoints;
}

// The spans of the groups of points [lo, hi); lo is a multiple of kGroupPoints, hi too unless it
// is the scan's last point.
inline void spanGroups(const std::int32_t* cells, std::size_t lo, std::size_t hi, CellSpan* spans) {
  for (std::size_t g = lo; g < hi; g += kGroupPoints) {
    const std::size_t end = std::min(g + kGroupPoints, hi);
    std::uint32_t low = 0xffffffffu;
    std::int32_t high = -1;
    for (std::size_t i = g; i < end; ++i) {
      low = std::min(low, static_cast<std::uint32_t>(cells[i]));
      high = std::max(high, cells[i]);
    }
    spans[g / kGroupPoints] = CellSpan{low, high};
  }
}

// Calls fn(lo, hi) for each maximal run of points [lo, hi) of the scan's `points` whose groups
// may hold a cell in [cell_lo, cell_hi), in input order.
template <typename F>
void forEachBandRun(const CellSpan* spans, std::size_t points, int cell_lo, int cell_hi, F&& fn) {
  const std::size_t groups = pointGroups(points);
  auto meets = [&](const CellSpan& s) {
    return s.lo < static_cast<std::uint32_t>(cell_hi) && s.hi >= cell_lo;
  };
  std::size_t g = 0;
  while (g < groups) {
    while (g < groups && !meets(spans[g])) ++g;
    if (g == groups) return;
    std::size_t end = g + 1;
    while (end < groups && meets(spans[end])) ++end;
    fn(g * kGroupPoints, std::min(end * kGroupPoints, points));
    g = end;
  }
}

}  // namespace terragrid
