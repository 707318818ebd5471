#include "terragrid/octree_file_voxels.hpp"

#include <octomap/OcTree.h>

#include <sstream>
#include <stdexcept>

namespace terragrid {

std::vector<float> occupiedVoxelsInFile(const std::string& bt, const Eigen::Vector3d& origin) {
  std::vector<float> out;
  if (bt.empty()) return out;
  std::istringstream in(bt);
  octomap::OcTree tree(0.1);  // readBinary takes the file's resolution
  if (!tree.readBinary(in)) throw std::invalid_argument("not an OctoMap .bt file");
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    if (!tree.isNodeOccupied(*it)) continue;
    out.push_back(static_cast<float>(it.getX() + origin.x()));
    out.push_back(static_cast<float>(it.getY() + origin.y()));
    out.push_back(static_cast<float>(it.getZ() + origin.z()));
    out.push_back(static_cast<float>(it.getSize()));
  }
  return out;
}

}  // namespace terragrid
