#pragma once
// MapService: the server's state around the TerrainMappers — the vehicles (the default one and
// the named ones of `vehicle=`, each with its own mapper and posted poses, all on one obstacle
// map and store), the bounded ingest queue and its thread (scans and resets are applied strictly
// in arrival order, one at a time, whatever the vehicle), and the counters and timings behind
// /status and /metrics. No HTTP here.
#include <array>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <future>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "ingest_queue.hpp"
#include "scan_request_timing.hpp"
#include "terragrid/config.hpp"
#include "terragrid/pose_history.hpp"
#include "terragrid/store/map_keeper.hpp"
#include "terragrid/store/map_store.hpp"
#include "terragrid/terrain_mapper.hpp"
#include "vehicle.hpp"

namespace terragrid::server {

// Cumulative Prometheus histogram (seconds).
class Histogram {
 public:
  Histogram();
  void observe(double seconds);
  // Lines for `name` with an optional label ("stage=\"x\""), without HELP/TYPE.
  std::string render(const std::string& name, const std::string& label) const;

 private:
  std::vector<double> bounds_;
  std::vector<std::uint64_t> counts_;  // per bucket, not cumulative
  std::uint64_t count_ = 0;
  double sum_ = 0.0;
};

// What /status and /metrics show about ingest, copied under one lock.
struct IngestStats {
  std::uint64_t scans_processed = 0;
  std::uint64_t points_processed = 0;
  std::uint64_t scans_rejected = 0;
  std::size_t queue_depth = 0;
  std::size_t queue_capacity = 0;
  double scans_per_second = 0.0;
  std::optional<ScanResult> last;
  double segmentation_median_ms = 0.0;
  double request_ms_last = 0.0;
  double uptime_s = 0.0;
  std::string histograms;  // rendered Prometheus lines of the stage histograms
};

// A scan or pose for a new vehicle past fleet.max_vehicles (the request changes nothing).
struct FleetFull : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// A scan of a vehicle that already holds its share of the ingest queue (fleet.vehicle_queue_scans
// scans queued or being segmented): refused so that it cannot starve the other vehicles.
struct VehicleQueueFull : std::runtime_error {
  using std::runtime_error::runtime_error;
};

class MapService {
 public:
  // With a store, the map is kept in it (MapKeeper); throws store::StoreError when the store's
  // layout does not fit the configuration.
  explicit MapService(const Config& config, std::unique_ptr<store::MapStore> store = nullptr);
  ~MapService();  // stop()
  MapService(const MapService&) = delete;
  MapService& operator=(const MapService&) = delete;

  // Queues a scan of `vehicle` (nullopt: the default one; a new ID is added, or FleetFull past
  // fleet.max_vehicles). Fair between vehicles (IngestQueue takes turns): a vehicle holding
  // fleet.vehicle_queue_scans scans is refused (VehicleQueueFull); one holding none is always
  // taken, so the queue holds at most server.ingest_queue_capacity plus one scan per vehicle;
  // nothing (the queue is full and the vehicle holds a scan, or stopping) otherwise.
  // The ingest thread reads `cloud` until the future is ready and writes the scan's labels into
  // `labels_out` (when not null) before it: the caller keeps both until then.
  std::optional<std::future<ScanOutcome>> submitScan(
      const PointCloud& cloud, const Pose& pose, const std::optional<std::string>& vehicle = {},
      std::vector<std::uint8_t>* labels_out = nullptr);
  // Queues a map reset behind the scans already queued (their poses are already resolved) and
  // clears the posted poses of every vehicle at once; nothing when full. Every vehicle's window,
  // path and last scan start over (the vehicles stay). `wipe_store`: the store is emptied too
  // (else only the live windows and octree start over).
  std::optional<std::future<void>> submitReset(bool wipe_store = false);
  // Finishes the queued work, stops the ingest thread, then writes the whole map to the store.
  void stop();

  // The store keeper (null without a store).
  store::MapKeeper* keeper() { return keeper_.get(); }
  // The occupied obstacle leaves (x, y, z, edge per leaf, map frame) whose centre is in [min, max]
  // (infinite: the whole map): the live tree and, with a store, every stored region, merged as
  // the .ot of the box is (live voxels win); at most max_voxels (0: all), evenly thinned. No store
  // and no box: the live tree's leaves as ObstacleOctree::occupiedVoxels lists them. Throws
  // std::length_error for a box the .ot refuses (mapped regions wider than one file holds).
  std::vector<float> obstacleVoxels(const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                    std::size_t max_voxels);
  // The version of everything an obstacle map download (.bt, .ot) reads: the live octree's
  // (ObstacleOctree::mapVersion) and, with a store, the keeper's regions and commits
  // (MapKeeper::obstacleVersion). Read it before a download is written: the same version later
  // means the same bytes. nullopt when it cannot say so: a shared store (PostgreSQL, several
  // servers) changes under it with other servers' commits, which it does not count.
  std::optional<std::array<std::uint64_t, 2>> obstacleMapVersion();

