#pragma once
// What point indexing's lanes share (point_indexing.cpp's four and point_indexing_wide.cpp's
// eight): the kinds, the scan's inputs and the eight-lane loop. No Eigen here: the wide file is
// compiled for AVX-512, and Eigen's inline functions instantiated there could be the ones the
// linker keeps for every other file.
#include <cstddef>
#include <cstdint>

#include "terragrid/point_cloud.hpp"

namespace terragrid {

// What rasterization decided for a point.
enum PointKind : std::uint8_t {
  kOutside = 0,     // outside the grid or not finite: unclassified
  kStatistics = 1,  // updates its cell's statistics
  kIgnored = 2,     // too close or ring too high: classified, no statistics
  kOutlier = 3,     // seen through confident ground: ground-side noise
  kCandidate = 4,   // below the old ground: needs the ray test
};

// What indexing needs of the pose, the grid and the configuration for one scan.
struct PointIndexing {
  double rot[9] = {};                 // sensor → map rotation, row-major
  double tr[3] = {};                  // sensor → map translation
  double edge_x = 0.0, edge_y = 0.0;  // grid position + L/2: the +x / +y edges
  double inv_res = 0.0;
  int cells = 0;           // N
  int row0 = 0, col0 = 0;  // ring buffer: physical row / column of logical row / column 0
  float origin_x = 0.f, origin_y = 0.f;
  double min_dist_sq = 0.0;
  const std::uint16_t* rings = nullptr;  // null: the sensor gives none
  int max_ring = 0;
  const float* height = nullptr;  // the height layer before this scan (physical offsets)
  double precheck = 0.0;          // step 3 pre-check margin
};

// The eight-lane loop (point_indexing_wide.cpp; call only where wideIndexing()): indexes the
// points [lo, e) of [lo, hi), e the last multiple of eight points from lo, all but the step 3
// pre-check (kinds kOutside, kIgnored or kStatistics): map points as x, y, z triples into `map`,
// cells and kinds indexed like the input, their cells' physical offsets into offsets[0, e − lo).
// Returns e.
std::size_t wideIndexLanes(const PointIndexing& g, const LidarPoint* in, std::size_t lo,
                           std::size_t hi, float* map, std::int32_t* cell, std::uint8_t* kind,
                           std::int32_t* offsets);

// True where wideIndexLanes runs: an x86-64 CPU with AVX-512 F, BW, DQ and VL.
bool wideIndexing();

}  // namespace terragrid
