#pragma once
// The leaves of an OctoMap .ot file (OcTree::write, as stored obstacle regions are kept) near a
// key box, read straight from the bytes: no tree is built. A reader of a small box of a stored
// region (the occupancy of /terrain/height far behind the vehicle asks for 7 x 7 cells) otherwise
// parsed the whole region into an OcTree per request: ~280 KB of nodes allocated and freed to
// use a handful of them. The walk still passes over every node's 5 bytes (the format stores no
// subtree sizes), but only the nodes over the box are looked at.
// OcTreeKey.h uses these without including them.
#include <cstddef>
#include <cstdint>
#include <vector>
// clang-format off
#include <octomap/OcTreeKey.h>
// clang-format on

#include <functional>
#include <string>

namespace terragrid {

// Calls `leaf(key, depth, log_odds)` for every leaf of the file whose keys overlap [lo, hi]
// (inclusive, per axis), in the order OctoMap's leaf iterator visits them, with the key and
// depth that iterator reports (getKey(), getDepth()). Throws std::invalid_argument when the
// bytes are not an OcTree of `resolution` (within 1e-9), or are cut short; an empty string or
// a tree of size 0 has no leaves.
void forEachOtLeafInBox(
    const std::string& ot, double resolution, const octomap::OcTreeKey& lo,
    const octomap::OcTreeKey& hi,
    const std::function<void(const octomap::OcTreeKey&, unsigned, float)>& leaf);

}  // namespace terragrid