  // Poses by stamp (POST /poses) and the pose for a scan without one: at its stamp (interpolated
  // or nearest), or without a stamp the latest (its age then is the time since it was posted).
  // With `vehicle`, that vehicle's (addPose adds a new ID, or FleetFull; lookupPose: nothing
  // for an unknown one). addPose returns the vehicle's pose count.
  std::size_t addPose(double stamp, const Pose& pose,
                      const std::optional<std::string>& vehicle = {});
  std::optional<PoseLookup> lookupPose(std::optional<double> stamp,
                                       const std::optional<std::string>& vehicle = {}) const;
  std::size_t poseCount() const;

  // The vehicle `id` (nullopt: the default one); null when there is none of that ID.
  std::shared_ptr<Vehicle> findVehicle(const std::optional<std::string>& id) const;
  // Every vehicle: the default one first, then by ID.
  std::vector<std::shared_ptr<Vehicle>> vehicles() const;
  // The live windows of the vehicles that have one (initialized), in vehicles() order, when a
  // named vehicle has one; else none (the default vehicle alone: reads as before vehicles).
  std::vector<std::shared_ptr<const TerrainView>> fleetWindows() const;
  struct FleetCounts {
    std::uint64_t refused = 0;     // scans and poses refused past fleet.max_vehicles
    std::uint64_t freed = 0;       // vehicles freed after fleet.vehicle_idle_timeout_s
    std::uint64_t over_share = 0;  // scans refused past fleet.vehicle_queue_scans (all vehicles)
  };
  FleetCounts fleetCounts() const;

  void countRejected() { rejected_.fetch_add(1); }
  // Time from the request's arrival to its labels being ready, for the histogram.
  void observeRequest(double ms);
  // A POST /scans' stages on the HTTP thread (read_body, decode, handoff, answer; the ingest
  // thread's own are observed where they happen), and the answer's write once it is written.
  void observeScanRequest(const ScanRequestStages& stages);
  void observeAnswerWrite(double ms);

  IngestStats stats() const;
  // The default vehicle's mapper (its octree is every vehicle's).
  const TerrainMapper& mapper() const { return default_->mapper(); }
  TerrainMapper& mapper() { return default_->mapper(); }
  const Config& config() const { return config_; }

 private:
  void run();
  void runScan(IngestJob& job, std::uint64_t queue_wait_scans);
  // Under fleet_mutex_: the named vehicle `id`, added when new (FleetFull past the cap).
  std::shared_ptr<Vehicle> vehicleFor(const std::string& id);
  // Ingest thread: frees the named vehicles idle past fleet.vehicle_idle_timeout_s.
  void freeIdleVehicles();
  // Ingest thread: with a store every vehicle's grid snaps to one lattice (the first fixed one).
  void shareLattice(Vehicle& vehicle);

  Config config_;
  std::shared_ptr<Vehicle> default_;
  std::unique_ptr<store::MapStore> store_;
  std::unique_ptr<store::MapKeeper> keeper_;
  const std::chrono::steady_clock::time_point started_ = std::chrono::steady_clock::now();

  mutable std::mutex queue_mutex_;
  std::condition_variable queue_cv_;
  IngestQueue queue_;
  std::uint64_t scans_started_ = 0;  // by the ingest thread (queue_wait_scans)
  std::uint64_t over_share_ = 0;
  bool stopping_ = false;
  std::thread worker_;

  // The named vehicles; lock order fleet_mutex_ → queue_mutex_.
  mutable std::mutex fleet_mutex_;
  std::map<std::string, std::shared_ptr<Vehicle>> named_;
  std::uint32_t next_source_ = 1;
  std::uint64_t fleet_refused_ = 0, fleet_freed_ = 0;
  std::chrono::steady_clock::time_point last_idle_check_ = std::chrono::steady_clock::now();

  std::atomic<std::uint64_t> rejected_{0};
  mutable std::mutex stats_mutex_;
  std::uint64_t scans_processed_ = 0;
  std::uint64_t points_processed_ = 0;
  std::optional<ScanResult> last_;
  std::deque<double> segmentation_ms_;                           // the last 101
  std::deque<std::chrono::steady_clock::time_point> completed_;  // the last 200
  double request_ms_last_ = 0.0;
  Histogram h_move_, h_rasterize_, h_patches_, h_interpolate_, h_classify_, h_segmentation_,
      h_mapper_, h_request_, h_queue_wait_, h_prepare_, h_read_body_, h_decode_, h_handoff_,
      h_answer_, h_write_;
};

}  // namespace terragrid::server
