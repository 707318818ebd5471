#pragma once
// A short drive of random obstacles and ground rays into an ObstacleOctree, for the octree
// region tests: `scans` scans 10 m apart along x from x0, 600 points each (a third ground at
// z = 0, the rest obstacles up to 3 m), seeded so every run makes the same tree.
#include <cstdint>
#include <memory>
#include <random>

#include "terragrid/label.hpp"
#include "terragrid/obstacle_octree.hpp"

namespace terragrid::test {

inline void driveOctree(ObstacleOctree& octree, double x0, unsigned seed, int scans) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-30.f, 30.f), h(0.f, 3.f);
  for (int s = 0; s < scans; ++s) {
    auto scan = std::make_shared<LabelledScan>();
    scan->sequence = static_cast<std::uint64_t>(s);
    scan->origin = {x0 + 10.0 * s, 3.0, 1.7};
    for (int i = 0; i < 600; ++i) {
      const bool ground = i % 3 == 0;
      scan->points.push_back(
          {static_cast<float>(scan->origin.x()) + u(rng), u(rng), ground ? 0.f : h(rng)});
      scan->labels.push_back(static_cast<std::uint8_t>(ground ? Label::kGround : Label::kObstacle));
    }
    octree.submit(scan);
    octree.processPending();
  }
}

}  // namespace terragrid::test
