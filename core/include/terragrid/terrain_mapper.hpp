#pragma once
// TerrainMapper: the whole map behind the server (ARCHITECTURE "Data flow"). It owns the
// GroundSegmenter (which owns the SlidingGrid) and the ObstacleOctree and processes scans one at
// a time, in the order process() is called (the grid is a temporal filter; call it from one
// thread). Per scan:
//   1–2. segment (the segmenter moves the grid, rasterizes, detects patches, interpolates,
//        classifies);
//   3.   hand the labels to the caller (on_labels) — nothing below delays them;
//   4.   queue the labelled map-frame points for the octree worker, then publish the readers'
//        copies: the terrain view, the last scan, the path.
// Readers (any thread) get immutable shared copies: they never see a half-updated state and never
// block ingest.
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <vector>

#include "terragrid/config.hpp"
#include "terragrid/ground_segmenter.hpp"
#include "terragrid/map_link.hpp"
#include "terragrid/obstacle_octree.hpp"
#include "terragrid/point_cloud.hpp"
#include "terragrid/pose.hpp"
#include "terragrid/sliding_grid.hpp"
#include "terragrid/tile_renderer.hpp"

namespace terragrid {

struct ScanResult {
  std::uint64_t scan = 0;  // 0-based sequence number since start (not reset by reset())
  SegmentationCounts counts;
  SegmentationTiming timing;  // the segmenter's stages
  double total_ms = 0.0;      // process() up to the labels
  // The sensor moved (horizontally) at least one grid side since the previous scan: the grid was
  // re-seated (every cell entered anew) and the octree's rolling window will drop what is
  // farther than keep_radius_m from here. Reported, never an error.
  bool teleport = false;
  double jump_m = 0.0;  // horizontal distance from the previous scan's sensor position
};

// Teleports since start (not reset by reset()), for /status.
struct TeleportStats {
  std::uint64_t count = 0;
  std::uint64_t last_scan = 0;
  double last_jump_m = 0.0;
  Eigen::Vector3d last_from = Eigen::Vector3d::Zero();
  Eigen::Vector3d last_to = Eigen::Vector3d::Zero();
};

class TerrainMapper {
 public:
  static constexpr std::size_t kPathCapacity = 10000;

  explicit TerrainMapper(const Config& config);
  // One vehicle of several on one obstacle map: its own grid, segmenter and path, the octree
  // `shared` with the others (its scans go in tagged with `source`, see LabelledScan). reset()
  // then leaves the shared octree alone.
  TerrainMapper(const Config& config, std::shared_ptr<ObstacleOctree> shared, std::uint32_t source);
  ~TerrainMapper();
  TerrainMapper(const TerrainMapper&) = delete;
  TerrainMapper& operator=(const TerrainMapper&) = delete;

  using LabelsReady = std::function<void(const ScanResult&, const std::vector<std::uint8_t>&)>;
  // Labels `cloud` (sensor frame) seen from `sensor_pose` (sensor→map). `on_labels` is called as
  // soon as the labels exist, before the octree and reader copies are updated; `cloud` is not
  // read from then on (the server's request owns it and reuses it once it has its labels).
  ScanResult process(const PointCloud& cloud, const Pose& sensor_pose,
                     std::vector<std::uint8_t>& labels, const LabelsReady& on_labels = {});

  // Starts over: empty grid, octree, path and last scan (the scan numbers keep counting). The
  // lattice stays fixed unless `forget_lattice` (the store behind it was wiped too).
  void reset(bool forget_lattice = true);

  // The store behind the live map (see MapLink; nullptr: none). Set before the first scan; with a
  // link the lattice of the first placement becomes fixed (later windows snap to it).
  void setLink(MapLink* link);
  // A stored map's lattice (before the first scan).
  void setLattice(const TerrainLattice& lattice) { segmenter_.setLattice(lattice); }
  // The lattice later windows snap to, once fixed (ingest thread only).
  const std::optional<TerrainLattice>& fixedLattice() const { return segmenter_.fixedLattice(); }

  // Reader copies (thread-safe, never null).
  std::shared_ptr<const TerrainView> terrain() const;
  std::shared_ptr<const LabelledScan> lastScan() const;  // null before any scan
  std::vector<Eigen::Vector3d> path() const;
  std::optional<Eigen::Vector3d> vehicle() const;

  ObstacleOctree& octree() { return *octree_; }
  // The octree to share with further vehicles (see the second constructor).
  std::shared_ptr<ObstacleOctree> sharedOctree() { return octree_; }
  const ObstacleOctree& octree() const { return *octree_; }
  const Config& config() const { return config_; }
  std::size_t segmenterMemoryBytes() const;
  TeleportStats teleports() const;

 private:
  void publish(std::shared_ptr<const LabelledScan> scan);

  Config config_;
  GroundSegmenter segmenter_;
  MapLink* link_ = nullptr;
  std::shared_ptr<ObstacleOctree> octree_;
  bool owns_octree_ = true;  // false: shared with other vehicles (reset() leaves it)
  std::uint32_t source_ = 0;
  std::uint64_t next_scan_ = 0;
  std::optional<Eigen::Vector3d> last_origin_;  // of the previous scan (ingest thread only)

  mutable std::mutex readers_mutex_;
  std::shared_ptr<const TerrainView> terrain_;
  std::shared_ptr<const LabelledScan> last_scan_;
  std::deque<Eigen::Vector3d> path_;
  std::size_t segmenter_memory_ = 0;
  TeleportStats teleports_;
};

}  // namespace terragrid
