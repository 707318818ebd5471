#include "terragrid/terrain_mapper.hpp"

#include <chrono>

#include "terragrid/wait_account.hpp"

namespace terragrid {
namespace {

using Clock = std::chrono::steady_clock;

std::shared_ptr<const TerrainView> emptyView(const Config& config) {
  auto view = std::make_shared<TerrainView>();
  view->grid.cells = config.gridCells();
  view->grid.resolution = config.grid.resolution_m;
  return view;
}

}  // namespace

TerrainMapper::TerrainMapper(const Config& config)
    : config_(config),
      segmenter_(config),
      octree_(std::make_shared<ObstacleOctree>(config.octree, config.octree.enabled)),
      terrain_(emptyView(config)) {
  // The live tree's origin follows the vehicle in steps that keep the store's regions whole.
  octree_->alignAnchor(config.store.region_size_m);
}

TerrainMapper::TerrainMapper(const Config& config, std::shared_ptr<ObstacleOctree> shared,
                             std::uint32_t source)
    : config_(config),
      segmenter_(config),
      octree_(std::move(shared)),
      owns_octree_(false),
      source_(source),
      terrain_(emptyView(config)) {}

TerrainMapper::~TerrainMapper() = default;

ScanResult TerrainMapper::process(const PointCloud& cloud, const Pose& sensor_pose,
                                  std::vector<std::uint8_t>& labels, const LabelsReady& on_labels) {
  const auto start = Clock::now();
  // The octree worker pauses while this scan is segmented and published, so that the segmenter
  // and the HTTP thread sending the labels have the cores (released also on an exception).
  struct HoldOff {
    ObstacleOctree& octree;
    explicit HoldOff(ObstacleOctree& o) : octree(o) { octree.holdOff(true); }
    ~HoldOff() { octree.holdOff(false); }
    HoldOff(const HoldOff&) = delete;
    HoldOff& operator=(const HoldOff&) = delete;
  } hold(*octree_);
  ScanResult result;
  const Eigen::Vector3d origin = sensor_pose.translation();
  if (last_origin_) {
    result.jump_m = (origin - *last_origin_).head<2>().norm();
    result.teleport = result.jump_m >= config_.gridCells() * config_.grid.resolution_m;
  }
  const std::optional<Eigen::Vector3d> from = last_origin_;
  last_origin_ = origin;
  segmenter_.process(cloud, sensor_pose, labels);
  result.scan = next_scan_++;
  if (result.teleport) {
    std::lock_guard lock(readers_mutex_);
    teleports_.count += 1;
    teleports_.last_scan = result.scan;
    teleports_.last_jump_m = result.jump_m;
    teleports_.last_from = *from;
    teleports_.last_to = origin;
  }
  result.counts = segmenter_.lastCounts();
  result.timing = segmenter_.lastTiming();
  result.total_ms = std::chrono::duration<double, std::milli>(Clock::now() - start).count();
  if (on_labels) on_labels(result, labels);
  if (link_) {
    if (!segmenter_.fixedLattice()) segmenter_.setLattice(segmenter_.lattice());
    link_->cellsLeft(segmenter_.departedCells(), result.scan, segmenter_.grid().position());
  }

  // Step 4: everything readers and the octree need, after the caller has its labels.
  auto scan = std::make_shared<LabelledScan>();
  scan->sequence = result.scan;
  scan->origin = segmenter_.lastOrigin();
  scan->points = segmenter_.mapPoints();
  scan->labels = labels;
  scan->source = source_;
  if (config_.octree.enabled) octree_->submit(scan);
  const Eigen::Vector3d sensor = scan->origin;
  publish(std::move(scan));
  if (link_) link_->scanPublished(result.scan, sensor);
  return result;
}

void TerrainMapper::publish(std::shared_ptr<const LabelledScan> scan) {
  auto view = std::make_shared<TerrainView>();
  view->grid = segmenter_.snapshot();
  view->lattice = segmenter_.lattice();
  const Eigen::Vector3d origin = scan->origin;
  const std::size_t memory = segmenter_.memoryBytes();
  std::lock_guard lock(readers_mutex_);
  segmenter_memory_ = memory;
  terrain_ = std::move(view);
  last_scan_ = std::move(scan);
  path_.push_back(origin);
  while (path_.size() > kPathCapacity) path_.pop_front();
}

void TerrainMapper::setLink(MapLink* link) {
  link_ = link;
  segmenter_.setLink(link);
}

void TerrainMapper::reset(bool forget_lattice) {
  last_origin_.reset();
  segmenter_.reset();
  if (forget_lattice) segmenter_.setLattice(std::nullopt);
  if (owns_octree_) octree_->reset();
  std::lock_guard lock(readers_mutex_);
  terrain_ = emptyView(config_);
  last_scan_.reset();
  path_.clear();
}

std::shared_ptr<const TerrainView> TerrainMapper::terrain() const {
  TimedLock lock(readers_mutex_, "live_view");
  return terrain_;
}

std::shared_ptr<const LabelledScan> TerrainMapper::lastScan() const {
  std::lock_guard lock(readers_mutex_);
  return last_scan_;
}

std::vector<Eigen::Vector3d> TerrainMapper::path() const {
  std::lock_guard lock(readers_mutex_);
  return {path_.begin(), path_.end()};
}

std::optional<Eigen::Vector3d> TerrainMapper::vehicle() const {
  std::lock_guard lock(readers_mutex_);
  if (path_.empty()) return std::nullopt;
  return path_.back();
}

TeleportStats TerrainMapper::teleports() const {
  std::lock_guard lock(readers_mutex_);
  return teleports_;
}

std::size_t TerrainMapper::segmenterMemoryBytes() const {
  std::lock_guard lock(readers_mutex_);
  return segmenter_memory_;
}

}  // namespace terragrid
