#include "map_service.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <sstream>

#include "server_log.hpp"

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
    : config_(config), mapper_(config), store_(std::move(store)) {
  if (store_) {
    store::KeeperOptions o;
    o.chunk_cells = config.store.chunk_cells;
    o.region_size_m = config.store.region_size_m;
    o.checkpoint_interval_s = config.store.checkpoint_interval_s;
    o.prefetch_margin_m = config.store.prefetch_margin_m;
    o.max_backlog_chunks = static_cast<std::size_t>(config.store.max_backlog_chunks);
    keeper_ = std::make_unique<store::MapKeeper>(*store_, mapper_, o);
  }
  worker_ = std::thread([this] { run(); });
}

MapService::~MapService() { stop(); }

std::optional<std::future<ScanOutcome>> MapService::submitScan(PointCloud cloud, const Pose& pose) {
  std::unique_lock lock(queue_mutex_);
  const std::size_t capacity =
      static_cast<std::size_t>(std::max(config_.server.ingest_queue_capacity, 1));
  if (stopping_ || queue_.size() >= capacity) return std::nullopt;
  Job& job = queue_.emplace_back();
  job.cloud = std::move(cloud);
  job.pose = pose;
  job.submitted = Clock::now();
  auto future = job.scan_done.get_future();
  lock.unlock();
  queue_cv_.notify_one();
  return future;
}

std::optional<std::future<void>> MapService::submitReset(bool wipe_store) {
  std::unique_lock lock(queue_mutex_);
  const std::size_t capacity =
      static_cast<std::size_t>(std::max(config_.server.ingest_queue_capacity, 1));
  if (stopping_ || queue_.size() >= capacity) return std::nullopt;
  {
    std::lock_guard poses(poses_mutex_);
    poses_.clear();
  }
  Job& job = queue_.emplace_back();
  job.reset = true;
  job.wipe_store = wipe_store;
  job.submitted = Clock::now();
  auto future = job.reset_done.get_future();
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
  if (keeper_) keeper_->stop();  // the last checkpoint: everything up to the last scan
}

void MapService::run() {
  for (;;) {
    Job job;
    {
      std::unique_lock lock(queue_mutex_);
      queue_cv_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (queue_.empty()) return;  // stopping, and everything queued is done
      job = std::move(queue_.front());
      queue_.pop_front();
    }
    if (job.reset) {
      try {
        if (keeper_) {
          keeper_->onReset(job.wipe_store, [&] { mapper_.reset(job.wipe_store); });
        } else {
          mapper_.reset();
        }
        job.reset_done.set_value();
      } catch (...) {
        job.reset_done.set_exception(std::current_exception());
      }
      continue;
    }
    runScan(job);
  }
}

void MapService::runScan(Job& job) {
  const auto start = Clock::now();
  std::vector<std::uint8_t> labels;
  bool answered = false;
  try {
    const ScanResult result = mapper_.process(
        job.cloud, job.pose, labels, [&](const ScanResult& r, const std::vector<std::uint8_t>& l) {
          ScanOutcome outcome;
          outcome.result = r;
          outcome.labels = l;
          outcome.queue_wait_ms = msBetween(job.submitted, start);
          job.scan_done.set_value(std::move(outcome));
          answered = true;
        });
    const SegmentationTiming& t = result.timing;
    std::lock_guard lock(stats_mutex_);
    scans_processed_ += 1;
    points_processed_ += job.cloud.size();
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
    if (ServerLog::enabled(LogLevel::kInfo)) {
      char line[256];
      std::snprintf(line, sizeof(line),
                    "scan %llu: %zu points, %zu ground, %zu obstacle, %zu outlier, "
                    "%zu unclassified; segmentation %.1f ms, queue wait %.1f ms, mapper %.1f ms",
                    static_cast<unsigned long long>(result.scan), job.cloud.size(),
                    result.counts.ground, result.counts.obstacle, result.counts.outlier,
                    result.counts.unclassified, t.total_ms, msBetween(job.submitted, start),
                    msBetween(start, Clock::now()));
      ServerLog::line(LogLevel::kInfo, line);
    }
  } catch (...) {
    if (!answered) job.scan_done.set_exception(std::current_exception());
  }
}

void MapService::observeRequest(double ms) {
  std::lock_guard lock(stats_mutex_);
  request_ms_last_ = ms;
  h_request_.observe(ms / 1e3);
}

void MapService::addPose(double stamp, const Pose& pose) {
  std::lock_guard lock(poses_mutex_);
  const auto latest = poses_.latestStamp();
  if (!latest || stamp >= *latest) latest_pose_posted_ = Clock::now();
  poses_.add(stamp, pose);
}

std::optional<PoseLookup> MapService::lookupPose(std::optional<double> stamp) const {
  std::lock_guard lock(poses_mutex_);
  if (stamp) return poses_.lookup(*stamp);
  const auto latest = poses_.latest();
  if (!latest) return std::nullopt;
  PoseLookup out;
  out.pose = *latest;
  out.source = PoseSource::kLatest;
  out.age_s = std::chrono::duration<double>(Clock::now() - latest_pose_posted_).count();
  return out;
}

std::size_t MapService::poseCount() const {
  std::lock_guard lock(poses_mutex_);
  return poses_.size();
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
  h << "# HELP " << stage << " Wall time per scan of each processing stage.\n";
  h << "# TYPE " << stage << " histogram\n";
  h << h_move_.render(stage, "stage=\"move\"");
  h << h_rasterize_.render(stage, "stage=\"rasterize\"");
  h << h_patches_.render(stage, "stage=\"patches\"");
  h << h_interpolate_.render(stage, "stage=\"interpolate\"");
  h << h_classify_.render(stage, "stage=\"classify\"");
  h << h_segmentation_.render(stage, "stage=\"segmentation\"");
  h << h_mapper_.render(stage, "stage=\"mapper\"");
  h << h_queue_wait_.render(stage, "stage=\"queue_wait\"");
  h << "# HELP terragrid_scan_request_seconds POST /scans from arrival to labels ready.\n";
  h << "# TYPE terragrid_scan_request_seconds histogram\n";
  h << h_request_.render("terragrid_scan_request_seconds", "");
  s.histograms = h.str();
  return s;
}

}  // namespace terragrid::server
