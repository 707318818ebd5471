#pragma once
// Point indexing (ALGORITHM 3.1 steps 1–3, the per-point part): one pass that takes each point
// to the map frame, finds its grid cell and decides what rasterization does with it. Four points
// at a time on GCC vector lanes (compiled also for AVX2, chosen at load time); every lane does
// the scalar code's IEEE operations in the scalar code's order and the file is built without
// FMA contraction, so every CPU and the scalar tail give the same bits.
#include <Eigen/Core>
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

// Per-point outputs, indexed like the input. For kOutside points only `map`, `cell` (−1) and
// `kind` are meaningful. (Neither the horizontal sensor distance nor the cell's physical offset
// is kept: classification takes them from `map` and `cell` (CellOffset), which saves two
// per-point arrays written here and read there.)
struct PointRecords {
  Eigen::Vector3f* map = nullptr;  // map-frame point (float)
  std::int32_t* cell = nullptr;    // logical cell r·N + c, or −1
  std::uint8_t* kind = nullptr;    // PointKind
};

// Indexes points [lo, hi); returns how many are kCandidate.
std::size_t indexPoints(const PointIndexing& g, const LidarPoint* in, std::size_t lo,
                        std::size_t hi, const PointRecords& out);

}  // namespace terragrid
