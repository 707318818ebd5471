#pragma once
// Vehicle: one vehicle on the server (POST /scans?vehicle=ID) — its TerrainMapper (its own
// sliding grid, segmenter and path; the obstacle map shared with the others), its posted poses,
// and what /status shows of it. The default vehicle (requests without `vehicle=`) is one too.
// No HTTP here.
#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "terragrid/pose_history.hpp"
#include "terragrid/terrain_mapper.hpp"

namespace terragrid::server {

// The ID of the vehicle of the requests without `vehicle=` (vehicle=default names it too).
constexpr const char* kDefaultVehicleId = "default";

class Vehicle {
 public:
  using Clock = std::chrono::steady_clock;

  Vehicle(std::string id, std::uint32_t source, std::unique_ptr<TerrainMapper> mapper);

  const std::string& id() const { return id_; }
  std::uint32_t source() const { return source_; }  // the octree's scan source (0: default)
  TerrainMapper& mapper() { return *mapper_; }
  const TerrainMapper& mapper() const { return *mapper_; }

  // Poses by stamp (POST /poses) and the pose for a scan without one: at its stamp (interpolated
  // or nearest), or without a stamp the latest (its age then is the time since it was posted).
  void addPose(double stamp, const Pose& pose);
  std::optional<PoseLookup> lookupPose(std::optional<double> stamp) const;
  std::size_t poseCount() const;
  void clearPoses();

  // Every scan and pose the vehicle sends marks it (idle vehicles are freed).
  void touch() { last_seen_ns_.store(Clock::now().time_since_epoch().count()); }
  double idleSeconds() const;

  std::atomic<std::uint64_t> scans{0};   // processed
  std::atomic<std::uint64_t> points{0};  // processed
  // Scans of this vehicle queued or being segmented (until their labels are answered).
  std::atomic<std::size_t> queued{0};
  // Scans refused because it held its share of the ingest queue (fleet.vehicle_queue_scans).
  std::atomic<std::uint64_t> refused{0};

 private:
  std::string id_;
  std::uint32_t source_;
  std::unique_ptr<TerrainMapper> mapper_;
  std::atomic<Clock::rep> last_seen_ns_;

  mutable std::mutex poses_mutex_;
  PoseHistory poses_;
  Clock::time_point latest_pose_posted_;  // when the latest stamp arrived
};

}  // namespace terragrid::server
