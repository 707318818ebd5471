#include "map_service.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <sstream>
#ifdef __linux__
#include <pthread.h>
#endif

#include "server_log.hpp"
#include "terragrid/activity_spans.hpp"
#include "terragrid/background_thread.hpp"
#include "terragrid/wait_account.hpp"

namespace terragrid::server {
namespace {

using Clock = std::chrono::steady_clock;

double msBetween(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

}  // namespace

Histogram::Histogram()
    : bounds_{0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0},
      counts_(bounds_.size() + 1, 0) {}

void Histogram::observe(double seconds) {
  const auto it = std::lower_bound(bounds_.begin(), bounds_.end(), seconds);
  counts_[static_cast<std::size_t>(it - bounds_.begin())] += 1;
  count_ += 1;
  sum_ += seconds;
}

std::string Histogram::render(const std::string& name, const std::string& label) const {
  std::ostringstream out;
  const std::string sep = label.empty() ? "" : ",";
  std::uint64_t cumulative = 0;
  for (std::size_t i = 0; i < bounds_.size(); ++i) {
    cumulative += counts_[i];
    out << name << "_bucket{" << label << sep << "le=\"" << bounds_[i] << "\"} " << cumulative
        << "\n";
  }
  out << name << "_bucket{" << label << sep << "le=\"+Inf\"} " << count_ << "\n";
  const std::string braces = label.empty() ? "" : "{" + label + "}";
  out << name << "_sum" << braces << " " << sum_ << "\n";
  out << name << "_count" << braces << " " << count_ << "\n";
  return out.str();
}

MapService::MapService(const Config& config, std::unique_ptr<store::MapStore> store)
    : config_(config),
      default_(
          std::make_shared<Vehicle>(kDefaultVehicleId, 0, std::make_unique<TerrainMapper>(config))),
      store_(std::move(store)) {
  if (store_) {
    store::KeeperOptions o;
    o.chunk_cells = config.store.chunk_cells;
    o.region_size_m = config.store.region_size_m;
    o.checkpoint_interval_s = config.store.checkpoint_interval_s;
    o.prefetch_margin_m = config.store.prefetch_margin_m;
    o.max_backlog_chunks = static_cast<std::size_t>(config.store.max_backlog_chunks);
    o.keeper_nice = config.store.keeper_nice;
    keeper_ = std::make_unique<store::MapKeeper>(*store_, default_->mapper(), o);
  }
  worker_ = std::thread([this] {
#ifdef __linux__
    pthread_setname_np(pthread_self(), "ingest");  // bench_server's CPU per thread
#endif
    run();
  });
  // The slice the background threads ask for (background_thread.hpp); this thread's own slice
  // says whether the kernel takes a thread's request (0 before Linux 6.12).
  const std::uint64_t own = threadSliceNs();
  ServerLog::line(
      LogLevel::kInfo,
      "background threads (octree-worker, map-keeper) ask for a " +
          std::to_string(kBackgroundSliceNs / 1'000'000) + " ms slice" +
          (own > 0 ? " (the others keep this kernel's " +
                         std::to_string(static_cast<double>(own) / 1e6).substr(0, 4) + " ms)"
                   : " (this kernel ignores it)"));
}

MapService::~MapService() { stop(); }

std::optional<std::array<std::uint64_t, 2>> MapService::obstacleMapVersion() {
  // Each is raised after its own change: a change either is done before its number is read here
  // (the download that follows sees it) or raises the number later.
  const std::uint64_t regions = keeper_ ? keeper_->obstacleVersion() : 0;
  if (keeper_ && keeper_->store().shared()) return std::nullopt;
  return std::array<std::uint64_t, 2>{mapper().octree().mapVersion(), regions};
}

std::shared_ptr<Vehicle> MapService::vehicleFor(const std::string& id) {
  if (const auto it = named_.find(id); it != named_.end()) return it->second;
  if (named_.size() >= static_cast<std::size_t>(std::max(config_.fleet.max_vehicles, 0))) {
    fleet_refused_ += 1;
    throw FleetFull("the server has " + std::to_string(named_.size()) +
                    " vehicles besides the default one, fleet.max_vehicles = " +
                    std::to_string(config_.fleet.max_vehicles) + ": vehicle '" + id +
                    "' is not added (retry after an idle vehicle is freed, fleet."
                    "vehicle_idle_timeout_s = " +
                    std::to_string(config_.fleet.vehicle_idle_timeout_s) + " s)");
  }
  // Its own grid and segmenter; the default vehicle's octree, which is every vehicle's.
  auto mapper =
      std::make_unique<TerrainMapper>(config_, default_->mapper().sharedOctree(), next_source_);
  auto vehicle = std::make_shared<Vehicle>(id, next_source_++, std::move(mapper));
  if (keeper_) keeper_->attach(vehicle->mapper(), id);
  named_.emplace(id, vehicle);
  if (ServerLog::enabled(LogLevel::kInfo))
    ServerLog::line(LogLevel::kInfo, "vehicle " + id + " added (" + std::to_string(named_.size()) +
                                         " named vehicles)");
  return vehicle;
}

std::optional<std::future<ScanOutcome>> MapService::submitScan(
    const PointCloud& cloud, const Pose& pose, const std::optional<std::string>& vehicle_id,
    std::vector<std::uint8_t>* labels_out) {
  std::unique_lock fleet(fleet_mutex_);
  std::unique_lock lock(queue_mutex_);
  const std::size_t capacity =
      static_cast<std::size_t>(std::max(config_.server.ingest_queue_capacity, 1));
  if (stopping_) return std::nullopt;
  std::shared_ptr<Vehicle> vehicle = vehicle_id ? vehicleFor(*vehicle_id) : default_;
  // Its share first, so a vehicle holding none is taken even when others filled the queue.
  const std::size_t held = vehicle->queued.load();
  if (held > 0 && queue_.size() >= capacity) return std::nullopt;
  const std::size_t share =
      static_cast<std::size_t>(std::max(config_.fleet.vehicle_queue_scans, 1));
  if (held >= share) {
    vehicle->refused.fetch_add(1);
    over_share_ += 1;
    throw VehicleQueueFull("vehicle '" + vehicle->id() + "' has " + std::to_string(held) +
                           " scans queued or being segmented, its share of the ingest queue "
                           "(fleet.vehicle_queue_scans = " +
                           std::to_string(share) + "); retry after one is answered");
  }
  vehicle->touch();
  vehicle->queued.fetch_add(1);
  fleet.unlock();  // counted: an idle vehicle is not freed with this scan queued
  IngestJob job;
  job.vehicle = std::move(vehicle);
  job.cloud = &cloud;
  job.points = cloud.size();
  job.labels_out = labels_out;
  job.pose = pose;
  job.submitted = Clock::now();
  job.started_before = scans_started_;
  auto future = job.scan_done.get_future();
  queue_.push(std::move(job));
  lock.unlock();
  queue_cv_.notify_one();
  return future;
}

std::optional<std::future<void>> MapService::submitReset(bool wipe_store) {
  const auto all = vehicles();  // before queue_mutex_ (lock order)
  std::unique_lock lock(queue_mutex_);
  const std::size_t capacity =
      static_cast<std::size_t>(std::max(config_.server.ingest_queue_capacity, 1));
  if (stopping_ || queue_.size() >= capacity) return std::nullopt;
  for (const auto& vehicle : all) vehicle->clearPoses();
  IngestJob job;
  job.reset = true;
  job.wipe_store = wipe_store;
  job.submitted = Clock::now();
  auto future = job.reset_done.get_future();
  queue_.push(std::move(job));
  lock.unlock();
  queue_cv_.notify_one();
  return future;
}

void MapService::stop() {
  {
    std::lock_guard lock(queue_mutex_);
    if (stopping_ && !worker_.joinable()) return;
    stopping_ = true;
  }
  queue_cv_.notify_all();
  if (worker_.joinable()) worker_.join();
  if (keeper_) {
    // The scans the octree has not applied yet are answered scans: their obstacles go into the
    // last checkpoint too (else a stop with the octree behind loses them from the store).
    default_->mapper().octree().waitIdle();
    keeper_->stop();  // the last checkpoint: everything up to the last scan
  }
}

void MapService::run() {
  for (;;) {
    IngestJob job;
    std::uint64_t queue_wait_scans = 0;
    {
      std::unique_lock lock(queue_mutex_);
      // Woken at least once a second to free idle vehicles.
      queue_cv_.wait_for(lock, std::chrono::seconds(1),
                         [&] { return stopping_ || !queue_.empty(); });
      if (queue_.empty()) {
        if (stopping_) return;  // stopping, and everything queued is done
        lock.unlock();
        freeIdleVehicles();
        continue;
      }
      job = queue_.pop();
      if (!job.reset) queue_wait_scans = scans_started_++ - job.started_before;
    }
    freeIdleVehicles();
    if (job.reset) {
      try {
        // Every vehicle starts over; the named ones keep their IDs (and links to the store).
        std::vector<std::shared_ptr<Vehicle>> named;
        {
          std::lock_guard fleet(fleet_mutex_);
          for (const auto& [id, v] : named_) named.push_back(v);
        }
        auto reset_live = [&] {
          default_->mapper().reset(job.wipe_store || !keeper_);
          for (const auto& v : named) {
            if (keeper_) keeper_->detach(v->mapper(), false);
            v->mapper().reset(true);
          }
        };
        if (keeper_) {
          keeper_->onReset(job.wipe_store, reset_live);
          // After the keeper forgot a wiped store's layout: they take the lattice anew.
          for (const auto& v : named) keeper_->attach(v->mapper(), v->id());
        } else {
          reset_live();
        }
        job.reset_done.set_value();
      } catch (...) {
        job.reset_done.set_exception(std::current_exception());
      }
      continue;
    }
    runScan(job, queue_wait_scans);
  }
}

void MapService::shareLattice(Vehicle& vehicle) {
  if (!keeper_ || vehicle.mapper().fixedLattice()) return;
  std::optional<TerrainLattice> lattice = default_->mapper().fixedLattice();
  if (!lattice) {
    std::lock_guard fleet(fleet_mutex_);
    for (const auto& [id, v] : named_) {
      if (v.get() == &vehicle || !v->mapper().fixedLattice()) continue;
      lattice = v->mapper().fixedLattice();
      break;
    }
  }
  if (lattice) vehicle.mapper().setLattice(*lattice);
}

void MapService::freeIdleVehicles() {
  const double timeout = config_.fleet.vehicle_idle_timeout_s;
  const auto now = Clock::now();
  if (timeout <= 0.0 || now - last_idle_check_ < std::chrono::seconds(1)) return;
  last_idle_check_ = now;
  std::vector<std::shared_ptr<Vehicle>> idle;
  {
    std::lock_guard fleet(fleet_mutex_);
    for (auto it = named_.begin(); it != named_.end();) {
      // None queued: a scan being submitted holds fleet_mutex_ until it is counted.
      if (it->second->queued.load() == 0 && it->second->idleSeconds() > timeout) {
        idle.push_back(it->second);
        it = named_.erase(it);
        fleet_freed_ += 1;
      } else {
        ++it;
      }
    }
  }
  for (const auto& v : idle) {
    if (keeper_) keeper_->detach(v->mapper(), true);  // its window into the store
    mapper().octree().forgetSource(v->source());
    if (ServerLog::enabled(LogLevel::kInfo))
      ServerLog::line(LogLevel::kInfo, "vehicle " + v->id() + " freed after " +
                                           std::to_string(v->idleSeconds()) + " s idle");
  }
}

void MapService::runScan(IngestJob& job, std::uint64_t queue_wait_scans) {
  const auto start = Clock::now();
  std::vector<std::uint8_t> labels;
  bool answered = false;
  double prepare_ms = 0.0;
  Vehicle& vehicle = *job.vehicle;
  shareLattice(vehicle);
  try {
    const ActivitySpan busy(Activity::kIngest);
    const ScanResult result = vehicle.mapper().process(
        *job.cloud, job.pose, labels, [&](const ScanResult& r, const std::vector<std::uint8_t>& l) {
          ScanOutcome outcome;
          outcome.result = r;
          // Into the waiting request's own buffer: it keeps its capacity and address from one
          // request to the next (a fresh allocation per scan cost ~0.2 ms more in the answer's
          // send(): docs/benchmarks.md, eleventh session, `post`).
          if (job.labels_out) job.labels_out->assign(l.begin(), l.end());
          outcome.queue_wait_ms = msBetween(job.submitted, start);
          outcome.queue_wait_scans = queue_wait_scans;
          outcome.labels_ready = Clock::now();
          outcome.prepare_ms =
              std::max(0.0, msBetween(start, outcome.labels_ready) - r.timing.total_ms);
          prepare_ms = outcome.prepare_ms;
          // Answered: it no longer counts against the vehicle's share of the queue.
          vehicle.queued.fetch_sub(1);
          answered = true;
          job.scan_done.set_value(std::move(outcome));
        });
    const SegmentationTiming& t = result.timing;
    vehicle.scans.fetch_add(1);
    vehicle.points.fetch_add(job.points);
    std::lock_guard lock(stats_mutex_);
    scans_processed_ += 1;
    points_processed_ += job.points;
    last_ = result;
    segmentation_ms_.push_back(t.total_ms);
    while (segmentation_ms_.size() > 101) segmentation_ms_.pop_front();
    completed_.push_back(Clock::now());
    while (completed_.size() > 200) completed_.pop_front();
    h_move_.observe(t.move_ms / 1e3);
    h_rasterize_.observe(t.rasterize_ms / 1e3);
    h_patches_.observe(t.patches_ms / 1e3);
    h_interpolate_.observe(t.interpolate_ms / 1e3);
    h_classify_.observe(t.classify_ms / 1e3);
    h_segmentation_.observe(t.total_ms / 1e3);
    h_mapper_.observe(msBetween(start, Clock::now()) / 1e3);
    h_queue_wait_.observe(msBetween(job.submitted, start) / 1e3);
    h_prepare_.observe(prepare_ms / 1e3);
    if (ServerLog::enabled(LogLevel::kInfo)) {
      char line[256];
      std::snprintf(line, sizeof(line),
                    "scan %llu: %zu points, %zu ground, %zu obstacle, %zu outlier, "
                    "%zu unclassified; segmentation %.1f ms, queue wait %.1f ms, mapper %.1f ms",
                    static_cast<unsigned long long>(result.scan), job.points, result.counts.ground,
                    result.counts.obstacle, result.counts.outlier, result.counts.unclassified,
                    t.total_ms, msBetween(job.submitted, start), msBetween(start, Clock::now()));
      ServerLog::line(LogLevel::kInfo, line);
    }
  } catch (...) {
    if (!answered) {
      vehicle.queued.fetch_sub(1);
      job.scan_done.set_exception(std::current_exception());
    }
  }
}

void MapService::observeRequest(double ms) {
  std::lock_guard lock(stats_mutex_);
  request_ms_last_ = ms;
  h_request_.observe(ms / 1e3);
}

void MapService::observeScanRequest(const ScanRequestStages& stages) {
  std::lock_guard lock(stats_mutex_);
  h_read_body_.observe(stages.read_body_ms / 1e3);
  h_decode_.observe(stages.decode_ms / 1e3);
  h_handoff_.observe(stages.handoff_ms / 1e3);
  h_answer_.observe(stages.answer_ms / 1e3);
}

void MapService::observeAnswerWrite(double ms) {
  std::lock_guard lock(stats_mutex_);
  h_write_.observe(ms / 1e3);
}

std::size_t MapService::addPose(double stamp, const Pose& pose,
                                const std::optional<std::string>& vehicle_id) {
  if (!vehicle_id) {
    default_->touch();
    default_->addPose(stamp, pose);
    return default_->poseCount();
  }
  // Under the fleet lock: an idle vehicle is not freed between its lookup and this pose.
  std::lock_guard fleet(fleet_mutex_);
  const std::shared_ptr<Vehicle> vehicle = vehicleFor(*vehicle_id);
  vehicle->touch();
  vehicle->addPose(stamp, pose);
  return vehicle->poseCount();
}

std::optional<PoseLookup> MapService::lookupPose(std::optional<double> stamp,
                                                 const std::optional<std::string>& vehicle) const {
  const auto v = findVehicle(vehicle);
  if (!v) return std::nullopt;
  return v->lookupPose(stamp);
}

std::size_t MapService::poseCount() const { return default_->poseCount(); }

std::shared_ptr<Vehicle> MapService::findVehicle(const std::optional<std::string>& id) const {
  if (!id) return default_;
  std::lock_guard fleet(fleet_mutex_);
  const auto it = named_.find(*id);
  return it == named_.end() ? nullptr : it->second;
}

std::vector<std::shared_ptr<Vehicle>> MapService::vehicles() const {
  std::vector<std::shared_ptr<Vehicle>> out{default_};
  TimedLock fleet(fleet_mutex_, "service_fleet");
  for (const auto& [id, v] : named_) out.push_back(v);
  return out;
}

std::vector<float> MapService::obstacleVoxels(const Eigen::Vector3d& min,
                                              const Eigen::Vector3d& max, std::size_t max_voxels) {
  const ObstacleOctree& octree = mapper().octree();
  if (keeper_) return keeper_->octreeVoxels(min, max, max_voxels);
  if (!min.allFinite() || !max.allFinite()) return octree.occupiedVoxels(max_voxels);
  return octree.mapVoxels({}, config_.store.region_size_m, min, max, max_voxels,
                          octree.liveMayMeet(min, max));
}

std::vector<std::shared_ptr<const TerrainView>> MapService::fleetWindows() const {
  std::vector<std::shared_ptr<const TerrainView>> out;
  bool named = false;
  for (const auto& v : vehicles()) {
    auto view = v->mapper().terrain();
    if (!view->grid.initialized) continue;
    named = named || v != default_;
    out.push_back(std::move(view));
  }
  if (!named) out.clear();
  return out;
}

MapService::FleetCounts MapService::fleetCounts() const {
  std::uint64_t over_share = 0;
  {
    std::lock_guard lock(queue_mutex_);
    over_share = over_share_;
  }
  std::lock_guard fleet(fleet_mutex_);
  return {fleet_refused_, fleet_freed_, over_share};
}

IngestStats MapService::stats() const {
  IngestStats s;
  {
    std::lock_guard lock(queue_mutex_);
    s.queue_depth = queue_.size();
  }
  s.queue_capacity = static_cast<std::size_t>(std::max(config_.server.ingest_queue_capacity, 1));
  s.scans_rejected = rejected_.load();
  const auto now = Clock::now();
  s.uptime_s = std::chrono::duration<double>(now - started_).count();
  std::lock_guard lock(stats_mutex_);
  s.scans_processed = scans_processed_;
  s.points_processed = points_processed_;
  s.last = last_;
  s.request_ms_last = request_ms_last_;
  if (!segmentation_ms_.empty()) {
    std::vector<double> v(segmentation_ms_.begin(), segmentation_ms_.end());
    std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
    s.segmentation_median_ms = v[v.size() / 2];
  }
  // Recent rate: intervals between the completions of the last 5 s (0 when idle that long).
  std::size_t recent = 0;
  Clock::time_point first = now;
  for (const auto& t : completed_) {
    if (now - t <= std::chrono::seconds(5)) {
      ++recent;
      first = std::min(first, t);
    }
  }
  if (recent >= 2) {
    const double span = std::chrono::duration<double>(completed_.back() - first).count();
    s.scans_per_second = span > 0 ? static_cast<double>(recent - 1) / span : 0.0;
  }
  std::ostringstream h;
  const std::string stage = "terragrid_stage_seconds";
  h << "# HELP " << stage
    << " Wall time per scan of each processing stage (POST /scans in order: read_body, decode, "
       "queue_wait, prepare, segmentation = move + rasterize + patches + interpolate + classify, "
       "handoff, answer, write; mapper: the ingest thread's whole scan).\n";
  h << "# TYPE " << stage << " histogram\n";
  h << h_move_.render(stage, "stage=\"move\"");
  h << h_rasterize_.render(stage, "stage=\"rasterize\"");
  h << h_patches_.render(stage, "stage=\"patches\"");
  h << h_interpolate_.render(stage, "stage=\"interpolate\"");
  h << h_classify_.render(stage, "stage=\"classify\"");
  h << h_segmentation_.render(stage, "stage=\"segmentation\"");
  h << h_mapper_.render(stage, "stage=\"mapper\"");
  h << h_queue_wait_.render(stage, "stage=\"queue_wait\"");
  h << h_prepare_.render(stage, "stage=\"prepare\"");
  h << h_read_body_.render(stage, "stage=\"read_body\"");
  h << h_decode_.render(stage, "stage=\"decode\"");
  h << h_handoff_.render(stage, "stage=\"handoff\"");
  h << h_answer_.render(stage, "stage=\"answer\"");
  h << h_write_.render(stage, "stage=\"write\"");
  h << "# HELP terragrid_scan_request_seconds POST /scans from arrival to labels ready.\n";
  h << "# TYPE terragrid_scan_request_seconds histogram\n";
  h << h_request_.render("terragrid_scan_request_seconds", "");
  s.histograms = h.str();
  return s;
}

}  // namespace terragrid::server
