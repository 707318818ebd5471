// An octree file's finest voxels by doubled centre, with their occupancy: the same map compared
// leaf-size independently (a pruned leaf of size 4 res equals its 64 finest voxels).
#pragma once

#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <Eigen/Core>
#include <cmath>
#include <map>
#include <sstream>
#include <string>
#include <tuple>

namespace terragrid::test {

using Voxels = std::map<std::tuple<long, long, long>, bool>;

// Every finest voxel of a leaf of `size` centred at `c`, into `out`.
inline void addFinestVoxels(Voxels& out, const Eigen::Vector3d& c, double size, double res,
                            bool occupied) {
  const int n = static_cast<int>(std::lround(size / res));
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j)
      for (int k = 0; k < n; ++k)
        out[{std::lround((c.x() - size / 2 + (i + 0.5) * res) / res * 2),
             std::lround((c.y() - size / 2 + (j + 0.5) * res) / res * 2),
             std::lround((c.z() - size / 2 + (k + 0.5) * res) / res * 2)}] = occupied;
}

// Finest voxels of a .bt.
inline Voxels voxels(const std::string& bt) {
  std::istringstream in(bt);
  octomap::OcTree tree(0.1);
  EXPECT_TRUE(tree.readBinary(in));
  Voxels out;
  const double res = tree.getResolution();
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it)
    addFinestVoxels(out, Eigen::Vector3d(it.getX(), it.getY(), it.getZ()), it.getSize(), res,
                    tree.isNodeOccupied(*it));
  return out;
}

}  // namespace terragrid::test
