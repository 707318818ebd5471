// Readers of the obstacle octree (.bt and .ot downloads, voxel lists) never wait long behind an
// update (issue 11 item 9: one merged update held the lock for 3.7 s, .bt downloads reached 4.6 s
// p99). A big merged update, applied while segmentation holds the worker off (as under load),
// takes the exclusive lock in short slices; a reader gets in between them.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <memory>
#include <random>
#include <thread>

#include "terragrid/label.hpp"
#include "terragrid/obstacle_octree.hpp"

namespace terragrid {
namespace {

using Clock = std::chrono::steady_clock;

std::shared_ptr<LabelledScan> obstacleScan(std::uint64_t seed, std::size_t points) {
  auto s = std::make_shared<LabelledScan>();
  s->sequence = seed;
  s->origin = Eigen::Vector3d(0.0, 0.0, 1.73);
  std::mt19937 rng(static_cast<std::uint32_t>(seed));
  std::uniform_real_distribution<float> xy(-40.f, 40.f), z(0.f, 4.f);
  for (std::size_t i = 0; i < points; ++i) {
    s->points.emplace_back(xy(rng), xy(rng), z(rng));
    s->labels.push_back(static_cast<std::uint8_t>(i % 4 == 0 ? Label::kGround : Label::kObstacle));
  }
  return s;
}

TEST(OctreeReaders, AReaderNeverWaitsLongBehindAMergedUpdate) {
  OctreeConfig config;
  config.keep_radius_m = 0.0;
  ObstacleOctree octree(config, false);
  for (std::uint64_t i = 0; i < 2; ++i) octree.submit(obstacleScan(i, 20000));
  octree.holdOff(true);  // segmentation running: the worker pauses at its checkpoints
  std::atomic<bool> done{false};
  std::thread writer([&] {
    octree.processPending();  // both scans as one merged update
    done = true;
  });
  double longest_ms = 0.0;
  int reads = 0;
  const auto give_up = Clock::now() + std::chrono::seconds(60);
  while (!done && Clock::now() < give_up) {
    const auto t0 = Clock::now();
    (void)octree.isOccupied({1.0, 1.0, 1.0});  // takes the shared lock
    longest_ms =
        std::max(longest_ms, std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
    ++reads;
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  writer.join();
  octree.holdOff(false);
  const OctreeStats s = octree.stats();
  EXPECT_EQ(s.scans_inserted, 2u);
  EXPECT_GT(s.occupied_voxels_last, 20000u);
  std::printf(
      "update %.0f ms (apply %.0f ms); longest exclusive slice %.1f ms; %d reads, "
      "longest wait %.1f ms\n",
      s.insert_ms_last * 2, s.apply_ms_last, s.max_lock_ms_last, reads, longest_ms);
  EXPECT_LT(longest_ms, 200.0);  // whole-update locking: 3.8 s with 4 such scans
  EXPECT_GT(reads, 10);
}

}  // namespace
}  // namespace terragrid
