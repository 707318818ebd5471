// An octree file's finest voxels by doubled centre, with their occupancy: the same map compared
// leaf-size independently (a pruned leaf of size 4 res equals its 64 finest voxels). And the
// occupied leaves of an .ot or of /octree/voxels.bin, compared leaf by leaf.
#pragma once

#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <map>
#include <memory>
#include <sstream>
#include <string>
#include <tuple>
#include <vector>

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

// The .ot `ot` rewritten with every eight sibling leaves of one value merged into their parent
// (bottom up, into leaves of at most 2^5 voxels, the octree's widest merge of free space at its
// bound: MapTree::pruneFree): two trees that hold the same finest voxels with the same log-odds
// give the same bytes, however much of each was merged. Empty when `ot` is not an .ot.
inline void mergeEqualSiblings(octomap::OcTree& tree, octomap::OcTreeNode* node, unsigned depth) {
  if (!tree.nodeHasChildren(node)) return;
  for (unsigned i = 0; i < 8; ++i)
    if (tree.nodeChildExists(node, i))
      mergeEqualSiblings(tree, tree.getNodeChild(node, i), depth + 1);
  if (depth >= 11) tree.pruneNode(node);  // OctoMap's test: eight leaves of one value
}
inline std::string canonicalOt(const std::string& ot) {
  std::istringstream in(ot);
  std::unique_ptr<octomap::AbstractOcTree> read(octomap::AbstractOcTree::read(in));
  auto* tree = dynamic_cast<octomap::OcTree*>(read.get());
  if (tree == nullptr) return {};
  if (tree->getRoot() != nullptr) mergeEqualSiblings(*tree, tree->getRoot(), 0);
  tree->updateInnerOccupancy();
  std::ostringstream out;
  tree->write(out);
  return std::move(out).str();
}

// Finest voxels of a .bt.// Finest voxels of a .bt.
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

// Occupied leaves as (centre x, y, z, edge) in millimetres, sorted: an .ot's (its (0, 0, 0) at
// map `origin`) against /octree/voxels.bin's float32 x 4 records.
using Leaves = std::vector<std::array<long, 4>>;
inline Leaves occupiedLeavesOf(const std::string& ot, const Eigen::Vector3d& origin) {
  Leaves out;
  std::istringstream in(ot);
  std::unique_ptr<octomap::AbstractOcTree> read(octomap::AbstractOcTree::read(in));
  const auto* tree = dynamic_cast<const octomap::OcTree*>(read.get());
  EXPECT_NE(tree, nullptr) << "not an .ot";
  if (tree == nullptr) return out;
  for (auto it = tree->begin_leafs(), end = tree->end_leafs(); it != end; ++it)
    if (tree->isNodeOccupied(*it))
      out.push_back({std::lround((it.getX() + origin.x()) * 1000),
                     std::lround((it.getY() + origin.y()) * 1000),
                     std::lround((it.getZ() + origin.z()) * 1000),
                     std::lround(it.getSize() * 1000)});
  std::sort(out.begin(), out.end());
  return out;
}

inline Leaves leavesOf(const float* v, std::size_t floats) {
  Leaves out;
  for (std::size_t i = 0; i + 3 < floats; i += 4)
    out.push_back({std::lround(v[i] * 1000.0), std::lround(v[i + 1] * 1000.0),
                   std::lround(v[i + 2] * 1000.0), std::lround(v[i + 3] * 1000.0)});
  std::sort(out.begin(), out.end());
  return out;
}
inline Leaves leavesOf(const std::vector<float>& v) { return leavesOf(v.data(), v.size()); }
inline Leaves leavesOfBytes(const std::string& bin) {
  std::vector<float> v(bin.size() / 4);
  std::memcpy(v.data(), bin.data(), v.size() * 4);
  return leavesOf(v);
}

}  // namespace terragrid::test
