#include "terragrid/store/writer_fusion.hpp"

#include <octomap/OcTree.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <sstream>

namespace terragrid::store {

TerrainChunk fuseWriterChunks(std::vector<WriterChunk> rows) {
  std::sort(rows.begin(), rows.end(),
            [](const WriterChunk& a, const WriterChunk& b) { return a.writer < b.writer; });
  TerrainChunk out = rows.front().chunk;
  if (rows.size() == 1) return out;
  for (const WriterChunk& row : rows) out.updated_s = std::max(out.updated_s, row.chunk.updated_s);
  const std::size_t n = out.cells.size();
  for (std::size_t i = 0; i < n; ++i) {
    CellFusion fusion;
    for (const WriterChunk& row : rows) fusion.add(row.chunk.cells[i]);
    out.cells[i] = fusion.result();
  }
  return out;
}

namespace {

// Node access for the merge (OcTreeBaseImpl's node helpers are public; the root is not).
class MergeTree : public octomap::OcTree {
 public:
  using octomap::OcTree::OcTree;
  octomap::OcTreeNode* rootNode() { return root; }
  void makeRoot() {
    if (root == nullptr) {
      root = new octomap::OcTreeNode();
      ++tree_size;
    }
  }
};

// The idempotent per-voxel merge: the more certain value, occupied on a tie.
float mergeLogOdds(float a, float b) {
  const float fa = std::abs(a), fb = std::abs(b);
  if (fa != fb) return fa > fb ? a : b;
  return std::max(a, b);
}

// Copies the subtree `from` (of tree `src`) below `to` (of tree `dst`).
void copySubtree(MergeTree& dst, octomap::OcTreeNode* to, const octomap::OcTree& src,
                 const octomap::OcTreeNode* from) {
  to->setLogOdds(from->getLogOdds());
  if (!src.nodeHasChildren(from)) return;
  for (unsigned i = 0; i < 8; ++i) {
    if (!src.nodeChildExists(from, i)) continue;
    copySubtree(dst, dst.createNodeChild(to, i), src, src.getNodeChild(from, i));
  }
}

// Merges `from` into `to`; both cover the same cube.
void mergeNodes(MergeTree& dst, octomap::OcTreeNode* to, const octomap::OcTree& src,
                const octomap::OcTreeNode* from) {
  const bool to_leaf = !dst.nodeHasChildren(to);
  const bool from_leaf = !src.nodeHasChildren(from);
  if (to_leaf && from_leaf) {
    to->setLogOdds(mergeLogOdds(to->getLogOdds(), from->getLogOdds()));
    return;
  }
  if (to_leaf) dst.expandNode(to);  // its value goes to all eight children
  for (unsigned i = 0; i < 8; ++i) {
    if (from_leaf) {
      // A coarse leaf of `from` over finer detail of `to`: it merges into every child, and fills
      // the children `to` does not know.
      if (!dst.nodeChildExists(to, i)) {
        dst.createNodeChild(to, i)->setLogOdds(from->getLogOdds());
      } else {
        mergeNodes(dst, dst.getNodeChild(to, i), src, from);
      }
      continue;
    }
    if (!src.nodeChildExists(from, i)) continue;
    const octomap::OcTreeNode* f = src.getNodeChild(from, i);
    if (!dst.nodeChildExists(to, i)) {
      copySubtree(dst, dst.createNodeChild(to, i), src, f);
    } else {
      mergeNodes(dst, dst.getNodeChild(to, i), src, f);
    }
  }
}

std::unique_ptr<octomap::OcTree> readTree(const std::string& blob, const RegionKey& key) {
  std::istringstream in(blob);
  std::unique_ptr<octomap::AbstractOcTree> read(octomap::AbstractOcTree::read(in));
  auto* tree = dynamic_cast<octomap::OcTree*>(read.get());
  if (tree == nullptr)
    throw StoreError(StoreError::Kind::kCorrupt, "obstacle region (" + std::to_string(key.rx) +
                                                     ", " + std::to_string(key.ry) +
                                                     "): a writer's blob is not an OctoMap OcTree");
  read.release();
  return std::unique_ptr<octomap::OcTree>(tree);
}

}  // namespace

ObstacleRegion mergeWriterRegions(std::vector<WriterRegion> rows) {
  std::sort(rows.begin(), rows.end(),
            [](const WriterRegion& a, const WriterRegion& b) { return a.writer < b.writer; });
  ObstacleRegion out = rows.front().region;
  if (rows.size() == 1) return out;
  const RegionKey key = out.key;
  auto first = readTree(out.octree, key);
  MergeTree merged(first->getResolution());
  merged.setClampingThresMin(first->getClampingThresMin());
  merged.setClampingThresMax(first->getClampingThresMax());
  merged.setProbHit(first->getProbHit());
  merged.setProbMiss(first->getProbMiss());
  merged.setOccupancyThres(first->getOccupancyThres());
  for (const WriterRegion& row : rows) {
    out.updated_s = std::max(out.updated_s, row.region.updated_s);
    if (row.region.octree.empty()) continue;
    auto tree = readTree(row.region.octree, key);
    if (std::abs(tree->getResolution() - merged.getResolution()) > 1e-9)
      throw StoreError(StoreError::Kind::kCorrupt, "obstacle region (" + std::to_string(key.rx) +
                                                       ", " + std::to_string(key.ry) +
                                                       "): writers wrote different resolutions");
    if (tree->getRoot() == nullptr) continue;
    if (merged.rootNode() == nullptr) {
      merged.makeRoot();
      copySubtree(merged, merged.rootNode(), *tree, tree->getRoot());
    } else {
      mergeNodes(merged, merged.rootNode(), *tree, tree->getRoot());
    }
  }
  merged.updateInnerOccupancy();
  merged.prune();
  std::ostringstream blob;
  merged.write(blob);
  out.octree = std::move(blob).str();
  return out;
}

}  // namespace terragrid::store
