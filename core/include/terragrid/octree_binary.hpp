#pragma once
// The .bt format of OctoMap, written pruned from a const tree.
//
// OctoMap's writeBinary() prunes the tree it writes (so it changes the live tree) and its
// writeBinaryConst() writes every node unpruned; both also print progress on stderr. This
// writes, without changing the tree and without printing, the bytes writeBinary() would write:
// the maximum-likelihood tree (occupied / free by the occupancy threshold) in which a node whose
// eight children are all leaves of the same state is itself a leaf. OctoMap's readBinary() reads
// it like any .bt.
#include <octomap/OcTree.h>

#include <string>

namespace terragrid {

std::string prunedBinaryTree(const octomap::OcTree& tree);

}  // namespace terragrid
