// Obstacle regions (ObstacleOctree::regionSnapshot / loadRegion / exportMap): the octree cut
// into regions and put together again is the same tree, voxel for voxel.
#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <map>
#include <memory>
#include <random>
#include <set>
#include <sstream>

#include "../server/octree_voxels.hpp"
#include "octree_drive.hpp"
#include "terragrid/label.hpp"
#include "terragrid/obstacle_octree.hpp"

namespace terragrid {
namespace {

using test::addFinestVoxels;
using test::Leaves;
using test::leavesOf;
using test::occupiedLeavesOf;
using test::voxels;

// A few scans of random obstacles and ground rays around a short drive.
void fill(ObstacleOctree& octree) { test::driveOctree(octree, -20.0, 7, 6); }

// A tree filled by fill(), cut into regions of 51.2 m: their keys and each one's file.
struct FilledRegions {
  OctreeConfig c;
  ObstacleOctree live{c, false};
  const double size = 51.2;
  std::vector<std::pair<std::int64_t, std::int64_t>> keys;
  std::vector<std::string> data;
  FilledRegions() {
    fill(live);
    keys = live.liveRegions(size);
    for (const auto& [rx, ry] : keys) data.push_back(live.regionSnapshot(rx, ry, size));
  }
};

TEST(OctreeRegions, CutIntoRegionsAndPutTogetherIsTheSameTree) {
  FilledRegions f;
  auto& [c, live, size, keys, data] = f;
  ASSERT_GT(keys.size(), 3u);
  std::vector<ObstacleOctree::StoredRegion> refs;
  for (std::size_t i = 0; i < keys.size(); ++i)
    refs.push_back({keys[i].first, keys[i].second, &data[i]});
  ObstacleOctree empty(c, false);
  const Eigen::Vector3d lo = Eigen::Vector3d::Constant(-1e9), hi = Eigen::Vector3d::Constant(1e9);
  const auto a = voxels(live.binarySnapshot());
  const auto b = voxels(empty.exportMap(refs, size, lo, hi, false, 0, 0));
  EXPECT_EQ(a.size(), b.size());
  std::size_t same = 0, missing = 0;
  for (const auto& [k, occ] : a) {
    auto it = b.find(k);
    if (it == b.end())
      ++missing;
    else
      same += it->second == occ;
  }
  EXPECT_EQ(missing, 0u);
  EXPECT_EQ(same, a.size());
  // Loading the regions back into an empty live tree gives it too.
  for (std::size_t i = 0; i < keys.size(); ++i)
    empty.loadRegion(keys[i].first, keys[i].second, size, data[i]);
  EXPECT_EQ(voxels(empty.binarySnapshot()), a);
  // Taking a region out leaves the rest; the caller sees the copy while the tree still holds
  // the region (a store keeper makes it its readers' there).
  std::string seen;
  bool still_live = false;
  const std::string taken =
      live.regionSnapshot(keys[0].first, keys[0].second, size, true, [&](const std::string& d) {
        seen = d;
        const auto now = live.liveRegions(size);
        still_live = std::find(now.begin(), now.end(), keys[0]) != now.end();
      });
  EXPECT_EQ(taken, data[0]);
  EXPECT_EQ(seen, taken);
  EXPECT_TRUE(still_live);
  EXPECT_TRUE(live.regionSnapshot(keys[0].first, keys[0].second, size).empty());
}

// A checkpoint serializes one region after another into one buffer (regionSnapshotInto): the
// bytes are regionSnapshot's whatever the buffer held before, and the .ot OctoMap writes of the
// same tree (read back and written again through an ostringstream: the stored bytes before the
// buffer). Fails when the buffer is appended to instead of cleared, or when the sink loses or
// reorders bytes.
TEST(OctreeRegions, ARegionSerializedIntoAReusedBufferIsTheSameFile) {
  FilledRegions f;
  auto& [c, live, size, keys, data] = f;
  ASSERT_GT(keys.size(), 3u);
  const std::size_t largest =
      std::max_element(data.begin(), data.end(),
                       [](auto& a, auto& b) { return a.size() < b.size(); }) -
      data.begin();
  std::string buffer(3 * data[largest].size(), 'x');
  for (std::size_t pass = 0; pass < 2; ++pass)
    for (std::size_t i = 0; i < keys.size(); ++i) {
      const std::size_t k = pass == 0 ? i : (largest + i) % keys.size();
      live.regionSnapshotInto(buffer, keys[k].first, keys[k].second, size);
      EXPECT_EQ(buffer, data[k]) << "region " << k << " pass " << pass;
      std::istringstream in(buffer);
      std::unique_ptr<octomap::AbstractOcTree> tree(octomap::AbstractOcTree::read(in));
      ASSERT_TRUE(tree);
      std::ostringstream again;
      ASSERT_TRUE(tree->write(again));
      EXPECT_EQ(again.str(), buffer);
    }
  live.regionSnapshotInto(buffer, 1000, 1000, size);  // nothing there
  EXPECT_TRUE(buffer.empty());
}

// One scan from `origin` whose obstacle points lie within `spread` metres of `at` (horizontally).
std::shared_ptr<LabelledScan> scanNear(const Eigen::Vector3d& origin, const Eigen::Vector2d& at,
                                       float spread, std::uint64_t seq) {
  std::mt19937 rng(static_cast<unsigned>(seq));
  std::uniform_real_distribution<float> u(-spread, spread), h(0.5f, 2.f);
  auto scan = std::make_shared<LabelledScan>();
  scan->sequence = seq;
  scan->origin = origin;
  for (int i = 0; i < 300; ++i) {
    scan->points.push_back(
        {static_cast<float>(at.x()) + u(rng), static_cast<float>(at.y()) + u(rng), h(rng)});
    scan->labels.push_back(static_cast<std::uint8_t>(Label::kObstacle));
  }
  return scan;
}

// A region's file is written straight from the live tree's nodes (no copy of its leaves into a
// tree of its own): the same bytes as the copy's, for every live region of a tree around a moved
// anchor (keys offset), with its free space at the bound merged (leaves up to 6.4 m), a region
// taken and loaded back in parts, one cleared in part; taken (and so deleted) too; into a buffer
// holding junk. Fails with a child's bits in the tree's order instead of the file's, or when
// the column's ancestors keep a branch that holds only neighbours' leaves.
TEST(OctreeRegions, ARegionFileWrittenFromTheLiveNodesIsTheCopysFile) {
  OctreeConfig c;
  c.keep_radius_m = 0.0;
  ObstacleOctree live(c, false);
  const double size = 51.2;
  fill(live);
  // Far out (past two anchor steps, 3276.8 m): the anchor moves, the keys of every region shift.
  for (int s = 0; s < 4; ++s) {
    const double x = 3400.0 + 20.0 * s;
    live.submit(scanNear({x, -40.0, 1.7}, {x + 10.0, -30.0}, 25.f, 100 + s));
    live.processPending();
  }
  auto both = [&](std::int64_t rx, std::int64_t ry) {
    live.setRegionFilesFromLiveNodes(false);
    const std::string copy = live.regionSnapshot(rx, ry, size);
    live.setRegionFilesFromLiveNodes(true);
    std::string direct(copy.size() + 4096, 'x');
    live.regionSnapshotInto(direct, rx, ry, size);
    EXPECT_TRUE(direct == copy) << "region " << rx << "," << ry << ": " << direct.size()
                                << " against " << copy.size() << " bytes";
    // Streamed in pieces (small ones: inner values patched into pieces given before), every
    // piece written at its offset: the same bytes; nothing given for an empty region.
    for (const std::size_t piece : {std::size_t{64}, std::size_t{65536}}) {
      std::string streamed;
      int begun = 0;
      const bool ok = live.streamRegionFile(
          rx, ry, size, piece,
          [&](std::size_t n) {
            ++begun;
            streamed.assign(n, 'y');
          },
          [&](std::size_t at, const char* d, std::size_t n) {
            ASSERT_LE(at + n, streamed.size());
            std::memcpy(streamed.data() + at, d, n);
          });
      EXPECT_TRUE(ok);
      EXPECT_EQ(begun, copy.empty() ? 0 : 1);
      EXPECT_TRUE(streamed == copy) << "region " << rx << "," << ry << " streamed in " << piece;
    }
    return copy;
  };
  std::vector<std::pair<std::int64_t, std::int64_t>> keys = live.liveRegions(size);
  ASSERT_GT(keys.size(), 5u);
  std::size_t bytes = 0;
  for (const auto& [rx, ry] : keys) bytes += both(rx, ry).size();
  EXPECT_GT(bytes, 0u);
  EXPECT_TRUE(both(1000, 1000).empty());
  // A region taken, loaded back in two parts of 16 (merged at its bound as it loads), another
  // cleared in part.
  const auto k0 = keys.front();
  live.setRegionFilesFromLiveNodes(false);
  const std::string taken = live.regionSnapshot(k0.first, k0.second, size, true);
  live.setRegionFilesFromLiveNodes(true);
  ASSERT_FALSE(taken.empty());
  live.loadRegionParts(k0.first, k0.second, size, taken, 4, 0x0021u);
  ASSERT_GT(live.clearBox({-30.0, -10.0, -5.0}, {-12.0, 20.0, 1.0}), 0u);
  keys = live.liveRegions(size);
  for (const auto& [rx, ry] : keys) both(rx, ry);
  // Taken from the live nodes: the copy's bytes, and the region gone.
  for (const auto& [rx, ry] : keys) {
    const std::string copy = both(rx, ry);
    std::string seen;
    const std::string out =
        live.regionSnapshot(rx, ry, size, true, [&](const std::string& d) { seen = d; });
    EXPECT_TRUE(out == copy && seen == copy) << "region " << rx << "," << ry;
    EXPECT_TRUE(live.regionSnapshot(rx, ry, size).empty());
  }
  EXPECT_TRUE(live.liveRegions(size).empty());
}

// The store's dirty marks: a region's stamp stays while its leaves stay, and rises with every
// change of it (an update, a clear, a load, a reset); the checkpoint skips a region whose stamp
// it wrote. Fails without the marks of an update (the near scan's region keeps its stamp while
// its snapshot changes), with a wrong region of a key (the far scan stamps the wrong regions), or
// when a snapshot carries its west and south neighbours' edge leaves (OctoMap's box iterator
// yields them; copyLeaves drops them): those change while the region's stamp stays.
TEST(OctreeRegions, RegionStampsRiseWithEveryChangeOfTheRegionAndOnlyThen) {
  OctreeConfig c;
  c.keep_radius_m = 0.0;  // no rolling-window trim (a store switches it off)
  ObstacleOctree live(c, false);
  const double size = 51.2;
  live.trackRegionChanges(size);
  fill(live);
  const auto keys = live.liveRegions(size);
  ASSERT_GT(keys.size(), 3u);
  std::map<std::pair<std::int64_t, std::int64_t>, std::uint64_t> stamp;
  std::map<std::pair<std::int64_t, std::int64_t>, std::string> data;
  auto record = [&] {
    for (const auto& k : live.liveRegions(size)) {
      stamp[k] = live.regionStamp(k.first, k.second);
      data[k] = live.regionSnapshot(k.first, k.second, size);
    }
  };
  // Every region whose stamp did not move holds what it held; `moved` are those that did.
  auto check = [&](std::set<std::pair<std::int64_t, std::int64_t>> moved) {
    for (const auto& [k, st] : stamp) {
      const std::uint64_t now = live.regionStamp(k.first, k.second);
      const std::string d = live.regionSnapshot(k.first, k.second, size);
      if (now == st) {
        EXPECT_TRUE(d == data[k]) << "region " << k.first << "," << k.second
                                  << " changed unstamped";
        EXPECT_FALSE(moved.count(k)) << "region " << k.first << "," << k.second;
      } else {
        EXPECT_GT(now, st);
        EXPECT_TRUE(moved.count(k)) << "region " << k.first << "," << k.second << " stamped";
      }
    }
  };
  record();
  for (const auto& [k, st] : stamp) EXPECT_GT(st, 0u);
  // A scan far away (x 290-310 m, region 5) leaves every region here as it was.
  live.submit(scanNear({300.0, 3.0, 1.7}, {305.0, 3.0}, 4.f, 10));
  live.processPending();
  check({});
  EXPECT_GT(live.regionStamp(5, 0), stamp.begin()->second);
  EXPECT_EQ(live.regionStamp(-3, 0), live.regionStamp(-30, 7));  // never changed: the same 0
  // A scan inside region (0, 0) alone (its rays and hits within x, y 5-45 m).
  record();
  live.submit(scanNear({25.0, 25.0, 1.7}, {25.0, 25.0}, 15.f, 11));
  live.processPending();
  const std::string before = data[{0, 0}];
  EXPECT_TRUE(live.regionSnapshot(0, 0, size) != before);
  check({{0, 0}});
  // A clear in region (-1, 0) alone.
  record();
  ASSERT_GT(live.clearBox({-40.0, 5.0, -5.0}, {-10.0, 25.0, 5.0}), 0u);
  check({{-1, 0}});
  // A region taken out, and loaded back: stamped both times.
  record();
  const auto k0 = keys.front();
  const std::string taken = live.regionSnapshot(k0.first, k0.second, size, true);
  ASSERT_FALSE(taken.empty());
  check({k0});
  record();
  live.loadRegion(k0.first, k0.second, size, taken);
  check({k0});
  // A reset changes every region.
  record();
  live.reset();
  std::set<std::pair<std::int64_t, std::int64_t>> all;
  for (const auto& [k, st] : stamp) all.insert(k);
  for (const auto& k : all) EXPECT_GT(live.regionStamp(k.first, k.second), stamp[k]);
}

// The reach handler (a store keeper's lazy region loads, MapKeeper::reachSquares) is given every
// square an update writes in before it writes there, whether the rays' geometry shows it before
// the cast (a range limit) or only the cast keys do (no range limit); meanwhile a take of a
// region it was given is refused. When the handler changed the tree for squares found after the
// cast, the update is cast again, and the tree is the one the same scans give without a handler.
TEST(OctreeRegions, TheReachHandlerIsGivenEverySquareBeforeAnUpdateWritesThere) {
  const double part = 12.8, size = 51.2;
  for (const double range : {80.0, 0.0}) {
    OctreeConfig c;
    c.keep_radius_m = 0.0;
    c.max_range_m = range;
    ObstacleOctree live(c, false), plain(c, false);
    std::set<std::pair<std::int64_t, std::int64_t>> given;
    std::size_t refused_takes = 0, calls = 0;
    live.setReachHandler(
        [&](const std::vector<std::pair<std::int64_t, std::int64_t>>& squares) {
          ++calls;
          bool fresh = false;
          for (const auto& q : squares) fresh |= given.insert(q).second;
          // Claimed until applied: a take of the region of a square given now is refused.
          bool refused = false;
          const auto& q = squares.front();
          const std::int64_t rx = q.first >= 0 ? q.first / 4 : -((-q.first + 3) / 4);
          const std::int64_t ry = q.second >= 0 ? q.second / 4 : -((-q.second + 3) / 4);
          EXPECT_TRUE(live.regionSnapshot(rx, ry, size, true, {}, nullptr, &refused).empty());
          refused_takes += refused;
          return fresh;  // "put back": without the geometry, the update is cast again
        },
        part);
    fill(live);
    fill(plain);
    ASSERT_GT(calls, 0u) << range;
    EXPECT_EQ(refused_takes, calls) << range;
    const auto live_squares = live.liveRegions(part);
    ASSERT_GT(live_squares.size(), 10u) << range;
    for (const auto& q : live_squares)
      EXPECT_TRUE(given.count(q)) << "square " << q.first << "," << q.second << " written unasked";
    EXPECT_TRUE(live.fullSnapshot() == plain.fullSnapshot()) << range;
    if (range > 0.0) {
      EXPECT_EQ(live.stats().reach_recasts, 0u);  // the geometry showed every square
    } else {
      EXPECT_GT(live.stats().reach_recasts, 0u);
    }
    live.setReachHandler(nullptr);
  }
}

// One scan of a static street from (0.3 s, 0.1 s, 1.7): a wall 15 m ahead, the ground before it.
std::shared_ptr<LabelledScan> streetScan(int s) {
  auto scan = std::make_shared<LabelledScan>();
  scan->sequence = static_cast<std::uint64_t>(s);
  scan->origin = {0.3 * s, 0.1 * s, 1.7};
  for (int i = 0; i <= 120; ++i)
    for (int j = 0; j <= 12; ++j) {
      scan->points.push_back(
          {15.f, -6.f + 0.1f * static_cast<float>(i), 0.2f * static_cast<float>(j)});
      scan->labels.push_back(static_cast<std::uint8_t>(Label::kObstacle));
    }
  for (int i = 0; i < 28; ++i)
    for (int j = 0; j <= 24; ++j) {
      scan->points.push_back(
          {1.f + 0.5f * static_cast<float>(i), -6.f + 0.5f * static_cast<float>(j), 0.f});
      scan->labels.push_back(static_cast<std::uint8_t>(Label::kGround));
    }
  return scan;
}

// Whether every finest voxel of the .ot `a` is in `b` with the same log-odds (leaf sizes aside).
::testing::AssertionResult everyVoxelIn(const std::string& a, const std::string& b) {
  std::istringstream ia(a), ib(b);
  std::unique_ptr<octomap::AbstractOcTree> ra(octomap::AbstractOcTree::read(ia)),
      rb(octomap::AbstractOcTree::read(ib));
  const auto* ta = dynamic_cast<const octomap::OcTree*>(ra.get());
  const auto* tb = dynamic_cast<const octomap::OcTree*>(rb.get());
  if (ta == nullptr || tb == nullptr) return ::testing::AssertionFailure() << "not an .ot";
  std::size_t n = 0;
  for (auto it = ta->begin_leafs(), end = ta->end_leafs(); it != end; ++it) {
    const unsigned level = 16 - it.getDepth();
    const octomap::OcTreeKey c = octomap::computeIndexKey(level, it.getKey());
    const unsigned w = 1u << level;
    for (unsigned x = 0; x < w; ++x)
      for (unsigned y = 0; y < w; ++y)
        for (unsigned z = 0; z < w; ++z) {
          const octomap::OcTreeKey k(static_cast<octomap::key_type>(c.k[0] + x),
                                     static_cast<octomap::key_type>(c.k[1] + y),
                                     static_cast<octomap::key_type>(c.k[2] + z));
          const octomap::OcTreeNode* other = tb->search(k);
          if (other == nullptr || other->getLogOdds() != it->getLogOdds())
            return ::testing::AssertionFailure()
                   << "voxel (" << k.k[0] << ", " << k.k[1] << ", " << k.k[2]
                   << "): " << it->getLogOdds() << " against "
                   << (other ? std::to_string(other->getLogOdds()) : "unknown");
          ++n;
        }
  }
  return ::testing::AssertionSuccess() << n << " voxels";
}

// Issue 12, the revisit's tree: a region loaded back has its free space at the clamping minimum
// merged (eight sibling leaves of that value into their parent, OctoMap's prune for that value),
// also one stored without the merge (a store of an older build: here the regions of a tree with
// the merge off), and the map stays the one of a tree that never let the region go and never
// merged, voxel for voxel with its log-odds, also after a second pass over the place (the free
// space of whose rays stops at a merged leaf, as OctoMap's updateNode stops at a clamped one).
// Fails without the merge (as many nodes as the kept tree), and without the stop (the second
// pass's rays split the merged leaves again: the saving goes).
TEST(OctreeRegions, ALoadedRegionHasItsFreeSpaceAtItsBoundMergedAndTheSameVoxels) {
  OctreeConfig c;
  c.keep_radius_m = 0.0;
  ObstacleOctree kept(c, false), back(c, false);
  kept.setMergeFreeSpace(false);
  back.setMergeFreeSpace(false);  // until its regions are taken: they are stored unmerged
  auto feed = [&](int from, int to) {
    for (int s = from; s < to; ++s) {
      const auto scan = streetScan(s);
      kept.submit(scan);
      kept.processPending();
      back.submit(scan);
      back.processPending();
    }
  };
  feed(0, 12);
  ASSERT_EQ(kept.fullSnapshot(), back.fullSnapshot());
  const double size = 51.2;
  const auto keys = back.liveRegions(size);
  ASSERT_GE(keys.size(), 1u);
  std::vector<std::string> taken;
  for (const auto& [rx, ry] : keys) taken.push_back(back.regionSnapshot(rx, ry, size, true));
  ASSERT_EQ(back.stats().leaves, 0u);
  back.setMergeFreeSpace(true);
  for (std::size_t i = 0; i < keys.size(); ++i) {
    if (i % 2 == 0) {
      ASSERT_GT(back.loadRegion(keys[i].first, keys[i].second, size, taken[i]), 0u);
    } else {  // in parts, in two loads
      back.loadRegionParts(keys[i].first, keys[i].second, size, taken[i], 4, 0x00ffu);
      back.loadRegionParts(keys[i].first, keys[i].second, size, taken[i], 4, 0xff00u);
    }
  }
  EXPECT_TRUE(everyVoxelIn(kept.fullSnapshot(), back.fullSnapshot()));
  EXPECT_TRUE(everyVoxelIn(back.fullSnapshot(), kept.fullSnapshot()));
  const std::size_t kept_nodes = kept.stats().nodes, loaded_nodes = back.stats().nodes;
  EXPECT_LT(loaded_nodes, kept_nodes * 95 / 100) << "little free space merged";
  feed(12, 30);  // the second pass
  EXPECT_TRUE(everyVoxelIn(kept.fullSnapshot(), back.fullSnapshot()));
  EXPECT_TRUE(everyVoxelIn(back.fullSnapshot(), kept.fullSnapshot()));
  EXPECT_LT(back.stats().nodes + (kept_nodes - loaded_nodes) / 2, kept.stats().nodes)
      << "the second pass split the merged leaves again: " << back.stats().nodes << " against "
      << kept.stats().nodes << " (after the load " << loaded_nodes << " against " << kept_nodes
      << ")";
  std::printf(
      "nodes kept / loaded back: %zu / %zu after the load, %zu / %zu after the second pass\n",
      kept_nodes, loaded_nodes, kept.stats().nodes, back.stats().nodes);
}

// Issue 12, the first pass's tree: every update's refresh merges the free space at the clamping
// minimum it made (finest voxels and coarse cells, eight sibling leaves of that value into their
// parent, up to 6.4 m), and the map stays the one of the tree that never merges: the served .ot
// and every region's stored .ot hold every finest voxel with the same log-odds (canonicalOt: the
// same bytes once both are merged alike), through a car that parks on merged free space (its hits
// split the merged leaves), scans that leave it again, and (second round) the rolling window's
// trims across merged leaves. Fails without the merge in the update's refresh (as many nodes as
// the tree that never merges).
TEST(OctreeRegions, TheLiveTreeHasItsFreeSpaceAtItsBoundMergedAndTheSameVoxels) {
  for (const double keep : {0.0, 14.0}) {
    SCOPED_TRACE("keep_radius_m " + std::to_string(keep));
    OctreeConfig c;
    c.keep_radius_m = keep;
    ObstacleOctree merged(c, false), plain(c, false);
    plain.setMergeFreeSpace(false);
    for (int s = 0; s < 40; ++s) {
      auto scan = streetScan(s);
      if (s >= 16 && s < 28)  // a car on the street's merged free space, then gone again
        for (int i = 0; i < 12; ++i)
          for (int j = 0; j < 6; ++j) {
            scan->points.push_back(
                {9.f + 0.2f * static_cast<float>(i), -1.f, 0.2f + 0.2f * static_cast<float>(j)});
            scan->labels.push_back(static_cast<std::uint8_t>(Label::kObstacle));
          }
      merged.submit(scan);
      merged.processPending();
      plain.submit(scan);
      plain.processPending();
    }
    const std::string a = merged.fullSnapshot(), b = plain.fullSnapshot();
    EXPECT_TRUE(everyVoxelIn(a, b));
    EXPECT_TRUE(everyVoxelIn(b, a));
    EXPECT_EQ(test::canonicalOt(a), test::canonicalOt(b));
    const double size = 51.2;
    const auto keys = plain.liveRegions(size);
    ASSERT_GE(keys.size(), 1u);
    EXPECT_EQ(merged.liveRegions(size), keys);
    for (const auto& [rx, ry] : keys)
      EXPECT_EQ(test::canonicalOt(merged.regionSnapshot(rx, ry, size, false)),
                test::canonicalOt(plain.regionSnapshot(rx, ry, size, false)))
          << "region " << rx << ", " << ry;
    EXPECT_LT(merged.stats().nodes, plain.stats().nodes * 95 / 100)
        << "little free space merged: " << merged.stats().nodes << " against "
        << plain.stats().nodes;
    std::printf("keep %.0f m: nodes merged / never merged: %zu / %zu, leaves %zu / %zu\n", keep,
                merged.stats().nodes, plain.stats().nodes, merged.stats().leaves,
                plain.stats().leaves);
  }
}

// The node and leaf counts (stats(): /status, /metrics) after a region is taken out and loaded
// back are the tree's, though neither counts them any more (the next stats() does).
TEST(OctreeRegions, CountsFollowARegionTakenOutAndLoadedBack) {
  OctreeConfig c;
  ObstacleOctree live(c, false);
  fill(live);
  const double size = 51.2;
  auto counted = [&](std::size_t& nodes, std::size_t& leaves) {
    std::istringstream ot(live.fullSnapshot());
    std::unique_ptr<octomap::AbstractOcTree> any(octomap::AbstractOcTree::read(ot));
    const auto* tree = dynamic_cast<const octomap::OcTree*>(any.get());
    ASSERT_NE(tree, nullptr);
    nodes = tree->size();
    leaves = tree->getNumLeafNodes();
  };
  std::size_t nodes0 = 0, leaves0 = 0, nodes = 0, leaves = 0;
  counted(nodes0, leaves0);
  ASSERT_GT(leaves0, 0u);
  EXPECT_EQ(live.stats().nodes, nodes0);
  EXPECT_EQ(live.stats().leaves, leaves0);
  const auto k = live.liveRegions(size).front();
  const std::string taken = live.regionSnapshot(k.first, k.second, size, true);
  ASSERT_FALSE(taken.empty());
  counted(nodes, leaves);
  EXPECT_LT(leaves, leaves0);
  const OctreeStats out = live.stats();
  EXPECT_EQ(out.nodes, nodes);
  EXPECT_EQ(out.leaves, leaves);
  ASSERT_GT(live.loadRegion(k.first, k.second, size, taken), 0u);
  counted(nodes, leaves);
  EXPECT_EQ(leaves, leaves0);
  const OctreeStats back = live.stats();
  EXPECT_EQ(back.nodes, nodes);
  EXPECT_EQ(back.leaves, leaves);
}

// The finest voxels of an .ot whose own centre lies in the box: what an export of that box
// holds, however the export finds them and however the tree is pruned (a leaf across the box's
// side gives the voxels inside).
std::map<std::tuple<long, long, long>, bool> voxelsOfLeavesIn(const std::string& ot,
                                                              const Eigen::Vector3d& lo,
                                                              const Eigen::Vector3d& hi, double ox,
                                                              double oy) {
  std::istringstream in(ot);
  std::unique_ptr<octomap::AbstractOcTree> read(octomap::AbstractOcTree::read(in));
  const auto* tree = dynamic_cast<const octomap::OcTree*>(read.get());
  EXPECT_NE(tree, nullptr);
  std::map<std::tuple<long, long, long>, bool> out;
  if (tree == nullptr) return out;
  const double res = tree->getResolution();
  for (auto it = tree->begin_leafs(), end = tree->end_leafs(); it != end; ++it) {
    const Eigen::Vector3d c(ox + it.getX(), oy + it.getY(), it.getZ());
    const double size = it.getSize();
    const int n = static_cast<int>(std::lround(size / res));
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < n; ++j)
        for (int k = 0; k < n; ++k) {
          const Eigen::Vector3d v =
              c - Eigen::Vector3d::Constant(size / 2 - res / 2) + res * Eigen::Vector3d(i, j, k);
          if ((v.array() < lo.array()).any() || (v.array() > hi.array()).any()) continue;
          addFinestVoxels(out, v, res, res, tree->isNodeOccupied(*it));
        }
  }
  return out;
}

// A box's export visits only the leaves near the box (not a walk of the whole tree): it must
// still hold exactly the finest voxels whose centre is inside (a 0.8 m leaf across a side by its
// voxels: a pruned tree's box holds what the unpruned one's does), from the live tree and from
// stored regions, for boxes of any size and place (unaligned, across region borders, infinite in
// z). Fails when a leaf across a side goes whole or not at all by its own centre.
TEST(OctreeRegions, BoxExportHoldsTheVoxelsWhoseCentreIsInTheBox) {
  OctreeConfig c;
  ObstacleOctree live(c, false);
  fill(live);
  const double size = 51.2;
  const auto keys = live.liveRegions(size);
  std::vector<std::string> data;
  for (const auto& [rx, ry] : keys) data.push_back(live.regionSnapshot(rx, ry, size));
  std::vector<ObstacleOctree::StoredRegion> refs;
  for (std::size_t i = 0; i < keys.size(); ++i)
    refs.push_back({keys[i].first, keys[i].second, &data[i]});
  ObstacleOctree empty(c, false);
  const std::string whole = live.fullSnapshot();
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> at(-60.0, 60.0), side(0.3, 25.0), z(-1.0, 2.0);
  const double inf = std::numeric_limits<double>::infinity();
  std::size_t nonempty = 0;
  for (int round = 0; round < 24; ++round) {
    const double w = side(rng), x = at(rng), y = at(rng) * 0.5;
    const bool all_z = round % 2 == 0;
    const Eigen::Vector3d lo(x, y, all_z ? -inf : z(rng));
    const Eigen::Vector3d hi(x + w, y + 0.7 * w, all_z ? inf : lo.z() + 1.5);
    const auto want = voxelsOfLeavesIn(whole, lo, hi, 0.0, 0.0);
    nonempty += !want.empty();
    EXPECT_EQ(voxels(live.exportMap({}, size, lo, hi, false, 0, 0)), want)
        << "live, round " << round;
    std::map<std::tuple<long, long, long>, bool> stored;
    for (std::size_t i = 0; i < keys.size(); ++i) {
      const auto part =
          voxelsOfLeavesIn(data[i], lo, hi, keys[i].first * size, keys[i].second * size);
      stored.insert(part.begin(), part.end());
    }
    EXPECT_EQ(voxels(empty.exportMap(refs, size, lo, hi, false, 0, 0)), stored)
        << "stored, round " << round;
  }
  EXPECT_GT(nonempty, 8u);  // the boxes hit the obstacles
}

// /octree/voxels.bin with a store (ObstacleOctree::mapVoxels): the occupied leaves of the .ot
// exportMap writes for the same stored regions, live tree and box, whatever mixes: the live tree
// alone, stored regions alone (also 15 km from the origin, where the file needs a shift), and a
// live tree of other scans over the stored regions (its voxels win, the stored ones fill the
// rest: each region of both goes through a tree of its own). Fails if a stored leaf the live tree
// covers is listed too, if a live leaf outside the box is, or if a far region's centres are off.
TEST(OctreeRegions, MapVoxelsAreTheOccupiedLeavesOfTheExportedFile) {
  OctreeConfig c;
  ObstacleOctree first(c, false);
  fill(first);
  const double size = 51.2;
  const auto keys = first.liveRegions(size);
  std::vector<std::string> data;
  for (const auto& [rx, ry] : keys) data.push_back(first.regionSnapshot(rx, ry, size));
  std::vector<ObstacleOctree::StoredRegion> refs, far;
  const std::int64_t kFar = 300;  // regions 15.36 km east
  for (std::size_t i = 0; i < keys.size(); ++i) {
    refs.push_back({keys[i].first, keys[i].second, &data[i]});
    far.push_back({keys[i].first + kFar, keys[i].second, &data[i]});
  }
  // Later scans over part of the same ground: the live tree of a server that took some back.
  ObstacleOctree mixed(c, false);
  for (int s = 0; s < 4; ++s) {
    mixed.submit(scanNear({6.0 * s - 10.0, 1.0, 1.7}, {6.0 * s - 10.0, 2.0}, 14.f, 40 + s));
    mixed.processPending();
  }
  ObstacleOctree empty(c, false);
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> at(-60.0, 60.0), side(0.3, 40.0), z(-1.0, 2.0);
  const double inf = std::numeric_limits<double>::infinity();
  std::size_t nonempty = 0, merged = 0;
  for (int round = 0; round < 16; ++round) {
    const double w = side(rng), x = at(rng), y = at(rng) * 0.5;
    Eigen::Vector3d lo(x, y, round % 2 == 0 ? -inf : z(rng));
    Eigen::Vector3d hi(x + w, y + 0.7 * w, round % 2 == 0 ? inf : lo.z() + 1.5);
    if (round == 0) lo = Eigen::Vector3d::Constant(-inf), hi = Eigen::Vector3d::Constant(inf);
    const Eigen::Vector3d zero = Eigen::Vector3d::Zero();
    const Leaves live = occupiedLeavesOf(first.exportMap({}, size, lo, hi, true, 0, 0), zero);
    EXPECT_EQ(leavesOf(first.mapVoxels({}, size, lo, hi, 0)), live) << "live, round " << round;
    const Leaves stored = occupiedLeavesOf(empty.exportMap(refs, size, lo, hi, true, 0, 0), zero);
    EXPECT_EQ(leavesOf(empty.mapVoxels(refs, size, lo, hi, 0, false)), stored)
        << "stored, round " << round;
    EXPECT_EQ(stored, live) << "round " << round;  // the same leaves, cut and put together
    const Leaves both = occupiedLeavesOf(mixed.exportMap(refs, size, lo, hi, true, 0, 0), zero);
    EXPECT_EQ(leavesOf(mixed.mapVoxels(refs, size, lo, hi, 0)), both) << "mixed, round " << round;
    nonempty += !stored.empty();
    merged += both != stored;
    const Eigen::Vector3d shift(kFar * size, 0.0, 0.0);
    const Leaves far_file =
        occupiedLeavesOf(empty.exportMap(far, size, lo + shift, hi + shift, true, kFar, 0), shift);
    EXPECT_EQ(leavesOf(empty.mapVoxels(far, size, lo + shift, hi + shift, 0, false)), far_file)
        << "far, round " << round;
    EXPECT_EQ(far_file.size(), stored.size()) << "far, round " << round;
  }
  EXPECT_GT(nonempty, 6u);  // the boxes hit the obstacles
  EXPECT_GT(merged, 2u);    // and the live tree's voxels changed what the store alone gives
  // Thinned evenly, as occupiedVoxels thins.
  const std::vector<float> all = empty.mapVoxels(refs, size, Eigen::Vector3d::Constant(-inf),
                                                 Eigen::Vector3d::Constant(inf), 0, false);
  const std::vector<float> few = empty.mapVoxels(refs, size, Eigen::Vector3d::Constant(-inf),
                                                 Eigen::Vector3d::Constant(inf), 100, false);
  ASSERT_GT(all.size(), 4u * 1000);
  EXPECT_LE(few.size(), 4u * 100);
  EXPECT_GE(few.size(), 4u * 50);
  EXPECT_TRUE(std::equal(few.begin(), few.begin() + 4, all.begin()));
}

// A stored region's bytes are read without OctoMap's parser: bytes that are not an OcTree of
// this resolution, or are cut short anywhere, are refused (std::invalid_argument), never read
// past their end.
TEST(OctreeRegions, BoxExportRefusesBrokenRegionBytes) {
  OctreeConfig c;
  ObstacleOctree live(c, false);
  fill(live);
  const double size = 51.2;
  const auto keys = live.liveRegions(size);
  ASSERT_FALSE(keys.empty());
  const auto [rx, ry] = keys.front();
  const std::string data = live.regionSnapshot(rx, ry, size);
  ASSERT_GT(data.size(), 200u);
  ObstacleOctree empty(c, false);
  const Eigen::Vector3d lo(rx * size, ry * size, -1e9), hi(lo.x() + size, lo.y() + size, 1e9);
  auto exportOf = [&](const std::string& bytes) {
    const std::vector<ObstacleOctree::StoredRegion> refs{{rx, ry, &bytes}};
    return empty.exportMap(refs, size, lo, hi, false, 0, 0);
  };
  EXPECT_FALSE(voxels(exportOf(data)).empty());
  for (const std::size_t cut : {data.size() - 1, data.size() / 2, std::size_t{60}}) {
    const std::string shorter = data.substr(0, cut);
    EXPECT_THROW(exportOf(shorter), std::invalid_argument) << "cut at " << cut;
  }
  EXPECT_THROW(exportOf("not an octree at all"), std::invalid_argument);
  OctreeConfig coarse = c;
  coarse.resolution_m = 0.4;
  ObstacleOctree other(coarse, false);
  fill(other);
  const auto other_keys = other.liveRegions(size);
  ASSERT_FALSE(other_keys.empty());
  const std::string wrong = other.regionSnapshot(other_keys[0].first, other_keys[0].second, size);
  EXPECT_THROW(exportOf(wrong), std::invalid_argument);
}

}  // namespace
}  // namespace terragrid
