#pragma once
// Point indexing (ALGORITHM 3.1 steps 1–3, the per-point part): one pass that takes each point
// to the map frame, finds its grid cell and decides what rasterization does with it. Eight points
// at a time on a CPU with AVX-512 (point_indexing_wide.cpp), then four on GCC vector lanes
// (compiled also for AVX2, chosen at load time); every lane does
// the scalar code's IEEE operations in the scalar code's order and the file is built without
// FMA contraction, so every CPU and the scalar tail give the same bits.
#include <Eigen/Core>
#include <cstddef>
#include <cstdint>

#include "point_indexing_lanes.hpp"
#include "terragrid/point_cloud.hpp"

namespace terragrid {

// Per-point outputs, indexed like the input. For kOutside points only `map`, `cell` (−1) and
// `kind` are meaningful. (Neither the horizontal sensor distance nor the cell's physical offset
// is kept: classification takes them from `map` and `cell` (CellOffset), which saves two
// per-point arrays written here and read there.)
struct PointRecords {
  Eigen::Vector3f* map = nullptr;  // map-frame point (float)
  std::int32_t* cell = nullptr;    // logical cell r·N + c, or −1
  std::uint8_t* kind = nullptr;    // PointKind
};

// Which lanes indexPoints runs on: the widest the CPU has (eight where it has AVX-512, else four),
// or, for the tests, four or the scalar reference alone. All give the same bits.
enum class IndexLanes : std::uint8_t { kWidest, kFour, kScalar };

// Indexes points [lo, hi); returns how many are kCandidate.
std::size_t indexPoints(const PointIndexing& g, const LidarPoint* in, std::size_t lo,
                        std::size_t hi, const PointRecords& out,
                        IndexLanes lanes = IndexLanes::kWidest);

}  // namespace terragrid
