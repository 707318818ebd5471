#include "point_classification.hpp"

#include <algorithm>
#include <cstring>

#include "point_indexing.hpp"
#include "terragrid/label.hpp"

namespace terragrid {

namespace {

using Doubles = double __attribute__((vector_size(32)));
using Longs = std::int64_t __attribute__((vector_size(32)));

constexpr auto kUnclassified = static_cast<std::uint8_t>(Label::kUnclassified);
constexpr auto kGround = static_cast<std::uint8_t>(Label::kGround);
constexpr auto kObstacle = static_cast<std::uint8_t>(Label::kObstacle);
constexpr auto kOutlierLabel = static_cast<std::uint8_t>(Label::kOutlier);

// One point, the reference for the lanes below.
[[gnu::always_inline]] inline std::uint8_t classifyOne(const PointClassification& p,
                                                       std::size_t i) {
  const std::uint8_t k = p.kind[i];
  if (k == kOutside) return kUnclassified;
  if (k == kOutlier) return kOutlierLabel;
  const double ground = p.height[p.offset[i]];
  const float variance = p.variance[p.cell[i]];
  // std::min/std::max keep the reference's NaN behaviour (0/0 → ground).
  const double tolerance =
      std::max(std::min((p.slope * p.distance[i]) / variance * p.max_tolerance, p.max_tolerance),
               p.min_tolerance);
  return tolerance + ground < p.points[i].z() ? kObstacle : kGround;
}

}  // namespace

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("avx2", "default")))
#endif
void classifyPoints(const PointClassification& input, std::size_t lo, std::size_t hi,
                    std::uint8_t* labels, std::size_t counts[4]) {
  // A local copy: the byte-wide label stores could otherwise alias the inputs' pointers.
  const PointClassification p = input;
  std::size_t count[4] = {0, 0, 0, 0};
  for (std::size_t i = lo; i < hi; ++i) {
    const std::uint8_t label = classifyOne(p, i);
    labels[i] = label;
    ++count[label];
  }
  for (int k = 0; k < 4; ++k) counts[k] += count[k];
}

}  // namespace terragrid
