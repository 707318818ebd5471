#pragma once
// KittiSequence: a SemanticKITTI sequence folder (velodyne/*.bin, optional labels/*.label,
// poses.txt in the camera-0 frame converted with the folder's own calib.txt, times.txt).
// Every broken file is a KittiError naming the file and what is wrong.
#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "terragrid/point_cloud.hpp"
#include "terragrid/pose.hpp"

namespace terragrid {

class KittiError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class KittiSequence {
 public:
  // Indexes the folder (scans present, labels present) and reads calib/poses/times eagerly.
  explicit KittiSequence(const std::string& directory);

  const std::string& directory() const { return directory_; }
  // Scan numbers with a velodyne file, ascending.
  const std::vector<int>& scans() const { return scans_; }
  bool hasScan(int scan) const;
  bool hasLabels(int scan) const;

  // The scan's points (sensor frame). Size not a multiple of 16 → KittiError.
  PointCloud readScan(int scan) const;
  // Semantic class ids (lower 16 bits) per point; count ≠ expected_points → KittiError.
  std::vector<std::uint16_t> readLabels(int scan, std::size_t expected_points) const;
  // LiDAR pose in the world, T_world_velo = inv(Tr) · P_i · Tr; identity without poses.txt.
  Pose pose(int scan) const;
  // Timestamp in seconds (scan · 0.1 without times.txt).
  double time(int scan) const;
  bool hasPoses() const { return !poses_.empty(); }

  std::string scanPath(int scan) const;
  std::string labelPath(int scan) const;

 private:
  std::string directory_;
  std::vector<int> scans_;
  std::vector<bool> has_labels_;  // indexed by scan number
  std::vector<Pose> poses_;       // LiDAR poses, indexed by scan number
  std::vector<double> times_;
};

// Reads calib.txt's "Tr:" line as a 4×4 velodyne→camera-0 transform.
Pose readKittiCalibration(const std::string& path);
// Reads poses.txt (3×4 row-major per line). Throws KittiError on a malformed line.
std::vector<Pose> readKittiPoses(const std::string& path);

}  // namespace terragrid
