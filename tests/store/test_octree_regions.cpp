// Obstacle regions (ObstacleOctree::regionSnapshot / loadRegion / exportMap): the octree cut
// into regions and put together again is the same tree, voxel for voxel.
#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <cmath>
#include <map>
#include <random>
#include <sstream>

#include "terragrid/label.hpp"
#include "terragrid/obstacle_octree.hpp"

namespace terragrid {
namespace {

// Finest voxels of a .bt, by doubled centre, with their occupancy.
std::map<std::tuple<long, long, long>, bool> voxels(const std::string& bt) {
  std::istringstream in(bt);
  octomap::OcTree tree(0.1);
  EXPECT_TRUE(tree.readBinary(in));
  std::map<std::tuple<long, long, long>, bool> out;
  const double res = tree.getResolution();
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    const double size = it.getSize();
    const int n = static_cast<int>(std::lround(size / res));
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < n; ++j)
        for (int k = 0; k < n; ++k)
          out[{std::lround((it.getX() - size / 2 + (i + 0.5) * res) / res * 2),
               std::lround((it.getY() - size / 2 + (j + 0.5) * res) / res * 2),
               std::lround((it.getZ() - size / 2 + (k + 0.5) * res) / res * 2)}] =
              tree.isNodeOccupied(*it);
  }
  return out;
}

// A few scans of random obstacles and ground rays around a short drive.
void fill(ObstacleOctree& octree) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-30.f, 30.f), h(0.f, 3.f);
  for (int s = 0; s < 6; ++s) {
    auto scan = std::make_shared<LabelledScan>();
    scan->sequence = static_cast<std::uint64_t>(s);
    scan->origin = {10.0 * s - 20.0, 3.0, 1.7};
    for (int i = 0; i < 600; ++i) {
      const bool ground = i % 3 == 0;
      scan->points.push_back(
          {static_cast<float>(scan->origin.x()) + u(rng), u(rng), ground ? 0.f : h(rng)});
      scan->labels.push_back(static_cast<std::uint8_t>(ground ? Label::kGround : Label::kObstacle));
    }
    octree.submit(scan);
    octree.processPending();
  }
}

TEST(OctreeRegions, CutIntoRegionsAndPutTogetherIsTheSameTree) {
  OctreeConfig c;
  ObstacleOctree live(c, false);
  fill(live);
  const double size = 51.2;
  const auto keys = live.liveRegions(size);
  ASSERT_GT(keys.size(), 3u);
  std::vector<std::string> data;
  for (const auto& [rx, ry] : keys) data.push_back(live.regionSnapshot(rx, ry, size));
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
  // Taking a region out leaves the rest.
  const std::string taken = live.regionSnapshot(keys[0].first, keys[0].second, size, true);
  EXPECT_EQ(taken, data[0]);
  EXPECT_TRUE(live.regionSnapshot(keys[0].first, keys[0].second, size).empty());
}

}  // namespace
}  // namespace terragrid
