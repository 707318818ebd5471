#pragma once
// MapService: the server's state around the TerrainMapper — the bounded ingest queue and its
// thread (scans and resets are applied strictly in arrival order, one at a time), the posted
// poses, and the counters and timings behind /status and /metrics. No HTTP here.
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <future>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "terragrid/config.hpp"
#include "terragrid/pose_history.hpp"
#include "terragrid/store/map_keeper.hpp"
#include "terragrid/store/map_store.hpp"
#include "terragrid/terrain_mapper.hpp"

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

struct ScanOutcome {
  ScanResult result;
  std::vector<std::uint8_t> labels;
  double queue_wait_ms = 0.0;  // from submit to the start of processing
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

class MapService {
 public:
  // With a store, the map is kept in it (MapKeeper); throws store::StoreError when the store's
  // layout does not fit the configuration.
  explicit MapService(const Config& config, std::unique_ptr<store::MapStore> store = nullptr);
  ~MapService();  // stop()
  MapService(const MapService&) = delete;
  MapService& operator=(const MapService&) = delete;

  // Queues a scan; nothing when the ingest queue is full (or stopping).
  std::optional<std::future<ScanOutcome>> submitScan(PointCloud cloud, const Pose& pose);
  // Queues a map reset behind the scans already queued (their poses are already resolved) and
  // clears the posted poses at once; nothing when full. `wipe_store`: the store is emptied too
  // (else only the live window and octree start over).
  std::optional<std::future<void>> submitReset(bool wipe_store = false);
  // Finishes the queued work, stops the ingest thread, then writes the whole map to the store.
  void stop();

  // The store keeper (null without a store).
  store::MapKeeper* keeper() { return keeper_.get(); }

  // Poses by stamp (POST /poses) and the pose for a scan without one: at its stamp (interpolated
  // or nearest), or without a stamp the latest (its age then is the time since it was posted).
  void addPose(double stamp, const Pose& pose);
  std::optional<PoseLookup> lookupPose(std::optional<double> stamp) const;
  std::size_t poseCount() const;

  void countRejected() { rejected_.fetch_add(1); }
  // Time from the request's arrival to its labels being ready, for the histogram.
  void observeRequest(double ms);

  IngestStats stats() const;
  const TerrainMapper& mapper() const { return mapper_; }
  TerrainMapper& mapper() { return mapper_; }
  const Config& config() const { return config_; }

 private:
  struct Job {
    bool reset = false;
    bool wipe_store = false;
    PointCloud cloud;
    Pose pose = Pose::Identity();
    std::chrono::steady_clock::time_point submitted;
    std::promise<ScanOutcome> scan_done;
    std::promise<void> reset_done;
  };
  void run();
  void runScan(Job& job);

  Config config_;
  TerrainMapper mapper_;
  std::unique_ptr<store::MapStore> store_;
  std::unique_ptr<store::MapKeeper> keeper_;
  const std::chrono::steady_clock::time_point started_ = std::chrono::steady_clock::now();

  mutable std::mutex queue_mutex_;
  std::condition_variable queue_cv_;
  std::deque<Job> queue_;
  bool stopping_ = false;
  std::thread worker_;

  mutable std::mutex poses_mutex_;
  PoseHistory poses_;
  std::chrono::steady_clock::time_point latest_pose_posted_;  // when the latest stamp arrived

  std::atomic<std::uint64_t> rejected_{0};
  mutable std::mutex stats_mutex_;
  std::uint64_t scans_processed_ = 0;
  std::uint64_t points_processed_ = 0;
  std::optional<ScanResult> last_;
  std::deque<double> segmentation_ms_;                           // the last 101
  std::deque<std::chrono::steady_clock::time_point> completed_;  // the last 200
  double request_ms_last_ = 0.0;
  Histogram h_move_, h_rasterize_, h_patches_, h_interpolate_, h_classify_, h_segmentation_,
      h_mapper_, h_request_, h_queue_wait_;
};

}  // namespace terragrid::server
