#include "terragrid/octree_file_origin.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace terragrid {

void RegionSpan::add(std::int64_t rx, std::int64_t ry) {
  lo_x = std::min(lo_x, rx), hi_x = std::max(hi_x, rx);
  lo_y = std::min(lo_y, ry), hi_y = std::max(hi_y, ry);
}

std::pair<std::int64_t, std::int64_t> octreeFileShift(const RegionSpan& span, double size_m,
                                                      double resolution_m) {
  if (span.empty()) return {0, 0};
  // Regions per file side: the key range (65536 voxels) in regions, half each way of the centre.
  const auto per_side = static_cast<std::int64_t>(std::llround(65536.0 * resolution_m / size_m));
  if (span.hi_x - span.lo_x + 1 > per_side || span.hi_y - span.lo_y + 1 > per_side)
    throw std::length_error("the obstacle map in the box spans more than " +
                            std::to_string(static_cast<double>(per_side) * size_m) +
                            " m, the most one OctoMap file holds; ask for a smaller box");
  if (span.lo_x >= -per_side / 2 && span.hi_x < per_side / 2 && span.lo_y >= -per_side / 2 &&
      span.hi_y < per_side / 2)
    return {0, 0};
  return {span.lo_x + (span.hi_x - span.lo_x + 1) / 2, span.lo_y + (span.hi_y - span.lo_y + 1) / 2};
}

}  // namespace terragrid
