// The octree's live bound (ObstacleOctree::liveMayMeet): a far reader whose box meets none of its
// squares skips the live tree and its lock (a far /terrain/height's occupancy, MapKeeper::
// octreeFile). It must never say "nothing live" where a read under the lock would find a leaf:
// checked step by step for every writer (update, region load, take, clear, reset), and with
// updates, region moves and far reads racing on their own threads.
#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <atomic>
#include <chrono>
#include <map>
#include <memory>
#include <mutex>
#include <random>
#include <sstream>
#include <thread>
#include <tuple>

#include "octree_voxels.hpp"
#include "terragrid/label.hpp"
#include "terragrid/obstacle_octree.hpp"

namespace terragrid {
namespace {

using Clock = std::chrono::steady_clock;
using test::voxels;
constexpr double kRegion = 51.2;

// Obstacle points within `spread` m of `at` (horizontally), seen from `origin`.
std::shared_ptr<LabelledScan> scanAt(const Eigen::Vector2d& at, float spread, std::uint64_t seq,
                                     const Eigen::Vector3d& origin = {0.0, 0.0, 1.7},
                                     int points = 200) {
  std::mt19937 rng(static_cast<unsigned>(seq));
  std::uniform_real_distribution<float> u(-spread, spread), h(0.3f, 2.5f);
  auto scan = std::make_shared<LabelledScan>();
  scan->sequence = seq;
  scan->origin = origin;
  for (int i = 0; i < points; ++i) {
    scan->points.push_back(
        {static_cast<float>(at.x()) + u(rng), static_cast<float>(at.y()) + u(rng), h(rng)});
    scan->labels.push_back(static_cast<std::uint8_t>(Label::kObstacle));
  }
  return scan;
}

// A box 3.5 m around (x, y), every z (the far height's occupancy asks for 7 x 7 cells).
std::pair<Eigen::Vector3d, Eigen::Vector3d> boxAt(double x, double y) {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  return {{x - 1.75, y - 1.75, -kInf}, {x + 1.75, y + 1.75, kInf}};
}

bool meets(const ObstacleOctree& o, double x, double y) {
  const auto [lo, hi] = boxAt(x, y);
  return o.liveMayMeet(lo, hi);
}

// A region's .ot with obstacles around its centre, cut from a tree of its own.
std::string regionFile(std::int64_t rx, std::int64_t ry) {
  OctreeConfig c;
  c.keep_radius_m = 0.0;
  ObstacleOctree source(c, false);
  const Eigen::Vector2d centre((static_cast<double>(rx) + 0.5) * kRegion,
                               (static_cast<double>(ry) + 0.5) * kRegion);
  source.submit(scanAt(centre, 8.f, 11, {centre.x() - 20.0, centre.y(), 1.7}));
  source.processPending();
  return source.regionSnapshot(rx, ry, kRegion);
}

// Fails without the announcements of an update or of a load (the box of what they wrote is
// said to meet nothing), or when a deletion does not shrink the bound (a far box of a region
// taken out still meets it: correct, but the skip never happens).
TEST(OctreeLiveBound, AFarBoxMeetsTheBoundOnlyWhereTheTreeMayHoldLeaves) {
  OctreeConfig c;
  c.keep_radius_m = 0.0;
  ObstacleOctree live(c, false);
  EXPECT_FALSE(meets(live, 0.0, 0.0));  // an empty tree
  live.submit(scanAt({5.0, 5.0}, 4.f, 1));
  live.processPending();
  EXPECT_TRUE(meets(live, 5.0, 5.0));
  EXPECT_FALSE(meets(live, 5.0 + 10000.0, 5.0));
  EXPECT_FALSE(meets(live, 200.0, 5.0));  // 4 squares away
  // A region put back far away meets it, and no longer once taken out again.
  const std::int64_t rx = -40, ry = 30;
  const std::string data = regionFile(rx, ry);
  ASSERT_FALSE(data.empty());
  const double cx = (rx + 0.5) * kRegion, cy = (ry + 0.5) * kRegion;
  EXPECT_FALSE(meets(live, cx, cy));
  ASSERT_GT(live.loadRegion(rx, ry, kRegion, data), 0u);
  EXPECT_TRUE(meets(live, cx, cy));
  // Where the bound says no, the read without the live tree is the read with it.
  const auto [lo, hi] = boxAt(cx, cy);
  const auto [flo, fhi] = boxAt(cx + 300.0, cy);
  EXPECT_EQ(live.exportMap({}, kRegion, flo, fhi, false, 0, 0, false),
            live.exportMap({}, kRegion, flo, fhi, false, 0, 0, true));
  EXPECT_FALSE(voxels(live.exportMap({}, kRegion, lo, hi, false, 0, 0)).empty());
  EXPECT_EQ(live.regionSnapshot(rx, ry, kRegion, true), data);
  EXPECT_FALSE(meets(live, cx, cy));
  EXPECT_TRUE(meets(live, 5.0, 5.0));
  // Some parts of it: the squares of those parts.
  ASSERT_GT(live.loadRegionParts(rx, ry, kRegion, data, 4, 0xffff), 0u);
  EXPECT_TRUE(meets(live, cx, cy));
  // A clear of everything there, then a reset.
  EXPECT_GT(live.clearBox({cx - 30.0, cy - 30.0, -100.0}, {cx + 30.0, cy + 30.0, 100.0}), 0u);
  EXPECT_FALSE(meets(live, cx, cy));
  EXPECT_TRUE(meets(live, 5.0, 5.0));
  live.reset();
  EXPECT_FALSE(meets(live, 5.0, 5.0));
  // An unbounded box meets whatever the tree holds.
  live.submit(scanAt({5.0, 5.0}, 4.f, 2));
  live.processPending();
  constexpr double kInf = std::numeric_limits<double>::infinity();
  EXPECT_TRUE(live.liveMayMeet(Eigen::Vector3d::Constant(-kInf), Eigen::Vector3d::Constant(kInf)));
}

// Three threads against the octree's own worker and applier (sliced writes):
// - updates, each into a square of its own never written before (no rays, no range limit, no
//   trim: the tree only grows there);
// - a region far from them loaded back and taken out again and again, a reader's view of where
//   it is (live, or its copy) switched as a store's keeper does (after the load; in the take's
//   `copied`, before the deletion); every take shrinks the bound while updates are in flight;
// - readers: the far region's box read as the keeper does (its copy while it is not live, the
//   live tree only where the bound says it may be there) must always be the region, voxel for
//   voxel; and a box of the newest updates read under the lock, then tested against the bound:
//   where the lock found a leaf the bound, tested after it, must meet the box.
// Failed (the second check) in 2 of 3 runs with a take's shrink that forgot the updates still
// pending, in 3 of 3 with an update that announced after its write. A load that announces
// after its write is safe under the keeper's order (the region's copy is read until the load
// is done); one that does not announce fails the test above.
TEST(OctreeLiveBound, RacingUpdatesRegionMovesAndFarReadsEveryAnswerIsTheLockedOne) {
  OctreeConfig c;
  c.keep_radius_m = 0.0;
  c.max_range_m = 0.0;  // hits anywhere in the key range from an origin that stays put
  c.ray_casting = false;
  c.worker_nice = 0;
  ObstacleOctree live(c, true);
  const std::int64_t rx = -50, ry = -50;  // -2560 m
  const std::string data = regionFile(rx, ry);
  ASSERT_FALSE(data.empty());
  const double cx = (rx + 0.5) * kRegion, cy = (ry + 0.5) * kRegion;
  const auto [rlo, rhi] = boxAt(cx, cy);
  const std::vector<ObstacleOctree::StoredRegion> copy{{rx, ry, &data}};
  // Compared byte for byte (the same leaves make the same file; voxels() as a check here).
  const std::string want = live.exportMap(copy, kRegion, rlo, rhi, false, 0, 0);
  ASSERT_FALSE(voxels(want).empty());
  const std::string nothing = live.exportMap({}, kRegion, rlo, rhi, false, 0, 0);
  // Update k's square: rows of 40 squares north-east of the origin, 2 squares apart.
  auto square = [](std::uint64_t k) {
    return Eigen::Vector2d((2.0 * static_cast<double>(k % 40) + 0.5) * kRegion,
                           (2.0 * static_cast<double>(k / 40) + 0.5) * kRegion);
  };
  constexpr std::uint64_t kUpdates = 1200;  // 30 rows: 3.1 km north, within the key range
  std::mutex where_mutex;                   // the keeper's regions_mutex_
  bool region_live = false;
  std::atomic<bool> done{false};
  std::atomic<std::uint64_t> submitted{0};
  const auto give_up = Clock::now() + std::chrono::seconds(40);
  std::thread updater([&] {
    for (std::uint64_t k = 0; k < kUpdates && Clock::now() < give_up; ++k) {
      live.submit(scanAt(square(k), 10.f, 100 + k, {0.0, 0.0, 1.7}, 100));
      submitted = k + 1;
      while (live.stats().scans_inserted + live.stats().scans_dropped + 2 < k + 1 &&
             Clock::now() < give_up)
        std::this_thread::yield();
    }
    live.waitIdle();
    done = true;
  });
  std::atomic<std::uint64_t> moves{0};
  std::thread mover([&] {
    while (!done) {
      live.loadRegion(rx, ry, kRegion, data);
      {
        std::lock_guard lock(where_mutex);
        region_live = true;
      }
      live.regionSnapshot(rx, ry, kRegion, true, [&](const std::string&) {
        std::lock_guard lock(where_mutex);
        region_live = false;
      });
      ++moves;
    }
  });
  std::atomic<std::uint64_t> region_reads{0}, region_skips{0}, region_wrong{0};
  std::atomic<std::uint64_t> update_reads{0}, update_found{0}, update_missed{0};
  auto reader = [&] {
    while (!done) {
      {
        std::lock_guard lock(where_mutex);
        const bool may = live.liveMayMeet(rlo, rhi);
        const std::string file =
            live.exportMap(region_live ? std::vector<ObstacleOctree::StoredRegion>{} : copy,
                           kRegion, rlo, rhi, false, 0, 0, may);
        ++region_reads;
        if (!may) ++region_skips;
        if (file != want) ++region_wrong;
      }
      const std::uint64_t k0 = submitted.load();
      for (std::uint64_t k = k0 > 0 ? k0 - 1 : 0; k < k0 + 1; ++k) {
        const Eigen::Vector2d at = square(k);
        const Eigen::Vector3d lo(at.x() - 12.0, at.y() - 12.0, -100.0),
            hi(at.x() + 12.0, at.y() + 12.0, 100.0);
        const bool found = live.exportMap({}, kRegion, lo, hi, false, 0, 0) != nothing;
        const bool may = live.liveMayMeet(lo, hi);
        ++update_reads;
        if (found) ++update_found;
        if (found && !may) ++update_missed;
      }
    }
  };
  std::thread r1(reader), r2(reader);
  updater.join();
  mover.join();
  r1.join();
  r2.join();
  EXPECT_EQ(region_wrong.load(), 0u) << region_reads << " reads of the far region";
  EXPECT_EQ(update_missed.load(), 0u)
      << update_found << " of " << update_reads << " reads found the update's leaves";
  // The far region's reads took the skip (its copy only) and the live tree both, many times.
  EXPECT_GT(region_skips.load(), 10u);
  EXPECT_LT(region_skips.load(), region_reads.load());
  EXPECT_GT(moves.load(), 10u);
  EXPECT_GT(update_found.load(), 10u);
  // Quiet: every update's square meets the bound, the region (taken out last) does not.
  EXPECT_EQ(live.stats().scans_inserted + live.stats().scans_dropped, submitted.load());
  for (std::uint64_t k = 0; k < submitted.load(); ++k)
    ASSERT_TRUE(meets(live, square(k).x(), square(k).y())) << k;
  EXPECT_FALSE(meets(live, cx, cy));
}

}  // namespace
}  // namespace terragrid
