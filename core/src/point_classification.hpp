#pragma once
// Point classification (ALGORITHM 3.4): obstacle if z > h + t, with the tolerance t from the
// distance and the cell's variance. Four points at a time on double lanes (the tolerance's
// division is the cost), compiled also for AVX2 and chosen at load time; every lane does the
// scalar expression's IEEE operations in its order, without FMA contraction, so the labels are
// the same on every CPU.
#include <Eigen/Core>
#include <cstddef>
#include <cstdint>

#include "cell_offset.hpp"

namespace terragrid {

struct PointClassification {
  const std::uint8_t* kind = nullptr;       // PointKind per point
  const std::int32_t* cell = nullptr;       // logical cell per point
  CellOffset grid;                          // the cells' physical offsets in the layers
  const Eigen::Vector3f* points = nullptr;  // map frame
  float origin_x = 0.f, origin_y = 0.f;     // the sensor (horizontal distances from here)
  const float* variance = nullptr;          // per logical cell, this scan
  const float* height = nullptr;            // terrain per physical offset, after this scan
  double slope = 0.0;                       // minimum_distance_factor · 5
  double max_tolerance = 0.0;               // minimum_point_height_threshold
  double min_tolerance = 0.0;               // minimum_point_height_obstacle_threshold
};

// The observed and obstacle layers (physical offsets), marked as each point is labelled (one
// thread: the points come in input order, as the layers' pass over them had it).
struct LayerMarks {
  float* observed = nullptr;   // 1 where a classified point fell
  float* obstacles = nullptr;  // obstacle points per cell this scan (0 before the scan)
  int* first = nullptr;        // the cells whose first obstacle point this is, appended here
};

// Labels points [lo, hi) (Label codes) and adds how many got each code to counts[code]. With
// `offsets`, also writes each point's physical offset there (indexed from lo; any value for
// points outside the grid), for a layers' pass that follows; with `marks`, marks the layers.
void classifyPoints(const PointClassification& p, std::size_t lo, std::size_t hi,
                    std::uint8_t* labels, std::size_t counts[4], std::int32_t* offsets,
                    LayerMarks* marks);

}  // namespace terragrid
