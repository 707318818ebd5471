#include "point_classification.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "point_indexing.hpp"
#include "terragrid/label.hpp"

namespace terragrid {

namespace {

using Doubles = double __attribute__((vector_size(32)));
using Ints = std::int32_t __attribute__((vector_size(16)));
using Bytes = std::uint8_t __attribute__((vector_size(4)));

constexpr auto kUnclassified = static_cast<std::uint8_t>(Label::kUnclassified);
constexpr auto kGround = static_cast<std::uint8_t>(Label::kGround);
constexpr auto kObstacle = static_cast<std::uint8_t>(Label::kObstacle);
constexpr auto kOutlierLabel = static_cast<std::uint8_t>(Label::kOutlier);

// The horizontal sensor–point distance, in float (Appendix A.7's d).
[[gnu::always_inline]] inline float horizontalDistance(const PointClassification& p,
                                                       const Eigen::Vector3f& q) {
  const float dx = q.x() - p.origin_x;
  const float dy = q.y() - p.origin_y;
  return std::sqrt(dx * dx + dy * dy);
}

// One point, the reference for the lanes below.
[[gnu::always_inline]] inline std::uint8_t classifyOne(const PointClassification& p,
                                                       std::size_t i) {
  const std::uint8_t k = p.kind[i];
  if (k == kOutside) return kUnclassified;
  if (k == kOutlier) return kOutlierLabel;
  const double ground = p.height[p.grid.of(p.cell[i])];
  const float variance = p.variance[p.cell[i]];
  // std::min/std::max keep the reference's NaN behaviour (0/0 → ground).
  const double tolerance =
      std::max(std::min((p.slope * horizontalDistance(p, p.points[i])) / variance * p.max_tolerance,
                        p.max_tolerance),
               p.min_tolerance);
  return tolerance + ground < p.points[i].z() ? kObstacle : kGround;
}

// The layers of one classified point (not kUnclassified) at offset o.
[[gnu::always_inline]] inline void mark(LayerMarks& m, std::int32_t o, int label) {
  m.observed[o] = 1.f;
  if (label == kObstacle) {
    if (m.obstacles[o] == 0.f) *m.first++ = o;
    m.obstacles[o] += 1.f;
  }
}

}  // namespace

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("avx2", "default")))
#endif
void classifyPoints(const PointClassification& input, std::size_t lo, std::size_t hi,
                    std::uint8_t* labels, std::size_t counts[4], std::int32_t* offsets,
                    LayerMarks* marks) {
  // A local copy: the byte-wide label stores could otherwise alias the inputs' pointers.
  const PointClassification p = input;
  LayerMarks layers = marks ? *marks : LayerMarks{};
  std::size_t count[4] = {0, 0, 0, 0};
  // Labels counted on the lanes (−1 per lane that matches): one increment per point through
  // memory was a store-to-load chain on the ground counter.
  Ints lanes_unclassified = {}, lanes_ground = {}, lanes_obstacle = {}, lanes_outlier = {};
  std::size_t i = lo;
  const Doubles max_t = {p.max_tolerance, p.max_tolerance, p.max_tolerance, p.max_tolerance};
  const Doubles min_t = {p.min_tolerance, p.min_tolerance, p.min_tolerance, p.min_tolerance};
  const Ints n = {p.grid.cells, p.grid.cells, p.grid.cells, p.grid.cells};
  const Ints row0 = {p.grid.row0, p.grid.row0, p.grid.row0, p.grid.row0};
  const Ints col0 = {p.grid.col0, p.grid.col0, p.grid.col0, p.grid.col0};
  for (; i + 4 <= hi; i += 4) {
    Bytes kinds;
    std::memcpy(&kinds, p.kind + i, sizeof kinds);
    const Ints kind = __builtin_convertvector(kinds, Ints);
    const Ints outside = kind == static_cast<int>(kOutside);
    const Ints outlier = kind == static_cast<int>(kOutlier);
    // Outside lanes read cell 0 (a valid index); their label does not use it. (Outlier lanes
    // read their own cell: the layers' pass marks them observed at their offset.)
    Ints cell;
    std::memcpy(&cell, p.cell + i, sizeof cell);
    cell &= ~outside;
    // CellOffset::of on the lanes.
    const Ints r = __builtin_convertvector(
        (__builtin_convertvector(cell, Doubles) + 0.5) * p.grid.inv_cells, Ints);
    Ints pr = r + row0, pc = cell - r * n + col0;
    pr -= (pr >= n) & n;
    pc -= (pc >= n) & n;
    const Ints offset = pr * n + pc;
    if (offsets) std::memcpy(offsets + (i - lo), &offset, sizeof offset);
    const Doubles ground = {p.height[offset[0]], p.height[offset[1]], p.height[offset[2]],
                            p.height[offset[3]]};
    const Doubles variance = {p.variance[cell[0]], p.variance[cell[1]], p.variance[cell[2]],
                              p.variance[cell[3]]};
    // Lanes of outside points may be NaN here; their label does not use it.
    const Doubles distance = {
        horizontalDistance(p, p.points[i]), horizontalDistance(p, p.points[i + 1]),
        horizontalDistance(p, p.points[i + 2]), horizontalDistance(p, p.points[i + 3])};
    const Doubles z = {p.points[i].z(), p.points[i + 1].z(), p.points[i + 2].z(),
                       p.points[i + 3].z()};
    // std::min(a, b) is b < a ? b : a; std::max(a, b) is a < b ? b : a (a NaN stays).
    const Doubles a = (p.slope * distance) / variance * p.max_tolerance;
    const Doubles low = max_t < a ? max_t : a;
    const Doubles tolerance = low < min_t ? min_t : low;
    const Ints obstacle = __builtin_convertvector(tolerance + ground < z, Ints);
    const Ints label = outside    ? Ints{kUnclassified, kUnclassified, kUnclassified, kUnclassified}
                       : outlier  ? Ints{kOutlierLabel, kOutlierLabel, kOutlierLabel, kOutlierLabel}
                       : obstacle ? Ints{kObstacle, kObstacle, kObstacle, kObstacle}
                                  : Ints{kGround, kGround, kGround, kGround};
    const Bytes bytes = __builtin_convertvector(label, Bytes);
    std::memcpy(labels + i, &bytes, sizeof bytes);
    lanes_unclassified += label == static_cast<int>(kUnclassified);
    lanes_ground += label == static_cast<int>(kGround);
    lanes_obstacle += label == static_cast<int>(kObstacle);
    lanes_outlier += label == static_cast<int>(kOutlierLabel);
    if (marks) {
      for (int k = 0; k < 4; ++k) {
        if (label[k] != kUnclassified) mark(layers, offset[k], label[k]);
      }
    }
  }
  auto total = [](const Ints& v) {
    return static_cast<std::size_t>(-(static_cast<std::int64_t>(v[0]) + v[1] + v[2] + v[3]));
  };
  count[kUnclassified] += total(lanes_unclassified);
  count[kGround] += total(lanes_ground);
  count[kObstacle] += total(lanes_obstacle);
  count[kOutlierLabel] += total(lanes_outlier);
  for (; i < hi; ++i) {
    const std::uint8_t label = classifyOne(p, i);
    if (offsets) offsets[i - lo] = label == kUnclassified ? 0 : p.grid.of(p.cell[i]);
    if (marks && label != kUnclassified) mark(layers, p.grid.of(p.cell[i]), label);
    labels[i] = label;
    ++count[label];
  }
  for (int k = 0; k < 4; ++k) counts[k] += count[k];
  if (marks) marks->first = layers.first;
}

}  // namespace terragrid
