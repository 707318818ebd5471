#pragma once
// The occupied leaves of an OctoMap .bt file (as ObstacleOctree::exportMap and
// MapKeeper::octreeFile write them), for the 2-D occupancy grid: what the live tree and the
// store hold for a box, through one format.
#include <Eigen/Core>
#include <string>
#include <vector>

namespace terragrid {

// x, y, z (centre, map frame: the file's coordinates plus `origin`) and edge length per occupied
// leaf, four floats each, in the tree's own (deterministic) order. Empty for an empty file;
// throws std::invalid_argument for bytes that are not a .bt.
std::vector<float> occupiedVoxelsInFile(const std::string& bt, const Eigen::Vector3d& origin);

}  // namespace terragrid
