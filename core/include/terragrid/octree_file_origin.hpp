#pragma once
// Where one OctoMap file of the obstacle map puts its origin. OctoMap's 16-bit keys hold
// ±2^15 voxels around a file's (0, 0, 0) (±6553.6 m at 0.2 m): a file whose regions all fit
// around the map origin is written in map coordinates (what octovis and every OctoMap reader
// expect); a wider map is written relative to the corner of its centre region, which the server
// names (X-Map-Origin).
#include <cstdint>
#include <limits>
#include <utility>

namespace terragrid {

// The regions (keys of side size_m, see ObstacleOctree) a file is to hold.
struct RegionSpan {
  std::int64_t lo_x = std::numeric_limits<std::int64_t>::max();
  std::int64_t hi_x = std::numeric_limits<std::int64_t>::min();
  std::int64_t lo_y = std::numeric_limits<std::int64_t>::max();
  std::int64_t hi_y = std::numeric_limits<std::int64_t>::min();
  void add(std::int64_t rx, std::int64_t ry);
  bool empty() const { return lo_x > hi_x; }
};

// The file's origin in regions: (0, 0) when every region of the span fits around the map origin,
// else its centre region. Throws std::length_error when the span is wider than one file holds.
std::pair<std::int64_t, std::int64_t> octreeFileShift(const RegionSpan& span, double size_m,
                                                      double resolution_m);

}  // namespace terragrid
