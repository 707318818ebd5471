#pragma once
// GroundSegmenter: the GroundGrid algorithm (ALGORITHM 3) over a SlidingGrid it owns.
//
// process() takes one scan in the sensor frame with its sensor→map pose and, in this order:
// moves the grid to the vehicle (ALGORITHM 2), rasterizes the points with the below-ground
// outlier test (3.1), detects ground patches (3.2), interpolates the terrain in a spiral (3.3)
// and classifies every point (3.4). The labels come out one per input point, in input order.
// Results are the same for every thread count. After the first scan no memory is allocated
// unless a scan is larger than any before.
#include <cstdint>
#include <memory>
#include <optional>
#include <vector>

#include "terragrid/config.hpp"
#include "terragrid/map_link.hpp"
#include "terragrid/plane_arena.hpp"
#include "terragrid/point_cloud.hpp"
#include "terragrid/pose.hpp"
#include "terragrid/sliding_grid.hpp"

namespace terragrid {

class TerrainPatchFit;
class SeenLowBound;
struct SpiralGrid;
struct PointClassification;

// Wall time of the stages of the last scan, milliseconds.
struct SegmentationTiming {
  double move_ms = 0.0;
  double rasterize_ms = 0.0;
  // On more than one thread the patch step runs alongside the spiral: patches_ms is then the
  // terragrid mode's cone alone (0 in the groundgrid mode), interpolate_ms the two together.
  double patches_ms = 0.0;
  double interpolate_ms = 0.0;
  double classify_ms = 0.0;
  double total_ms = 0.0;
};

// Visits the stage times by name, in pipeline order, then the total as "segmentation".
template <typename Visit>
void forEachStage(const SegmentationTiming& t, Visit&& visit) {
  visit("move", t.move_ms);
  visit("rasterize", t.rasterize_ms);
  visit("patches", t.patches_ms);
  visit("interpolate", t.interpolate_ms);
  visit("classify", t.classify_ms);
  visit("segmentation", t.total_ms);
}

// Counts of the last scan.
struct SegmentationCounts {
  std::size_t points = 0;
  std::size_t ground = 0;
  std::size_t obstacle = 0;
  std::size_t outlier = 0;
  std::size_t unclassified = 0;
};

class GroundSegmenter {
 public:
  explicit GroundSegmenter(const Config& config);
  ~GroundSegmenter();
  GroundSegmenter(const GroundSegmenter&) = delete;
  GroundSegmenter& operator=(const GroundSegmenter&) = delete;

  // Labels `cloud` (sensor frame, or map frame for PointFrame::kMap) seen from `sensor_pose`
  // (sensor→map; for a map-frame cloud only its origin and the base plane it gives are used);
  // `labels` is resized to cloud.size() and filled with Label codes.
  void process(const PointCloud& cloud, const Pose& sensor_pose, std::vector<std::uint8_t>& labels);

  // Forgets the terrain: the next scan starts a new grid (on the fixed lattice, if one is set).
  void reset();

  // The store behind the window (nullptr: none, the default). With a link, cells entering the
  // window take the link's stored cell when it has one, and the cells leaving are collected for
  // it (departedCells()). Without one nothing changes (same labels, bit for bit).
  void setLink(MapLink* link) { link_ = link; }
  // A lattice every later placement of the grid snaps to (a store's; see TerrainLattice). Unset
  // (the default), the first placement defines the lattice and a reset forgets it.
  void setLattice(std::optional<TerrainLattice> lattice) { fixed_lattice_ = lattice; }
  const std::optional<TerrainLattice>& fixedLattice() const { return fixed_lattice_; }
  // The lattice of the current window: the fixed one, else the one of its first placement
  // (valid once the grid is placed).
  TerrainLattice lattice() const;
  // The cells that left the window in the last scan's move, with their values then (link only).
  std::vector<DepartedCell>& departedCells() { return departed_; }

  const SlidingGrid& grid() const { return grid_; }
  // The grid's persistent layers, as ids into grid().
  int heightLayer() const { return height_layer_; }
  int confidenceLayer() const { return confidence_layer_; }
  int obstacleLayer() const { return obstacle_layer_; }
  // 1 where a classified point fell since the cell entered the window, else 0.
  int observedLayer() const { return observed_layer_; }
  GridSnapshot snapshot() const;

  // The points of the last scan in the map frame (float, as classified), in input order; a
  // point that was not finite stays non-finite (its label is unclassified).
  const std::vector<Eigen::Vector3f>& mapPoints() const { return map_points_; }
  // The sensor origin of the last scan in the map frame.
  const Eigen::Vector3d& lastOrigin() const { return origin_; }

  const SegmentationTiming& lastTiming() const { return timing_; }
  const SegmentationCounts& lastCounts() const { return counts_; }
  std::uint64_t scansProcessed() const { return scans_; }
  const Config& config() const { return config_; }

  // Bytes held by the segmenter's state (grid, per-scan layers, tables, point buffers).
  std::size_t memoryBytes() const;

 private:
  struct Impl;
  void moveGrid(const Pose& sensor_pose);
  // `points_to_map`: the sensor pose, or the identity for a registered cloud (PointFrame::kMap).
  void rasterize(const PointCloud& cloud, const Pose& points_to_map);
  // with_spiral: the spiral runs alongside on the pool's threads (more than one).
  void detectGroundPatches(bool with_spiral, std::uint8_t* labels);
  void interpolateSpiral();
  void setSpiralCentre();
  SpiralGrid spiralGrid();
  void classify(std::vector<std::uint8_t>& labels);
  // On more threads, beside the spiral's last rings: the points whose cells are final.
  void classifyBesideSpiral(std::uint8_t* labels);
  PointClassification classificationInput();

  Config config_;
  Pose base_to_sensor_;  // the mount's inverse (sensor_mount.hpp): base pose = sensor pose · it
  // The large planes (grid layers, cell records and planes, per-point buffers) on 2 MiB pages
  // (plane_arena.hpp); declared before everything allocated in it.
  std::unique_ptr<PlaneArena> arena_;
  SlidingGrid grid_;
  int height_layer_ = -1;
  int confidence_layer_ = -1;
  int obstacle_layer_ = -1;
  int observed_layer_ = -1;
  std::unique_ptr<Impl> impl_;
  std::unique_ptr<TerrainPatchFit> terrain_;  // segmentation.mode "terragrid"; null: reference
  std::unique_ptr<SeenLowBound> seen_low_;    // terragrid: far heights below the points seen
  std::vector<Eigen::Vector3f> map_points_;
  Eigen::Vector3d origin_ = Eigen::Vector3d::Zero();
  Pose base_pose_ = Pose::Identity();
  SegmentationTiming timing_;
  SegmentationCounts counts_;
  std::uint64_t scans_ = 0;
  MapLink* link_ = nullptr;
  std::optional<TerrainLattice> fixed_lattice_;
  TerrainLattice lattice_;
  std::vector<DepartedCell> departed_;
  // The cells that entered in this scan's move (lattice index, grid offset) and what the link
  // had stored for them: asked in one call after the move (kept: no allocation per scan).
  std::vector<CellIndex> entering_cells_;
  std::vector<std::size_t> entering_offsets_;
  std::vector<TerrainCell> entering_stored_;
  std::vector<std::uint8_t> entering_found_;
};

}  // namespace terragrid
