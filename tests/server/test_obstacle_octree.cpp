// ObstacleOctree: what a scan marks occupied, free or leaves unknown; box clearing; the rolling
// window; merging when behind; snapshots that OctoMap reads back.
#include <gtest/gtest.h>
#include <octomap/AbstractOcTree.h>
#include <octomap/OcTree.h>

#include <chrono>
#include <cmath>
#include <limits>
#include <memory>
#include <sstream>
#include <thread>

#include "terragrid/label.hpp"
#include "terragrid/obstacle_octree.hpp"
#include "terragrid/octree_binary.hpp"

namespace terragrid {
namespace {

constexpr std::uint8_t kGround = static_cast<std::uint8_t>(Label::kGround);
constexpr std::uint8_t kObstacle = static_cast<std::uint8_t>(Label::kObstacle);
constexpr std::uint8_t kOutlier = static_cast<std::uint8_t>(Label::kOutlier);

std::shared_ptr<LabelledScan> scanOf(const Eigen::Vector3d& origin,
                                     std::vector<std::pair<Eigen::Vector3f, std::uint8_t>> pts) {
  auto s = std::make_shared<LabelledScan>();
  s->origin = origin;
  for (auto& [p, l] : pts) {
    s->points.push_back(p);
    s->labels.push_back(l);
  }
  return s;
}

OctreeConfig testConfig() {
  OctreeConfig c;
  c.resolution_m = 0.2;
  c.keep_radius_m = 0.0;
  return c;
}

TEST(ObstacleOctree, ObstacleHitIsOccupiedAndItsRayFree) {
  ObstacleOctree octree(testConfig(), false);
  octree.submit(scanOf({0, 0, 2}, {{{10.05f, 0.05f, 2.05f}, kObstacle}}));
  EXPECT_EQ(octree.processPending(), 1u);
  EXPECT_TRUE(octree.isOccupied({10.05, 0.05, 2.05}));
  EXPECT_GT(octree.occupancy({10.05, 0.05, 2.05}), 0.5);
  const double mid = octree.occupancy({5.05, 0.05, 2.05});
  EXPECT_GE(mid, 0.0);                                    // known ...
  EXPECT_LT(mid, 0.5);                                    // ... and free
  EXPECT_LT(octree.occupancy({0.05, 10.05, 2.05}), 0.0);  // never seen: unknown
  const OctreeStats s = octree.stats();
  EXPECT_EQ(s.scans_inserted, 1u);
  EXPECT_EQ(s.lag_scans, 0u);
  EXPECT_EQ(s.occupied_voxels_last, 1u);
  // 10 m of free space: 12 coarse (0.8 m) leaves, then the hit's own coarse cell at full
  // resolution: the 2 voxels before the hit.
  EXPECT_EQ(s.free_voxels_last, 14u);
}

TEST(ObstacleOctree, FreeSpaceAwayFromObstaclesIsKeptCoarse) {
  ObstacleOctree octree(testConfig(), false);
  octree.submit(scanOf({0, 0, 2}, {{{10.05f, 0.05f, 2.05f}, kObstacle}}));
  octree.processPending();
  std::istringstream in(octree.fullSnapshot());
  std::unique_ptr<octomap::AbstractOcTree> any(octomap::AbstractOcTree::read(in));
  auto* tree = dynamic_cast<octomap::OcTree*>(any.get());
  ASSERT_NE(tree, nullptr);
  std::size_t coarse = 0, fine = 0;
  for (auto it = tree->begin_leafs(); it != tree->end_leafs(); ++it) {
    if (std::abs(it.getSize() - 0.8) < 1e-6) ++coarse;
    if (std::abs(it.getSize() - 0.2) < 1e-6) ++fine;
  }
  EXPECT_EQ(coarse, 12u);
  EXPECT_GE(fine, 3u);  // the hit and the voxels before it (plus siblings of the refined cell)
}

TEST(ObstacleOctree, ARayPassingNextToAnObstacleDoesNotErodeIt) {
  ObstacleOctree octree(testConfig(), false);
  octree.submit(scanOf({0, 0, 0.05}, {{{5.05f, 0.25f, 0.05f}, kObstacle}}));
  octree.processPending();
  ASSERT_TRUE(octree.isOccupied({5.05, 0.25, 0.05}));
  // Rays along y = 0.05 cross the obstacle's coarse cell, one voxel beside it.
  for (int i = 0; i < 10; ++i) {
    octree.submit(scanOf({0, 0.05, 0.05}, {{{10.05f, 0.05f, 0.05f}, kObstacle}}));
    octree.processPending();
  }
  EXPECT_TRUE(octree.isOccupied({5.05, 0.25, 0.05}));
  EXPECT_FALSE(octree.isOccupied({5.05, 0.05, 0.05}));
  EXPECT_GE(octree.occupancy({5.05, 0.05, 0.05}), 0.0);
}

TEST(ObstacleOctree, GroundPointClearsItsRayButNotItsEndVoxel) {
  ObstacleOctree octree(testConfig(), false);
  octree.submit(scanOf({0, 0, 2.05}, {{{10.05f, 0.05f, 0.05f}, kGround}}));
  octree.processPending();
  EXPECT_LT(octree.occupancy({10.05, 0.05, 0.05}), 0.0);  // the ground voxel stays unknown
  const double mid = octree.occupancy({5.05, 0.05, 1.05});
  EXPECT_GE(mid, 0.0);
  EXPECT_LT(mid, 0.5);
}

TEST(ObstacleOctree, GroundDoesNotClearWhenDisabledAndOutliersAreIgnored) {
  OctreeConfig c = testConfig();
  c.ground_clears = false;
  ObstacleOctree octree(c, false);
  octree.submit(scanOf({0, 0, 2.05},
                       {{{10.05f, 0.05f, 0.05f}, kGround}, {{0.05f, 10.05f, -3.05f}, kOutlier}}));
  octree.processPending();
  EXPECT_LT(octree.occupancy({5.05, 0.05, 1.05}), 0.0);
  EXPECT_LT(octree.occupancy({0.05, 5.05, -0.45}), 0.0);
  EXPECT_EQ(octree.stats().nodes, 0u);
}

TEST(ObstacleOctree, RayBeyondMaxRangeOnlyClearsUpToMaxRange) {
  OctreeConfig c = testConfig();
  c.max_range_m = 5.0;
  ObstacleOctree octree(c, false);
  octree.submit(scanOf({0.05, 0.05, 0.05}, {{{10.05f, 0.05f, 0.05f}, kObstacle}}));
  octree.processPending();
  EXPECT_LT(octree.occupancy({10.05, 0.05, 0.05}), 0.0);  // not trusted: unknown
  const double near = octree.occupancy({4.05, 0.05, 0.05});
  EXPECT_GE(near, 0.0);
  EXPECT_LT(near, 0.5);
  EXPECT_LT(octree.occupancy({6.05, 0.05, 0.05}), 0.0);  // past max range: untouched
}

TEST(ObstacleOctree, WithoutRayCastingOnlyEndPointsAreInserted) {
  OctreeConfig c = testConfig();
  c.ray_casting = false;
  ObstacleOctree octree(c, false);
  octree.submit(
      scanOf({0, 0, 2}, {{{10.05f, 0.05f, 2.05f}, kObstacle}, {{5.05f, 5.05f, 0.05f}, kGround}}));
  octree.processPending();
  EXPECT_TRUE(octree.isOccupied({10.05, 0.05, 2.05}));
  EXPECT_LT(octree.occupancy({5.05, 0.05, 2.05}), 0.0);
  EXPECT_EQ(octree.stats().free_voxels_last, 0u);
}

TEST(ObstacleOctree, AVoxelSeenFreeOftenEnoughBecomesFreeAgain) {
  ObstacleOctree octree(testConfig(), false);
  octree.submit(scanOf({0, 0, 0.05}, {{{5.05f, 0.05f, 0.05f}, kObstacle}}));
  octree.processPending();
  ASSERT_TRUE(octree.isOccupied({5.05, 0.05, 0.05}));
  // The car drove away: rays now pass through to a wall behind it.
  for (int i = 0; i < 5; ++i) {
    octree.submit(scanOf({0, 0, 0.05}, {{{10.05f, 0.05f, 0.05f}, kObstacle}}));
    octree.processPending();
  }
  EXPECT_FALSE(octree.isOccupied({5.05, 0.05, 0.05}));
  EXPECT_TRUE(octree.isOccupied({10.05, 0.05, 0.05}));
}

TEST(ObstacleOctree, ClearBoxDeletesExactlyTheVoxelsInside) {
  OctreeConfig c = testConfig();
  c.ray_casting = false;
  ObstacleOctree octree(c, false);
  std::vector<std::pair<Eigen::Vector3f, std::uint8_t>> wall;
  for (int i = 1; i <= 10; ++i) wall.push_back({{i + 0.05f, 0.05f, 0.05f}, kObstacle});
  octree.submit(scanOf({0, 0, 0}, wall));
  octree.processPending();
  EXPECT_EQ(octree.occupiedVoxels().size(), 40u);
  EXPECT_EQ(octree.clearBox({2.5, -1, -1}, {6.5, 1, 1}), 4u);
  for (int i = 1; i <= 10; ++i) {
    const bool inside = i >= 3 && i <= 6;
    EXPECT_EQ(octree.isOccupied({i + 0.05, 0.05, 0.05}), !inside) << "x = " << i;
  }
  EXPECT_EQ(octree.occupiedVoxels().size(), 24u);
  // Clearing everything leaves an empty tree (every node accounted for).
  octree.clearBox({-100, -100, -100}, {100, 100, 100});
  EXPECT_EQ(octree.stats().nodes, 0u);
  EXPECT_TRUE(octree.occupiedVoxels().empty());
}

TEST(ObstacleOctree, RollingWindowDeletesWhatIsFartherThanTheKeepRadius) {
  OctreeConfig c = testConfig();
  c.keep_radius_m = 20.0;
  ObstacleOctree octree(c, false);
  octree.submit(scanOf({0, 0, 0}, {{{5.05f, 0.05f, 0.05f}, kObstacle}}));
  octree.processPending();
  ASSERT_TRUE(octree.isOccupied({5.05, 0.05, 0.05}));
  const std::size_t nodes_before = octree.stats().nodes;
  octree.submit(scanOf({100, 0, 0}, {{{105.05f, 0.05f, 0.05f}, kObstacle}}));
  octree.processPending();
  EXPECT_LT(octree.occupancy({5.05, 0.05, 0.05}), 0.0);  // 95 m away: gone
  EXPECT_LT(octree.occupancy({2.05, 0.05, 0.05}), 0.0);  // its free ray too
  EXPECT_TRUE(octree.isOccupied({105.05, 0.05, 0.05}));
  EXPECT_LE(octree.stats().nodes, nodes_before + 16);
}

TEST(ObstacleOctree, QueuedScansMergeIntoOneUpdateAndTheQueueStaysBounded) {
  OctreeConfig c = testConfig();
  c.queue_capacity = 2;
  ObstacleOctree octree(c, false);
  for (int i = 0; i < 17; ++i)
    octree.submit(scanOf({0, 0, 0}, {{{5.05f, i + 0.05f, 0.05f}, kObstacle}}));
  OctreeStats s = octree.stats();
  EXPECT_EQ(s.queue_depth, 17u);  // 2 slots: 1 scan, then 16 merged
  EXPECT_EQ(s.lag_scans, 17u);
  EXPECT_EQ(octree.processPending(), 17u);
  s = octree.stats();
  EXPECT_EQ(s.updates, 1u);
  EXPECT_EQ(s.lag_scans, 0u);
  for (int i = 0; i < 17; ++i) EXPECT_TRUE(octree.isOccupied({5.05, i + 0.05, 0.05}));
  // Far behind: the last slot thins its oldest scans instead of growing.
  for (int i = 0; i < 200; ++i)
    octree.submit(scanOf({0, 0, 0}, {{{5.05f, 0.05f, 0.05f}, kObstacle}}));
  s = octree.stats();
  EXPECT_LE(s.queue_depth, 1u + 16u);
  EXPECT_EQ(s.scans_dropped + s.queue_depth, 200u);
  EXPECT_EQ(s.lag_scans, s.queue_depth);
}

// A full queue keeps only the obstacle points of the scans that will cast no free space (all but
// the newest two of each part of the update, split where scans lie more than an anchor step
// apart): the update is the one of the whole scans. The reference queue never fills; both take
// the same 23 scans in one update. Jumps of 2 km (over the 1638.4 m anchor step) after scan 3
// (single slots) and after scan 14 (inside the merged last slot) split the update in three parts,
// whose newest two scans (2, 3; 13, 14; 21, 22) cast their rays.
TEST(ObstacleOctree, AFullQueueKeepsOfEachScanWhatTheUpdateReads) {
  auto scan = [](int i) {
    const double x = (i >= 4 && i <= 14) ? 2000.0 : 0.0;
    const float fx = static_cast<float>(x);
    const float nan = std::numeric_limits<float>::quiet_NaN();
    return scanOf({x, i * 0.5, 1.0},
                  {{{fx + 6.05f, i * 0.5f + 0.05f, 0.05f}, kObstacle},
                   {{fx + 4.05f, -i * 0.9f - 0.05f, -0.95f}, kGround},
                   {{fx - 5.05f, i * 0.9f + 0.05f, -0.95f}, kGround},
                   {{fx + 3.05f, i * 0.4f + 2.05f, 0.45f}, kOutlier},
                   {{fx + 90.05f, i * 0.5f + 0.05f, 0.05f}, kObstacle},  // beyond max_range
                   {{nan, nan, nan}, kObstacle},
                   {{fx - 7.05f, -i * 0.5f - 0.05f, 0.85f}, kObstacle}});
  };
  OctreeConfig full = testConfig();
  full.queue_capacity = 8;
  OctreeConfig roomy = testConfig();
  roomy.queue_capacity = 64;
  ObstacleOctree thinned(full, false), reference(roomy, false);
  for (int i = 0; i < 23; ++i) {
    thinned.submit(scan(i));
    reference.submit(scan(i));
  }
  EXPECT_EQ(thinned.stats().queue_depth, 23u);  // 7 single slots, 16 merged: none dropped
  EXPECT_EQ(thinned.processPending(), 23u);
  EXPECT_EQ(reference.processPending(), 23u);
  const OctreeStats a = thinned.stats(), b = reference.stats();
  EXPECT_EQ(a.updates, b.updates);
  EXPECT_EQ(a.scans_dropped, 0u);
  EXPECT_EQ(a.rays_last, b.rays_last);
  EXPECT_EQ(a.free_voxels_last, b.free_voxels_last);
  EXPECT_EQ(a.occupied_voxels_last, b.occupied_voxels_last);
  EXPECT_EQ(a.points_unstored, b.points_unstored);
  EXPECT_EQ(thinned.fullSnapshot(), reference.fullSnapshot());
}

TEST(ObstacleOctree, AWorkerThatKeepsUpAppliesOneScanPerUpdateWhateverTheTiming) {
  // Five scans submitted at once fit the queue's slots: each is its own update, so the tree is
  // the same as when they arrive one by one.
  auto scans = [](ObstacleOctree& octree) {
    for (int i = 0; i < 5; ++i) {
      octree.submit(scanOf({0, 0, 1}, {{{6.05f, i * 0.4f + 0.05f, 0.05f}, kObstacle},
                                       {{4.05f, -i * 0.4f - 0.05f, -0.95f}, kGround}}));
    }
  };
  ObstacleOctree burst(testConfig(), true);
  scans(burst);
  burst.waitIdle();
  EXPECT_EQ(burst.stats().updates, 5u);
  ObstacleOctree one_by_one(testConfig(), false);
  for (int i = 0; i < 5; ++i) {
    one_by_one.submit(scanOf({0, 0, 1}, {{{6.05f, i * 0.4f + 0.05f, 0.05f}, kObstacle},
                                         {{4.05f, -i * 0.4f - 0.05f, -0.95f}, kGround}}));
    one_by_one.processPending();
  }
  EXPECT_EQ(burst.binarySnapshot(), one_by_one.binarySnapshot());
}

TEST(ObstacleOctree, WorkerInsertsInTheBackground) {
  ObstacleOctree octree(testConfig(), true);
  for (int i = 0; i < 20; ++i)
    octree.submit(scanOf({0, 0, 0}, {{{5.05f, i * 0.2f + 0.05f, 0.05f}, kObstacle}}));
  octree.waitIdle();
  const OctreeStats s = octree.stats();
  EXPECT_EQ(s.scans_inserted + s.scans_dropped, 20u);
  EXPECT_EQ(s.lag_scans, 0u);
  EXPECT_TRUE(octree.isOccupied({5.05, 19 * 0.2 + 0.05, 0.05}));
}

TEST(ObstacleOctree, AHeldOffWorkerWaitsAndResumes) {
  ObstacleOctree octree(testConfig(), true);
  octree.holdOff(true);
  octree.holdOff(true);  // holds nest
  const auto submitted = std::chrono::steady_clock::now();
  octree.submit(scanOf({0, 0, 0}, {{{5.05f, 0.05f, 0.05f}, kObstacle}}));
  // The worker stops at its first checkpoint; a pause lasts up to 20 ms, then it works on for
  // 10 ms — far more than this one-point scan needs. Unheld it would be done at once.
  std::this_thread::sleep_for(std::chrono::milliseconds(5));
  const std::uint64_t inserted = octree.stats().scans_inserted;
  // (Not checkable when this thread was descheduled that long.)
  if (std::chrono::steady_clock::now() - submitted < std::chrono::milliseconds(15)) {
    EXPECT_EQ(inserted, 0u);
  }
  octree.holdOff(false);
  octree.holdOff(false);
  octree.waitIdle();
  EXPECT_EQ(octree.stats().scans_inserted, 1u);
  EXPECT_TRUE(octree.isOccupied({5.05, 0.05, 0.05}));
  // Held again at destruction: the destructor lets go and joins.
  octree.holdOff(true);
  octree.submit(scanOf({0, 0, 0}, {{{6.05f, 0.05f, 0.05f}, kObstacle}}));
}

TEST(ObstacleOctree, SnapshotsLoadInOctoMap) {
  ObstacleOctree octree(testConfig(), false);
  octree.submit(
      scanOf({0, 0, 1}, {{{8.05f, 2.05f, 1.05f}, kObstacle}, {{8.05f, -2.05f, 0.05f}, kGround}}));
  octree.processPending();
  std::istringstream bt(octree.binarySnapshot());
  octomap::OcTree tree(0.1);
  ASSERT_TRUE(tree.readBinary(bt));
  EXPECT_DOUBLE_EQ(tree.getResolution(), 0.2);
  const octomap::OcTreeNode* hit = tree.search(8.05, 2.05, 1.05);
  ASSERT_NE(hit, nullptr);
  EXPECT_TRUE(tree.isNodeOccupied(hit));
  std::istringstream ot(octree.fullSnapshot());
  std::unique_ptr<octomap::AbstractOcTree> any(octomap::AbstractOcTree::read(ot));
  auto* full = dynamic_cast<octomap::OcTree*>(any.get());
  ASSERT_NE(full, nullptr);
  const octomap::OcTreeNode* node = full->search(8.05, 2.05, 1.05);
  ASSERT_NE(node, nullptr);
  EXPECT_NEAR(node->getOccupancy(), 0.7, 1e-4);  // one hit: prob_hit
  EXPECT_EQ(full->size(), octree.stats().nodes);
}

// The .bt download is pruned (eight children that are leaves of one state are one leaf), written
// from the const tree: every cell reads back as in the unpruned writeBinaryConst, the file is no
// larger than what OctoMap's own writeBinary makes of a copy (whose prune stops at the first
// level with nothing to merge) and smaller than the unpruned one, and the live tree keeps its
// nodes.
TEST(ObstacleOctree, PrunedSnapshotReadsBackLikeTheTreeAndLeavesItAlone) {
  OctreeConfig c = testConfig();
  ObstacleOctree octree(c, false);
  std::vector<std::pair<Eigen::Vector3f, std::uint8_t>> pts;
  // A wall (many occupied voxels, whole blocks of 8 equal) and ground rays (free space).
  for (int i = 0; i < 40; ++i)
    for (int k = 0; k < 16; ++k)
      pts.push_back({{6.05f, -4.0f + i * 0.2f + 0.05f, k * 0.2f + 0.05f}, kObstacle});
  for (int i = 0; i < 60; ++i) pts.push_back({{4.0f, -6.0f + i * 0.2f, -1.7f}, kGround});
  octree.submit(scanOf({0, 0, 0}, pts));
  octree.processPending();
  const std::size_t nodes_before = octree.stats().nodes;

  const std::string unpruned = octree.binarySnapshot();
  const std::string pruned = octree.prunedBinarySnapshot();
  octomap::OcTree full(0.1), back(0.1);
  std::istringstream in(unpruned), pin(pruned);
  ASSERT_TRUE(full.readBinary(in));
  ASSERT_TRUE(back.readBinary(pin));
  std::size_t leaves = 0;
  for (auto it = full.begin_leafs(), end = full.end_leafs(); it != end; ++it, ++leaves) {
    const octomap::OcTreeNode* n = back.search(it.getKey(), it.getDepth());
    ASSERT_NE(n, nullptr);
    ASSERT_EQ(back.isNodeOccupied(n), full.isNodeOccupied(*it));
  }
  EXPECT_GT(leaves, 500u);
  EXPECT_LT(back.getNumLeafNodes(), leaves);  // merged
  std::ostringstream octomap_pruned;
  ASSERT_TRUE(full.writeBinary(octomap_pruned));  // prunes this copy
  EXPECT_LE(pruned.size(), octomap_pruned.str().size());
  EXPECT_LT(pruned.size(), unpruned.size());
  // The header's size is the node count of the file.
  const std::size_t at = pruned.find("\nsize ") + 6;
  EXPECT_EQ(std::stoul(pruned.substr(at, pruned.find('\n', at) - at)), back.size());
  EXPECT_EQ(octree.stats().nodes, nodes_before);
  EXPECT_EQ(octree.binarySnapshot(), unpruned);

  // An empty tree gives a valid file too.
  ObstacleOctree empty(c, false);
  octomap::OcTree none(0.1);
  std::istringstream ein(empty.prunedBinarySnapshot());
  EXPECT_TRUE(none.readBinary(ein));
  EXPECT_EQ(none.size(), 0u);
}

TEST(ObstacleOctree, OccupiedVoxelsListCentresAndSizesAndThin) {
  OctreeConfig c = testConfig();
  c.ray_casting = false;
  ObstacleOctree octree(c, false);
  std::vector<std::pair<Eigen::Vector3f, std::uint8_t>> pts;
  for (int i = 0; i < 100; ++i) pts.push_back({{i * 0.2f + 0.05f, 0.05f, 0.05f}, kObstacle});
  octree.submit(scanOf({0, 0, 0}, pts));
  octree.processPending();
  const std::vector<float> all = octree.occupiedVoxels();
  ASSERT_EQ(all.size(), 400u);
  for (std::size_t i = 0; i < 100; ++i) {
    EXPECT_NEAR(all[4 * i + 1], 0.1f, 1e-5);
    EXPECT_NEAR(all[4 * i + 3], 0.2f, 1e-5);
  }
  EXPECT_LE(octree.occupiedVoxels(30).size(), 120u);
  EXPECT_GE(octree.occupiedVoxels(30).size(), 4u * 20);
}

TEST(ObstacleOctree, ResetDropsTheTreeAndTheQueue) {
  ObstacleOctree octree(testConfig(), false);
  octree.submit(scanOf({0, 0, 0}, {{{5.05f, 0.05f, 0.05f}, kObstacle}}));
  octree.processPending();
  octree.submit(scanOf({0, 0, 0}, {{{6.05f, 0.05f, 0.05f}, kObstacle}}));
  octree.reset();
  EXPECT_EQ(octree.processPending(), 0u);
  EXPECT_EQ(octree.stats().nodes, 0u);
  EXPECT_LT(octree.occupancy({5.05, 0.05, 0.05}), 0.0);
  EXPECT_EQ(octree.stats().lag_scans, 0u);
}

// ---- the anchor: the live tree's origin follows the vehicle --------------------------------

// A scan whose origin is at `at` with one obstacle d + 0.1 m ahead in x (a voxel centre, so the
// float rounding of map coordinates far out cannot move the point into another voxel).
std::shared_ptr<LabelledScan> farScan(double at, double d, std::uint32_t source = 0) {
  auto s = scanOf({at, 0.1, 1.7}, {});
  s->points.push_back({static_cast<float>(at + d + 0.1), 0.1f, 1.1f});
  s->labels.push_back(kObstacle);
  s->source = source;
  return s;
}

TEST(ObstacleOctree, FarFromTheOriginTheAnchorMovesAndCoordinatesStayInTheMapFrame) {
  ObstacleOctree octree(testConfig(), false);  // keep_radius 0: nothing trimmed
  EXPECT_DOUBLE_EQ(octree.anchorStep(), 1638.4);
  octree.submit(farScan(0.0, 10.0));
  octree.processPending();
  ASSERT_TRUE(octree.isOccupied({10.1, 0.1, 1.1}));
  // 7 km out: beyond the ±6553.6 m the keys hold around the map origin.
  octree.submit(farScan(7000.0, 10.0));
  octree.processPending();
  OctreeStats s = octree.stats();
  EXPECT_EQ(s.reanchors, 1u);
  EXPECT_DOUBLE_EQ(s.anchor_x, 4 * 1638.4);  // the step nearest the vehicle
  EXPECT_DOUBLE_EQ(s.anchor_y, 0.0);
  EXPECT_EQ(s.points_unstored, 0u);
  EXPECT_TRUE(octree.isOccupied({7010.1, 0.1, 1.1}));
  EXPECT_TRUE(octree.isOccupied({10.1, 0.1, 1.1}));  // still within the moved range
  const double on_ray = octree.occupancy({7005.05, 0.1, 1.4});
  EXPECT_GE(on_ray, 0.0);
  EXPECT_LT(on_ray, 0.5);
  bool listed = false;
  const std::vector<float> v = octree.occupiedVoxels();
  for (std::size_t i = 0; i < v.size(); i += 4)
    listed = listed || (std::abs(v[i] - 7010.1f) < 0.01f && std::abs(v[i + 1] - 0.1f) < 0.01f &&
                        std::abs(v[i + 2] - 1.1f) < 0.01f);
  EXPECT_TRUE(listed);
  // The live tree's own snapshot is in its frame (origin = the anchor).
  std::istringstream bt(octree.binarySnapshot());
  octomap::OcTree own(0.1);
  ASSERT_TRUE(own.readBinary(bt));
  const octomap::OcTreeNode* hit = own.search(7010.1 - s.anchor_x, 0.1, 1.1);
  ASSERT_NE(hit, nullptr);
  EXPECT_TRUE(own.isNodeOccupied(hit));
  // A box export names its origin; both obstacles at their map coordinates relative to it.
  Eigen::Vector3d origin;
  const std::string file = octree.exportLive(51.2, Eigen::Vector3d(-100, -100, -100),
                                             Eigen::Vector3d(8000, 100, 100), false, origin);
  std::istringstream in(file);
  octomap::OcTree exported(0.1);
  ASSERT_TRUE(exported.readBinary(in));
  for (const double x : {10.1, 7010.1}) {
    const octomap::OcTreeNode* n = exported.search(x - origin.x(), 0.1 - origin.y(), 1.1);
    ASSERT_NE(n, nullptr) << x;
    EXPECT_TRUE(exported.isNodeOccupied(n)) << x;
  }
  // 14 km: the tree moves again; what it cannot hold any more is dropped and counted.
  octree.submit(farScan(14000.0, 10.0));
  octree.processPending();
  s = octree.stats();
  EXPECT_EQ(s.reanchors, 2u);
  EXPECT_DOUBLE_EQ(s.anchor_x, 9 * 1638.4);
  EXPECT_TRUE(octree.isOccupied({14010.1, 0.1, 1.1}));
  EXPECT_LT(octree.occupancy({10.1, 0.1, 1.1}), 0.0);
  EXPECT_LT(octree.occupancy({7010.1, 0.1, 1.1}), 0.0);
  EXPECT_GT(s.reanchor_dropped_leaves, 0u);
  EXPECT_EQ(s.points_unstored, 0u);
  // Clearing by map coordinates reaches the moved tree.
  EXPECT_GT(octree.clearBox({14009, -1, 0}, {14011, 1, 2}), 0u);
  EXPECT_LT(octree.occupancy({14010.1, 0.1, 1.1}), 0.0);
}

TEST(ObstacleOctree, AMoveHandsBackAsRegionsWhatTheTreeCannotHold) {
  OctreeConfig c = testConfig();
  c.ray_casting = false;
  ObstacleOctree octree(c, false);
  octree.submit(farScan(0.0, 10.0));
  octree.submit(farScan(0.0, -60.0));
  octree.processPending();
  const auto files = octree.reanchor({9 * 1638.4, 0.0}, 51.2);
  ASSERT_EQ(files.size(), 2u);
  EXPECT_EQ(octree.stats().reanchor_dropped_leaves, 0u);
  EXPECT_EQ(octree.stats().leaves, 0u);
  for (const auto& f : files) {
    ASSERT_EQ(f.ry, 0);
    ASSERT_TRUE(f.rx == 0 || f.rx == -2) << f.rx;
    // Relative to the region's corner (rx · 51.2, 0, 0), as regionSnapshot writes it.
    std::istringstream in(f.data);
    std::unique_ptr<octomap::AbstractOcTree> any(octomap::AbstractOcTree::read(in));
    auto* t = dynamic_cast<octomap::OcTree*>(any.get());
    ASSERT_NE(t, nullptr);
    const double x = (f.rx == 0 ? 10.1 : -59.9) - static_cast<double>(f.rx) * 51.2;
    const octomap::OcTreeNode* n = t->search(x, 0.1, 1.1);
    ASSERT_NE(n, nullptr);
    EXPECT_TRUE(t->isNodeOccupied(n));
  }
  // The tree does not hold those regions now: loading one back is refused, nothing changes.
  EXPECT_FALSE(octree.holdsRegion(0, 0, 51.2));
  EXPECT_TRUE(octree.holdsRegion(9 * 32, 0, 51.2));
  EXPECT_EQ(octree.loadRegion(0, 0, 51.2, files[0].data), 0u);
  EXPECT_EQ(octree.stats().leaves, 0u);
  // Back at the origin, the regions load where they were.
  octree.reanchor({0.0, 0.0}, 51.2);
  for (const auto& f : files) EXPECT_GT(octree.loadRegion(f.rx, f.ry, 51.2, f.data), 0u);
  EXPECT_TRUE(octree.isOccupied({10.1, 0.1, 1.1}));
  EXPECT_TRUE(octree.isOccupied({-59.9, 0.1, 1.1}));
  // A region cleared where it lies (no live tree): only the box goes.
  std::size_t gone = 0;
  const std::string left =
      octree.clearRegionBox(0, 0, 51.2, files[0].rx == 0 ? files[0].data : files[1].data,
                            {10, 0, 1}, {10.2, 0.2, 1.2}, gone);
  EXPECT_EQ(gone, 1u);
  EXPECT_TRUE(left.empty());  // it held that voxel only
}

// Vehicles farther apart than one tree holds: the anchor follows the first (the default vehicle),
// it does not hop between them, and the other's points are counted, not silently lost.
TEST(ObstacleOctree, VehiclesFartherApartThanOneTreeHoldsAreCounted) {
  OctreeConfig c = testConfig();
  c.ray_casting = false;
  ObstacleOctree octree(c, false);
  for (int i = 0; i < 3; ++i) {
    octree.submit(farScan(100.0 * i, 10.0, 0));
    octree.submit(farScan(20000.0 + 100.0 * i, 10.0, 1));
    octree.processPending();
  }
  const OctreeStats s = octree.stats();
  EXPECT_EQ(s.reanchors, 0u);
  EXPECT_EQ(s.points_unstored, 3u);
  EXPECT_TRUE(octree.isOccupied({210.1, 0.1, 1.1}));
  // The first vehicle gone, the anchor follows the one left.
  octree.forgetSource(0);
  octree.submit(farScan(20400.0, 10.0, 1));
  octree.processPending();
  EXPECT_EQ(octree.stats().reanchors, 1u);
  EXPECT_TRUE(octree.isOccupied({20410.1, 0.1, 1.1}));
}

}  // namespace
}  // namespace terragrid
