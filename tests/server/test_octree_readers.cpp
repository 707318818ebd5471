// Readers of the obstacle octree (.bt and .ot downloads, voxel lists) never wait long behind an
// update (issue 11 item 9: one merged update held the lock for 3.7 s, .bt downloads reached 4.6 s
// p99). A big merged update, applied while segmentation holds the worker off (as under load),
// takes the exclusive lock in short slices; a reader gets in between them. So do the deletions
// (clearBox, the rolling-window trim, reset, taking a region out): none holds the lock in one
// piece (ObstacleOctree's lock_hold_max_ms says how long the longest hold was).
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

// Occupied leaves, counted from the tree itself (without ray casting every leaf is a hit).
std::size_t hitLeaves(const ObstacleOctree& octree) { return octree.occupiedVoxels().size() / 4; }

// A tree of ~550 k hit voxels (no ray casting: quick to build): random points in
// x, y ∈ [-40, 40] m, z ∈ [0, 6] m, seen from the origin.
void fillBigTree(ObstacleOctree& octree) {
  for (std::uint64_t i = 0; i < 4; ++i) {
    auto s = std::make_shared<LabelledScan>();
    s->sequence = i;
    std::mt19937 rng(static_cast<std::uint32_t>(100 + i));
    std::uniform_real_distribution<float> xy(-40.f, 40.f), z(0.f, 6.f);
    for (std::size_t k = 0; k < 150000; ++k) {
      s->points.emplace_back(xy(rng), xy(rng), z(rng));
      s->labels.push_back(static_cast<std::uint8_t>(Label::kObstacle));
    }
    octree.submit(s);
    octree.processPending();
  }
}

// Runs `write` on a thread while this one reads (shared lock) every 1 ms; returns the longest
// read and counts the reads answered while the write was still running.
struct ReadsDuring {
  double longest_ms = 0.0;
  int reads = 0;
  double write_ms = 0.0;
};
template <typename Write>
ReadsDuring readWhile(const ObstacleOctree& octree, Write&& write) {
  ReadsDuring r;
  std::atomic<bool> started{false}, done{false};
  std::thread writer([&] {
    started = true;
    const auto t0 = Clock::now();
    write();
    r.write_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    done = true;
  });
  while (!started) std::this_thread::yield();
  const auto give_up = Clock::now() + std::chrono::seconds(60);
  while (!done && Clock::now() < give_up) {
    const auto t0 = Clock::now();
    (void)octree.isOccupied({1.0, 1.0, 1.0});
    const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    r.longest_ms = std::max(r.longest_ms, ms);
    if (!done) ++r.reads;
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  writer.join();
  return r;
}

TEST(OctreeReaders, ClearingHalfABigTreeIsExactAndLetsReadersIn) {
  OctreeConfig config;
  config.keep_radius_m = 0.0;
  config.ray_casting = false;
  ObstacleOctree octree(config, false);
  fillBigTree(octree);
  const std::size_t before = hitLeaves(octree);
  ASSERT_GT(before, 400000u);
  // Voxels known before, on both sides of x = 0.
  std::vector<Eigen::Vector3d> left, right;
  const std::vector<float> voxels = octree.occupiedVoxels(2000);
  for (std::size_t i = 0; i + 3 < voxels.size(); i += 4) {
    const Eigen::Vector3d c(voxels[i], voxels[i + 1], voxels[i + 2]);
    if (c.x() < -0.5) left.push_back(c);
    if (c.x() > 0.5) right.push_back(c);
  }
  std::size_t deleted = 0;
  const ReadsDuring r = readWhile(octree, [&] {
    deleted = octree.clearBox({-100.0, -100.0, -100.0}, {0.0, 100.0, 100.0});
  });
  const OctreeStats s = octree.stats();
  std::printf(
      "%zu leaves; clearBox of half: %zu deleted in %.0f ms, longest exclusive hold since start "
      "%.1f ms; %d reads meanwhile, longest %.1f ms\n",
      before, deleted, r.write_ms, s.lock_hold_max_ms, r.reads, r.longest_ms);
  EXPECT_EQ(deleted + s.leaves, before);
  EXPECT_EQ(deleted + hitLeaves(octree), before);
  EXPECT_GT(deleted, before / 3);
  for (const Eigen::Vector3d& c : left) {
    EXPECT_LT(octree.occupancy(c), 0.0) << c.transpose();
  }
  for (const Eigen::Vector3d& c : right) {
    EXPECT_TRUE(octree.isOccupied(c)) << c.transpose();
  }
  EXPECT_LT(r.longest_ms, 200.0);  // one piece: the whole deletion
  // A deletion long enough to need several slices lets readers in between them.
  if (r.write_ms > 100.0) {
    EXPECT_GT(r.reads, 5);
  }
}

TEST(OctreeReaders, TheRollingWindowTrimsABigTreeInSlices) {
  OctreeConfig config;
  config.keep_radius_m = 0.0;
  config.ray_casting = false;
  auto run = [&](double radius) {
    OctreeConfig c = config;
    c.keep_radius_m = radius;
    ObstacleOctree octree(c, false);
    fillBigTree(octree);  // the vehicle at the origin: nothing farther than 60 m
    const std::size_t before = hitLeaves(octree);
    auto far = std::make_shared<LabelledScan>();  // then 45 m east: x < -15 goes
    far->origin = Eigen::Vector3d(45.0, 0.0, 1.7);
    far->points.emplace_back(45.f, 0.f, 1.f);
    far->labels.push_back(static_cast<std::uint8_t>(Label::kObstacle));
    octree.submit(far);
    const ReadsDuring r = readWhile(octree, [&] { octree.processPending(); });
    const OctreeStats s = octree.stats();
    std::printf(
        "keep_radius %.0f m: %zu leaves, trim deleted %llu in %.0f ms, longest exclusive hold "
        "since "
        "start %.1f ms; %d reads meanwhile, longest %.1f ms\n",
        radius, before, static_cast<unsigned long long>(s.window_deleted_leaves), r.write_ms,
        s.lock_hold_max_ms, r.reads, r.longest_ms);
    EXPECT_GT(s.window_deleted_leaves, before / 10);
    EXPECT_EQ(hitLeaves(octree) + s.window_deleted_leaves, before + 1);
    EXPECT_EQ(s.leaves, hitLeaves(octree));
    EXPECT_LT(octree.occupancy({-39.9, 0.0, 1.0}), 0.0);
    EXPECT_LT(r.longest_ms, 200.0);
  };
  run(60.0);
}

TEST(OctreeReaders, ResetOfABigTreeFreesItWithoutTheLock) {
  OctreeConfig config;
  config.keep_radius_m = 0.0;
  config.ray_casting = false;
  ObstacleOctree octree(config, false);
  fillBigTree(octree);
  const std::size_t before = hitLeaves(octree);
  const ReadsDuring r = readWhile(octree, [&] { octree.reset(); });
  const OctreeStats s = octree.stats();
  std::printf("reset of %zu leaves in %.0f ms; %d reads meanwhile, longest %.1f ms\n", before,
              r.write_ms, r.reads, r.longest_ms);
  EXPECT_EQ(s.leaves, 0u);
  EXPECT_EQ(hitLeaves(octree), 0u);
  EXPECT_LT(octree.occupancy({1.0, 1.0, 1.0}), 0.0);
  EXPECT_LT(r.longest_ms, 200.0);
}

}  // namespace
}  // namespace terragrid
