#pragma once
// Per-point label codes (ARCHITECTURE "Label codes"): one uint8 per input point, in input order.
#include <cstdint>

namespace terragrid {

enum class Label : std::uint8_t {
  kUnclassified = 0,  // outside the grid, NaN/Inf, or dropped
  kGround = 1,
  kObstacle = 2,
  kOutlier = 3,  // below-ground reflection; counts as ground in evaluation
};

inline bool isGroundLabel(std::uint8_t code) {
  return code == static_cast<std::uint8_t>(Label::kGround) ||
         code == static_cast<std::uint8_t>(Label::kOutlier);
}

}  // namespace terragrid
