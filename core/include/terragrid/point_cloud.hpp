#pragma once
// A LiDAR scan in the sensor frame, as it arrives (KITTI .bin layout: x, y, z, intensity).
#include <cstdint>
#include <vector>

namespace terragrid {

struct LidarPoint {
  float x = 0.f;
  float y = 0.f;
  float z = 0.f;
  float intensity = 0.f;
};

struct PointCloud {
  std::vector<LidarPoint> points;
  // Ring (laser) index per point, or empty when the sensor gives none (ALGORITHM 3.1 step 2:
  // max_ring only filters when rings are given).
  std::vector<std::uint16_t> rings;

  std::size_t size() const { return points.size(); }
  bool hasRings() const { return !rings.empty(); }
};

}  // namespace terragrid
