#pragma once
// SequenceWriter: writes a simulated drive as a SemanticKITTI sequence folder —
//   velodyne/NNNNNN.bin   float32 x y z intensity per point (sensor frame)
//   labels/NNNNNN.label   uint32 per point: semantic class in the low 16 bits, instance 0
//   poses.txt             camera-0 poses P_i = Tr · T_world_velo(i) · Tr⁻¹ (3×4 row-major)
//   calib.txt             P0–P3 and Tr of KITTI sequence 00 (a non-identity Tr, so readers
//                         must apply T_world_velo = Tr⁻¹ · P_i · Tr)
//   times.txt             seconds per scan
// and, beside them, the truth: terrain_gt.bin (terragrid/terrain_accuracy.hpp) and scene.json
// (what was simulated: scene, seed, sensor).
#include <fstream>
#include <string>
#include <vector>

#include "terragrid/pose.hpp"
#include "terragrid/sim/ray_caster.hpp"
#include "terragrid/terrain_accuracy.hpp"

namespace terragrid::sim {

// KITTI odometry sequence 00's velodyne→camera-0 calibration.
Pose kittiSeq00Tr();

class SequenceWriter {
 public:
  // Creates `directory` (and velodyne/, labels/); throws std::runtime_error if it cannot.
  explicit SequenceWriter(const std::string& directory, const Pose& tr = kittiSeq00Tr());
  ~SequenceWriter();

  void writeScan(const SimulatedScan& scan, const Pose& sensor_pose, double time);
  // Writes poses.txt, times.txt, calib.txt. Called by the destructor if not called before.
  void finish();
  int scansWritten() const { return static_cast<int>(poses_.size()); }
  const std::string& directory() const { return directory_; }

 private:
  std::string directory_;
  Pose tr_;
  std::vector<Pose> poses_;
  std::vector<double> times_;
  bool finished_ = false;
};

// The true terrain height of the scene over [min, max] at `resolution` (heights at sample
// points, see TerrainRaster).
TerrainRaster rasterizeTerrain(const Scene& scene, const Eigen::Vector2d& min,
                               const Eigen::Vector2d& max, double resolution);

}  // namespace terragrid::sim
