#pragma once
// How a ground patch updates its cell's persistent height and confidence (ALGORITHM 3.2 steps 7
// and 8): the one rule both segmentation modes apply once they have decided whether a patch is
// flat. Inline and in float, as the reference computes it, so both modes keep its exact bits.
#include <algorithm>

#include "terragrid/config.hpp"

namespace terragrid {

// Step 7: a flat, well supported patch fuses its ground level into the cell, weighted by the
// evidence (the block's point count) against twice the old confidence.
inline void fuseFlatPatch(const SegmentationConfig& s, float block_points, float ground_level,
                          float& height, float& confidence) {
  const float new_confidence =
      static_cast<float>(std::min(block_points / s.occupied_cells_point_count_factor, 1.0));
  height =
      (ground_level * new_confidence + confidence * height * 2) / (new_confidence + confidence * 2);
  confidence = static_cast<float>(std::min(
      (block_points / (s.occupied_cells_point_count_factor * 2.0f) + confidence) / 2.0, 1.0));
}

// Step 8: ground may always move down (to `low`), gaining a bounded step of confidence.
inline void lowerGround(const SegmentationConfig& s, float low, float& height, float& confidence) {
  height = low;
  confidence = std::min(confidence + static_cast<float>(s.fallback_confidence_step),
                        static_cast<float>(s.fallback_confidence_cap));
}

}  // namespace terragrid
