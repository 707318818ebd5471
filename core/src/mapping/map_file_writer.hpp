#pragma once
// One OctoMap file (.ot: OcTree::write; .bt: OcTree::writeBinary, maximum likelihood and pruned)
// of the whole obstacle map written region by region, never the whole map's tree in memory.
//
// A region (side 2^k voxels) is a whole node column of the file's tree: the nodes at the region
// depth 16 - k with the region's x and y, one per z slot that holds anything. The file is the
// nodes above the regions (their values the maximum of their children's, as updateInnerOccupancy
// gives), and below them each region's nodes, depth-first in child order. So each region's tree
// is built alone (the caller: live leaves and that region's stored leaves, nothing else), each of
// its column nodes ("slices") written at once into a SpillBuffer and only a small record kept;
// finish() then writes the header (its size line the node count), the nodes above the regions,
// and splices in the slices' bytes.
//
// The .bt's pruning is OctoMap's prune(): bottom up one depth at a time from depth 15, stopping
// at the first depth where nothing in the whole tree merged (on the 21 km map: depth 9 or 10,
// below the regions' 8). That stop is global, so each slice is kept unmerged (its
// maximum-likelihood records, 2 bytes per inner node) with its merges counted per depth as if
// nothing stopped; finish() knows the stop and merges each slice up to it on the way out.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <functional>
#include <string>
#include <vector>

#include <octomap/OcTree.h>

namespace terragrid {

using FileSink = std::function<void(const char*, std::size_t)>;

// Bytes kept to be read back once: in memory up to `memory_limit`, then all of them in an
// unlinked temporary file in $TMPDIR or /tmp (openTemporaryFile), so that the page cache holds
// them, not the process.
class SpillBuffer {
 public:
  explicit SpillBuffer(std::size_t memory_limit) : limit_(memory_limit) {}
  ~SpillBuffer();
  SpillBuffer(const SpillBuffer&) = delete;
  SpillBuffer& operator=(const SpillBuffer&) = delete;
  std::uint64_t size() const { return size_; }
  // Appends and returns the offset of the first byte. Throws std::runtime_error when the
  // temporary file cannot be made or written.
  std::uint64_t append(const char* data, std::size_t n);
  // Hands bytes [offset, offset + n) to `out`, in pieces.
  void emit(std::uint64_t offset, std::uint64_t n, const FileSink& out);
  void clear();

 private:
  std::size_t limit_;
  std::string memory_;
  std::FILE* file_ = nullptr;
  std::uint64_t size_ = 0;
  std::vector<char> piece_;
};

class MapFileWriter {
 public:
  // `params`: resolution, occupancy threshold and clamping of the file's tree; `region_depth`:
  // the depth of a node one region wide (2..15).
  MapFileWriter(const octomap::OcTree& params, bool full, unsigned region_depth);

  // Region (rx, ry)'s tree: its leaves only, in the region's own keys (its corner at x and y key
  // 32768, z as in the file), none wider than the region, inner values updated
  // (updateInnerOccupancy). Regions may come in any order, each once per pass.
  void addRegion(std::int64_t rx, std::int64_t ry, const octomap::OcTree& tree);

  // The file, keys shifted as exportMap's: region rx is at file x keys (rx - shift_rx) * side +
  // 32768; regions outside the key range are left out.
  void finish(std::int64_t shift_rx, std::int64_t shift_ry, const FileSink& out);

 private:
  struct Slice {
    std::int64_t rx = 0, ry = 0;
    std::uint32_t z = 0;     // the slice's z index at the region depth
    float value = 0.f;       // .ot: its log-odds; .bt: its maximum-likelihood value
    std::uint8_t state = 0;  // .bt: its 2-bit code as a child (0b11: inner)
    std::uint64_t nodes = 0, offset = 0, bytes = 0;
    std::uint64_t code = 0;  // Morton code of its file x, y, z index (finish)
  };
  struct Coded {
    std::uint8_t state;
    float ml;
    std::uint64_t nodes;
  };
  void putOt(const octomap::OcTreeNode* node, std::uint64_t& nodes);
  Coded putBt(const octomap::OcTreeNode* node, unsigned depth);
  void collect(const octomap::OcTree& tree, const octomap::OcTreeNode* node, unsigned depth,
               std::uint32_t z, std::int64_t rx, std::int64_t ry);

  const octomap::OcTree& params_;
  const bool full_;
  const unsigned depth_;  // region depth
  const float occupied_, ml_max_, ml_min_;
  const octomap::OcTree* tree_ = nullptr;  // the region being added
  std::uint64_t merged_[17] = {};          // .bt: merges per depth in the slices, unstopped
  std::vector<Slice> slices_;
  std::string bytes_;  // the slice being written
  SpillBuffer spill_;
};

}  // namespace terragrid
