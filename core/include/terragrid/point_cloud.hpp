#pragma once
// A LiDAR scan as it arrives (KITTI .bin layout: x, y, z, intensity): in the sensor frame, or
// already in the map frame (a registered cloud from a LIO/SLAM system, POST /scans?origin=).
#include <cstdint>
#include <vector>

namespace terragrid {

struct LidarPoint {
  float x = 0.f;
  float y = 0.f;
  float z = 0.f;
  float intensity = 0.f;
};

// The frame the points are in.
enum class PointFrame : std::uint8_t { kSensor, kMap };

struct PointCloud {
  std::vector<LidarPoint> points;
  // Ring (laser) index per point, or empty when the sensor gives none (ALGORITHM 3.1 step 2:
  // max_ring only filters when rings are given).
  std::vector<std::uint16_t> rings;
  PointFrame frame = PointFrame::kSensor;

  std::size_t size() const { return points.size(); }
  bool hasRings() const { return !rings.empty(); }
};

}  // namespace terragrid
