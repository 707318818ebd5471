#pragma once
// A region's OctoMap .ot file written straight from the live tree: the bytes that copying the
// region's leaves into a tree of its own, updating that tree's inner occupancy and writing it
// (OcTree::write) give, without the copy. A checkpoint on a revisit held the copy (up to ~4 MiB of
// nodes for a region seen twice) beside the file, the SQLite write and the live tree itself
// (docs/benchmarks.md, sixteenth session); walking the live nodes under the shared lock needs
// none of it. Inner values are not taken from the live tree but recomputed, child by child, as
// updateInnerOccupancy computes them (the maximum of the children's log-odds), so a live inner
// node left stale cannot change the file.
#include <cstddef>
#include <functional>
#include <string>

#include <octomap/OcTree.h>

namespace terragrid {

// The column of `tree` over the x keys [kx0, kx0 + side) and y keys [ky0, ky0 + side), every z,
// where side is the width of a node of depth `column_depth` and kx0, ky0 are multiples of it:
// written into `out` (its old bytes replaced; its capacity kept when it holds the file) as the
// .ot of a tree holding only the column's leaves with their x and y keys moved so that the
// column's corner is at key 32768 (z keys unchanged), leaves wider than the column cut into
// column-wide nodes. Returns the file's node count; 0 (and `out` empty) when the column holds no
// leaf.
std::size_t writeRegionOt(const octomap::OcTree& tree, unsigned column_depth, long kx0, long ky0,
                          std::string& out);

// The same file in pieces, never whole in memory: `begin` gets the file's size once, then `write`
// gets (offset, bytes, count) pieces of about `piece_bytes` in order, and, between them, a few
// 4-byte patches of bytes given earlier (the value of an inner node whose subtree outgrew a
// piece: OcTree::write puts a node's value before its children, and the walk knows it only after
// them). Writing every piece at its offset gives writeRegionOt's bytes. Returns the node count;
// 0 (nothing called) when the column holds no leaf. A checkpoint streams a region into its stored
// row so (MapStore's RegionSource::stream), holding a piece instead of the region's file.
std::size_t streamRegionOt(const octomap::OcTree& tree, unsigned column_depth, long kx0, long ky0,
                           std::size_t piece_bytes, const std::function<void(std::size_t)>& begin,
                           const std::function<void(std::size_t, const char*, std::size_t)>& write);

}  // namespace terragrid
