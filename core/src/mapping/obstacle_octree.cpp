#include "terragrid/obstacle_octree.hpp"

#include <octomap/OcTree.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <functional>
#include <iterator>
#include <limits>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <shared_mutex>
#include <sstream>
#include <thread>
#ifdef __linux__
#include <pthread.h>
#endif

#include "map_file_writer.hpp"
#include "ot_leaf_reader.hpp"
#include "region_ot_writer.hpp"
#include "terragrid/activity_spans.hpp"
#include "terragrid/background_thread.hpp"
#include "terragrid/label.hpp"
#include "terragrid/octree_binary.hpp"
#include "terragrid/octree_file_origin.hpp"
#include "terragrid/wait_account.hpp"

namespace terragrid {
namespace {

using Clock = std::chrono::steady_clock;

double msSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

// OctoMap keys packed into 48 bits, for a flat hash set much faster than OctoMap's KeySet.
std::uint64_t packKey(const octomap::OcTreeKey& k) {
  return std::uint64_t{k.k[0]} | (std::uint64_t{k.k[1]} << 16) | (std::uint64_t{k.k[2]} << 32);
}
octomap::OcTreeKey unpackKey(std::uint64_t v) {
  return octomap::OcTreeKey(static_cast<octomap::key_type>(v & 0xffff),
                            static_cast<octomap::key_type>((v >> 16) & 0xffff),
                            static_cast<octomap::key_type>((v >> 32) & 0xffff));
}

// Z-order (Morton) code of a packed key: keys sorted by it are visited depth-first, so
// consecutive tree descents share their path and stay in cache (~4× faster than hash order).
std::uint64_t spreadBits(std::uint64_t v) {
  v &= 0xffff;
  v = (v | (v << 16)) & 0x0000ff0000ffull;
  v = (v | (v << 8)) & 0x00f00f00f00full;
  v = (v | (v << 4)) & 0x0c30c30c30c3ull;
  v = (v | (v << 2)) & 0x249249249249ull;
  return v;
}
std::uint64_t mortonOf(std::uint64_t packed) {
  return spreadBits(packed) | (spreadBits(packed >> 16) << 1) | (spreadBits(packed >> 32) << 2);
}
// The inverse of spreadBits: every third bit from bit 0 packed into 16 bits.
std::uint64_t compactBits(std::uint64_t v) {
  v &= 0x249249249249ull;
  v = (v | (v >> 2)) & 0x0c30c30c30c3ull;
  v = (v | (v >> 4)) & 0x00f00f00f00full;
  v = (v | (v >> 8)) & 0x0000ff0000ffull;
  v = (v | (v >> 16)) & 0xffffull;
  return v;
}

// A packed key with its Z-order code (the sort key).
struct MortonKey {
  std::uint64_t morton;
  std::uint64_t key;
};

// Sorts by Z-order code: least significant digit first, 8 bits a pass over the codes' 48 bits
// (std::sort of the same pairs was ~9 % of the worker's CPU). Codes are unique per key, so the
// order is the one any sort gives. A pass whose digit is the same in every code is skipped: the
// keys of one update lie close together and share their high bits.
void sortByMorton(std::vector<MortonKey>& v, std::vector<MortonKey>& scratch) {
  constexpr unsigned kPasses = 6;
  std::array<std::array<std::size_t, 256>, kPasses> counts{};
  for (const MortonKey& e : v)
    for (unsigned p = 0; p < kPasses; ++p) ++counts[p][(e.morton >> (8 * p)) & 0xff];
  scratch.resize(v.size());
  for (unsigned p = 0; p < kPasses; ++p) {
    std::array<std::size_t, 256>& c = counts[p];
    if (v.empty() || c[(v.front().morton >> (8 * p)) & 0xff] == v.size()) continue;
    std::size_t at = 0;
    for (std::size_t& n : c) {
      const std::size_t here = n;
      n = at;
      at += here;
    }
    for (const MortonKey& e : v) scratch[c[(e.morton >> (8 * p)) & 0xff]++] = e;
    v.swap(scratch);
  }
}

// Open addressing, linear probing over 64-bit words whose low 48 bits are a packed key (the
// all-ones word is the empty slot: no 48-bit key has it). The table of KeySet and CellStates;
// what a word holds above its key is theirs.
class ProbedWords {
 public:
  static constexpr std::uint64_t kEmpty = ~std::uint64_t{0};
  static constexpr std::uint64_t kKeyBits = (std::uint64_t{1} << 48) - 1;
  ProbedWords() { rehash(kInitialSlots); }
  void clear() {
    std::fill(slots_.begin(), slots_.end(), kEmpty);
    size_ = 0;
  }
  std::size_t size() const { return size_; }
  // The slot of `key`'s word, or the empty slot where it would go.
  std::size_t find(std::uint64_t key) const {
    std::size_t i = slot(key);
    while (slots_[i] != kEmpty && (slots_[i] & kKeyBits) != key) i = (i + 1) & mask_;
    return i;
  }
  // The word of `key`, added as `key` itself (nothing above it) when it was missing; valid until
  // the next call. `added` says which.
  std::uint64_t& word(std::uint64_t key, bool& added) {
    if ((size_ + 1) * 2 > slots_.size()) rehash(slots_.size() * 2);
    const std::size_t i = find(key);
    added = slots_[i] == kEmpty;
    if (added) {
      slots_[i] = key;
      ++size_;
    }
    return slots_[i];
  }
  bool contains(std::uint64_t key) const { return slots_[find(key)] != kEmpty; }
  const std::vector<std::uint64_t>& words() const { return slots_; }
  std::size_t capacity() const { return slots_.size(); }
  // The table at the smallest power of two (at least the first one) that holds `keys` words
  // without growing, with one doubling to spare; what it holds stays.
  void shrinkFor(std::size_t keys) {
    std::size_t capacity = kInitialSlots;
    while (capacity < 4 * keys + 4) capacity *= 2;
    if (capacity < slots_.size()) rehash(capacity);
  }
  static constexpr std::size_t kInitialSlots = std::size_t{1} << 16;

 private:
  std::size_t slot(std::uint64_t key) const {
    return static_cast<std::size_t>((key * 0x9E3779B97F4A7C15ull) >> shift_) & mask_;
  }
  void rehash(std::size_t capacity) {
    std::vector<std::uint64_t> old;
    old.swap(slots_);
    slots_.assign(capacity, kEmpty);
    mask_ = capacity - 1;
    shift_ = 64 - static_cast<int>(std::log2(static_cast<double>(capacity)));
    size_ = 0;
    for (std::uint64_t w : old)
      if (w != kEmpty) {
        slots_[find(w & kKeyBits)] = w;
        ++size_;
      }
  }
  std::vector<std::uint64_t> slots_;
  std::size_t mask_ = 0;
  int shift_ = 48;
  std::size_t size_ = 0;
};

// A set of packed keys.
class KeySet {
 public:
  void clear() { table_.clear(); }
  bool insert(std::uint64_t key) {
    bool added = false;
    table_.word(key, added);
    return added;
  }
  bool contains(std::uint64_t key) const { return table_.contains(key); }
  std::size_t size() const { return table_.size(); }
  ProbedWords& table() { return table_; }
  std::vector<MortonKey>& scratch() { return scratch_; }
  template <typename F>
  void forEach(F&& f) const {
    for (std::uint64_t v : table_.words())
      if (v != ProbedWords::kEmpty) f(v);
  }
  // The keys `keep` accepts in Z-order (see mortonOf), each with its Z-order code, into `out`.
  template <typename Keep>
  void sortedInto(std::vector<MortonKey>& out, Keep&& keep) const {
    out.clear();
    for (std::uint64_t v : table_.words())
      if (v != ProbedWords::kEmpty && keep(v)) out.push_back({mortonOf(v), v});
    sortByMorton(out, scratch_);
  }

 private:
  ProbedWords table_;
  mutable std::vector<MortonKey> scratch_;
};

// The depth-14 cells of one update and what is known of them, in one table (one probe per ray
// step instead of three: a set each of detailed, plain and freed cells). The state sits in the
// 16 bits above a packed key's 48.
class CellStates {
 public:
  enum State : std::uint64_t { kUnknown = 0, kDetailed = 1, kPlain = 2, kFreed = 3 };
  static constexpr std::uint64_t kKeyBits = ProbedWords::kKeyBits;
  void clear() { table_.clear(); }
  // The state word of `key` (its key, state kUnknown, when it was missing); valid until the next
  // call.
  std::uint64_t& word(std::uint64_t key) {
    bool added = false;
    return table_.word(key, added);
  }
  ProbedWords& table() { return table_; }
  std::vector<MortonKey>& scratch() { return scratch_; }
  static State stateOf(std::uint64_t word) { return static_cast<State>(word >> 48); }
  static void set(std::uint64_t& word, State s) { word = (word & kKeyBits) | (s << 48); }
  // The cells in state `s`, Z-ordered, into `out`.
  void sortedInto(std::vector<MortonKey>& out, State s) const {
    out.clear();
    for (std::uint64_t w : table_.words())
      if (w != ProbedWords::kEmpty && stateOf(w) == s)
        out.push_back({mortonOf(w & kKeyBits), w & kKeyBits});
    sortByMorton(out, scratch_);
  }

 private:
  ProbedWords table_;
  mutable std::vector<MortonKey> scratch_;
};

// Where a node's box lies against a region.
enum class Overlap { kOutside, kPartial, kInside };

constexpr unsigned kTreeDepth = 16;
constexpr octomap::key_type kTreeMaxVal = 32768;
// Free space away from any detail is kept 2 levels up: 4 × 4 × 4 voxels per leaf.
constexpr unsigned kCoarseShift = 2;
constexpr unsigned kCoarseDepth = kTreeDepth - kCoarseShift;
// Free space at its bound is merged (MapTree::pruneFree: in every update's refresh of the nodes it
// touched, and in a loaded region) into leaves of at most 8 × 8 × 8 coarse cells (6.4 m at 0.2 m):
// no wider than a part of a 51.2 m region cut 8 per side (loadRegionParts), so that its parts
// loaded one by one give the tree a whole load gives.
constexpr unsigned kPruneDepth = kCoarseDepth - 3;
// Detail crossed on the way is walked at full resolution by every 8th free-space ray (measured:
// 1 → 185k fine voxels and ~2× the insert time per KITTI scan, 8 → 55k; bench_server_octree).
constexpr std::size_t kDetailRayStride = 8;
// Scans of a merged update whose free space is cast (the newest ones).
constexpr std::size_t kRayScansPerUpdate = 2;

// The OcTree with subtree deletion that frees every node and child array (OctoMap's own
// deleteNode leaks the child arrays of the inner nodes it removes).
class MapTree : public octomap::OcTree {
 public:
  using octomap::OcTree::OcTree;

  // Adds `log_odds` to the depth-14 node containing `key`, creating it as a coarse leaf when
  // missing. A node that has finer children is left alone (the caller walks those at full
  // resolution). Returns whether a node was updated. Inner nodes are left stale (lazy).
  bool updateCoarse(const octomap::OcTreeKey& key, float log_odds) {
    if (root == nullptr) {
      root = new octomap::OcTreeNode();
      ++tree_size;
    }
    octomap::OcTreeNode* node = root;
    bool created = false;  // nodes made on this descent are inner nodes, not coarser leaves
    for (unsigned depth = 0; depth < kCoarseDepth; ++depth) {
      const unsigned pos = octomap::computeChildIdx(key, static_cast<int>(kTreeDepth - 1 - depth));
      if (!nodeChildExists(node, pos)) {
        if (depth > 0 && !created && !nodeHasChildren(node)) {
          // A coarser leaf (free space merged at its bound, pruneFree) that the update
          // cannot change: left whole, as OctoMap's updateNode stops at a clamped leaf.
          if (log_odds <= 0.f && node->getLogOdds() <= getClampingThresMinLog()) return true;
          expandNode(node);  // a coarser leaf: refine it, its value goes to the children
        } else {
          createNodeChild(node, pos);
          created = true;
        }
      }
      node = getNodeChild(node, pos);
    }
    if (nodeHasChildren(node)) return false;
    updateNodeLogOdds(node, log_odds);
    return true;
  }

  // Sets the node of depth `depth` containing `key` to `log_odds` as a leaf, creating the path to
  // it; false (and nothing changed) when the tree already has a node there or above it (a
  // known voxel, or finer detail). Inner nodes are left stale (the caller updates them).
  bool setUnknownAtDepth(const octomap::OcTreeKey& key, unsigned depth, float log_odds) {
    if (root == nullptr) {
      root = new octomap::OcTreeNode();
      ++tree_size;
    } else if (!nodeHasChildren(root)) {
      return false;  // the whole tree is one known leaf
    }
    octomap::OcTreeNode* node = root;
    bool created = false;
    for (unsigned d = 0; d < depth; ++d) {
      const unsigned pos = octomap::computeChildIdx(key, static_cast<int>(kTreeDepth - 1 - d));
      if (!nodeChildExists(node, pos)) {
        createNodeChild(node, pos);
        created = true;
      } else if (!created && d + 1 <= depth) {
        octomap::OcTreeNode* child = getNodeChild(node, pos);
        if (!nodeHasChildren(child)) return false;  // a known leaf covers the key
        if (d + 1 == depth) return false;           // the node exists (with detail)
      }
      node = getNodeChild(node, pos);
    }
    node->setLogOdds(log_odds);
    return true;
  }

  // Deletes every node whose box is inside the region (per `classify(centre, half_size)`);
  // returns the leaves deleted. `step()` is called before each node is freed and may release and
  // retake the tree lock (the caller keeps other writers out meanwhile); when it returns false
  // the deletion stops there, leaving a valid tree (a node whose children are all gone reads as
  // a leaf). A region covering the whole tree moves the tree into `graveyard` in O(1), so that
  // the caller frees it after letting go of the lock.
  template <typename Classify, typename Step>
  std::size_t deleteRegion(Classify&& classify, Step&& step, MapTree& graveyard) {
    octomap::OcTreeNode* root = getRoot();
    if (root == nullptr) return 0;
    const octomap::OcTreeKey root_key(kTreeMaxVal, kTreeMaxVal, kTreeMaxVal);
    std::size_t deleted = 0;
    const Overlap o = classify(keyToCoord(root_key, 0), getNodeSize(0) / 2.0);
    if (o == Overlap::kOutside) return 0;
    if (o == Overlap::kInside) {
      deleted = getNumLeafNodes();
      moveInto(graveyard);
      return deleted;
    }
    bool going = true;
    if (visit(root, 0, root_key, classify, step, deleted, going)) moveInto(graveyard);
    return deleted;
  }

  // Recomputes the inner nodes of every node at depth `depth` whose x-y column contains `key`
  // (a region: all z), bottom up, then their ancestors up to the root; on the way, eight sibling
  // leaves of one value at the clamping minimum become their parent (OctoMap's pruneNode, for
  // free space at its bound only: no update can change such a leaf, and every finest voxel keeps
  // its value), within those nodes. `step()` as in deleteRegion (it may release the lock; no
  // other writer runs); stops when it returns false.
  template <typename Step>
  void refreshInner(const octomap::OcTreeKey& key, unsigned depth, Step&& step) {
    if (root == nullptr) return;
    std::vector<std::pair<octomap::OcTreeNode*, unsigned>> path;  // ancestors, root first
    std::vector<octomap::OcTreeNode*> columns;                    // nodes at `depth`
    collectColumn(root, 0, octomap::OcTreeKey(kTreeMaxVal, kTreeMaxVal, kTreeMaxVal), key, depth,
                  path, columns);
    bool going = true;
    for (octomap::OcTreeNode* node : columns) {
      refreshSubtree(node, depth, step, going);
      if (!going) return;
    }
    for (auto it = path.rbegin(); it != path.rend(); ++it)
      if (nodeHasChildren(it->first)) it->first->updateOccupancyChildren();
  }

  // Applies one log-odds update to each finest voxel of a Z-ordered key list, exactly as
  // OctoMap's updateNode(key, update, lazy_eval = true) for each in turn (the early stop at a
  // clamped leaf, a pruned leaf expanded, missing nodes created), but each descent starts where
  // it leaves the previous key's path instead of at the root, and the clamping test reads the
  // leaf that descent reaches instead of a search of its own (the searches were ~10 % of the
  // worker's CPU). The tree must not lose nodes between two calls (one writer: write_mutex).
  class SortedUpdater {
   public:
    SortedUpdater(MapTree& tree, float log_odds) : tree_(tree), update_(log_odds) {}
    void update(std::uint64_t morton, const octomap::OcTreeKey& key) {
      unsigned d = 0;
      if (reached_ > 0) {
        const std::uint64_t differ = morton ^ previous_;
        // The deepest node both paths share: the first depth whose child index differs.
        const unsigned shared =
            differ == 0 ? kTreeDepth
                        : kTreeDepth - 1 - static_cast<unsigned>(63 - __builtin_clzll(differ)) / 3;
        d = std::min(shared, reached_);
      }
      previous_ = morton;
      bool created = false;  // whether path_[d] was made by this descent
      if (tree_.root == nullptr) {
        tree_.root = new octomap::OcTreeNode();
        ++tree_.tree_size;
        created = true;
        d = 0;
      }
      if (d == 0) path_[0] = tree_.root;
      octomap::OcTreeNode* node = path_[d];
      // Down through the nodes that exist: the leaf a search would find.
      while (d < kTreeDepth) {
        const unsigned pos = octomap::computeChildIdx(key, static_cast<int>(kTreeDepth - 1 - d));
        if (!tree_.nodeChildExists(node, pos)) break;
        node = tree_.getNodeChild(node, pos);
        path_[++d] = node;
      }
      reached_ = d;
      if (!created && (d == kTreeDepth || !tree_.nodeHasChildren(node))) {
        const float v = node->getLogOdds();
        if ((update_ >= 0 && v >= tree_.getClampingThresMaxLog()) ||
            (update_ <= 0 && v <= tree_.getClampingThresMinLog()))
          return;  // no change: the leaf is at its bound
      }
      // On down as updateNodeRecurs goes: a pruned leaf is expanded, a missing child created.
      while (d < kTreeDepth) {
        const unsigned pos = octomap::computeChildIdx(key, static_cast<int>(kTreeDepth - 1 - d));
        bool made = false;
        if (!tree_.nodeChildExists(node, pos)) {
          if (!tree_.nodeHasChildren(node) && !created) {
            tree_.expandNode(node);
          } else {
            tree_.createNodeChild(node, pos);
            made = true;
          }
        }
        created = made;
        node = tree_.getNodeChild(node, pos);
        path_[++d] = node;
      }
      reached_ = d;
      tree_.updateNodeLogOdds(node, update_);
    }

   private:
    MapTree& tree_;
    float update_;
    std::array<octomap::OcTreeNode*, kTreeDepth + 1> path_{};  // the last descent, root first
    unsigned reached_ = 0;  // depth of its deepest node (0: start at the root)
    std::uint64_t previous_ = 0;
  };

  // Recomputes every inner node below the root that lies on the path of one of the finest keys
  // whose Z-order codes are [first, last) (sorted), children before their parent: the nodes a
  // search for each key's ancestor at every depth finds, each visited once in one descent (the
  // ancestor sets per depth, their sorts and the searches from the root cost ~20 % of the
  // worker's CPU). A node without children on the way ends that path. `step()` as in
  // deleteRegion; returns false when it asked to stop. The root is left to the caller.
  template <typename Step>
  bool refreshAncestors(const std::uint64_t* first, const std::uint64_t* last, Step& step) {
    if (root == nullptr || first == last) return true;
    return refreshPath(root, 0, first, last, step);
  }

  // getNumLeafNodes(), calling `pause()` every kPauseEvery nodes (the worker's hold-off
  // checkpoint: the walk of a 2M-node tree takes tens of ms).
  template <typename Pause>
  std::size_t countLeaves(Pause&& pause) const {
    if (root == nullptr) return 0;
    std::size_t visited = 0;
    return countLeaves(root, pause, visited);
  }

  // Whether refreshes merge free space at its bound (pruneFree); on unless set off (the tests'
  // reference: the tree as it was before the merge, every finest voxel the same).
  void setMergeFree(bool on) { merge_free_ = on; }

  // Hands the whole tree to `to` (which must be empty) in O(1); this tree is empty afterwards.
  void moveInto(MapTree& to) {
    std::swap(root, to.root);
    std::swap(tree_size, to.tree_size);
    size_changed = true;
    to.size_changed = true;
  }

 private:
  bool merge_free_ = true;

  template <typename Pause>
  std::size_t countLeaves(const octomap::OcTreeNode* node, Pause& pause,
                          std::size_t& visited) const {
    constexpr std::size_t kPauseEvery = 4096;
    if (++visited % kPauseEvery == 0) pause();
    if (!nodeHasChildren(node)) return 1;
    std::size_t leaves = 0;
    for (unsigned i = 0; i < 8; ++i)
      if (nodeChildExists(node, i)) leaves += countLeaves(getNodeChild(node, i), pause, visited);
    return leaves;
  }

  template <typename Step>
  bool refreshPath(octomap::OcTreeNode* node, unsigned depth, const std::uint64_t* first,
                   const std::uint64_t* last, Step& step) {
    if (!nodeHasChildren(node)) return true;
    if (depth + 1 < kTreeDepth) {
      // A Z-order code holds the child index of every depth, root first (3 bits each: x, y, z
      // as computeChildIdx); the codes under one child are contiguous.
      const unsigned shift = 3 * (kTreeDepth - 1 - depth);
      while (first != last) {
        const unsigned i = static_cast<unsigned>(*first >> shift) & 7u;
        const std::uint64_t* end = std::partition_point(first, last, [&](std::uint64_t m) {
          return (static_cast<unsigned>(m >> shift) & 7u) == i;
        });
        if (nodeChildExists(node, i) &&
            !refreshPath(getNodeChild(node, i), depth + 1, first, end, step))
          return false;
        first = end;
      }
    }
    if (depth == 0) return true;
    if (!step()) return false;
    if (depth < kPruneDepth || !pruneFree(node)) node->updateOccupancyChildren();
    return true;
  }

  // The nodes at `depth` in the x-y column of `key` (every z), and their ancestors.
  void collectColumn(octomap::OcTreeNode* node, unsigned d, const octomap::OcTreeKey& node_key,
                     const octomap::OcTreeKey& key, unsigned depth,
                     std::vector<std::pair<octomap::OcTreeNode*, unsigned>>& path,
                     std::vector<octomap::OcTreeNode*>& columns) {
    if (d == depth) {
      columns.push_back(node);
      return;
    }
    if (!nodeHasChildren(node)) return;
    path.emplace_back(node, d);
    const octomap::key_type offset = kTreeMaxVal >> (d + 1);
    const unsigned bit = kTreeDepth - 1 - d;
    for (unsigned i = 0; i < 8; ++i) {
      // Child i: bit 0 x, bit 1 y, bit 2 z (computeChildIdx); only the column's x and y.
      if (((i & 1u) != 0) != (((key.k[0] >> bit) & 1u) != 0)) continue;
      if (((i & 2u) != 0) != (((key.k[1] >> bit) & 1u) != 0)) continue;
      if (!nodeChildExists(node, i)) continue;
      octomap::OcTreeKey child_key;
      octomap::computeChildKey(i, offset, node_key, child_key);
      collectColumn(getNodeChild(node, i), d + 1, child_key, key, depth, path, columns);
    }
  }

  template <typename Step>
  void refreshSubtree(octomap::OcTreeNode* node, unsigned depth, Step& step, bool& going) {
    if (!nodeHasChildren(node)) return;
    for (unsigned i = 0; i < 8 && going; ++i)
      if (nodeChildExists(node, i)) refreshSubtree(getNodeChild(node, i), depth + 1, step, going);
    if (!going || !(going = step())) return;
    if (depth < kPruneDepth || !pruneFree(node)) node->updateOccupancyChildren();
  }

  // `node`'s eight children, all leaves of one value at the clamping minimum, merged into it
  // (it becomes a leaf of that value); false, and nothing changed, otherwise (or when merging is
  // off, setMergeFree).
  bool pruneFree(octomap::OcTreeNode* node) {
    if (!merge_free_) return false;
    const float bound = getClampingThresMinLog();
    for (unsigned i = 0; i < 8; ++i) {
      if (!nodeChildExists(node, i)) return false;
      const octomap::OcTreeNode* child = getNodeChild(node, i);
      if (nodeHasChildren(child) || child->getLogOdds() > bound) return false;
    }
    return pruneNode(node);  // OctoMap's own test (equal values) and merge
  }

  // Returns true when `node` ended up without children and must itself go. `going` turns false
  // once step() asked to stop; the rest of the walk then only leaves the tree valid.
  template <typename Classify, typename Step>
  bool visit(octomap::OcTreeNode* node, unsigned depth, const octomap::OcTreeKey& key,
             Classify& classify, Step& step, std::size_t& deleted, bool& going) {
    if (!nodeHasChildren(node)) {
      if (depth >= kTreeDepth) return false;  // partial at the finest level: keep
      expandNode(node);                       // a pruned leaf across the border
    }
    const octomap::key_type offset = kTreeMaxVal >> (depth + 1);
    for (unsigned i = 0; i < 8 && going; ++i) {
      if (!nodeChildExists(node, i)) continue;
      octomap::OcTreeKey child_key;
      octomap::computeChildKey(i, offset, key, child_key);
      const octomap::point3d centre = keyToCoord(child_key, depth + 1);
      const Overlap o = classify(centre, getNodeSize(depth + 1) / 2.0);
      if (o == Overlap::kOutside) continue;
      octomap::OcTreeNode* child = getNodeChild(node, i);
      if (o == Overlap::kInside) {
        deleteChild(node, i, step, deleted, going);
      } else if (depth + 1 >= kTreeDepth) {
        // A finest voxel across the border: its centre decides.
        if (classify(centre, 0.0) == Overlap::kInside) deleteChild(node, i, step, deleted, going);
      } else if (visit(child, depth + 1, child_key, classify, step, deleted, going)) {
        deleteChild(node, i, step, deleted, going, true);
      }
    }
    if (!nodeHasChildren(node)) return true;
    node->updateOccupancyChildren();
    return false;
  }

  // Frees the child's subtree bottom-up, counting the leaves freed. A node whose children were
  // all deleted still holds its (empty) child array (`emptied`): expanding and pruning it
  // releases the array through the public API, so that deleteNodeChild() then deletes a true
  // leaf. Stops (the subtree partly freed, still a valid tree) once step() returns false.
  template <typename Step>
  void deleteChild(octomap::OcTreeNode* parent, unsigned i, Step& step, std::size_t& deleted,
                   bool& going, bool emptied = false) {
    octomap::OcTreeNode* child = getNodeChild(parent, i);
    if (nodeHasChildren(child)) {
      for (unsigned j = 0; j < 8 && going; ++j)
        if (nodeChildExists(child, j)) deleteChild(child, j, step, deleted, going);
      if (!going) return;
      emptied = true;
    } else if (!emptied) {
      // step() (which may let readers in) only before a true leaf goes, while its parent still
      // holds it: never between a node losing its last child and its own deletion. A node
      // without children reads as a leaf, here one with its children's stale maximum over its
      // whole box: a reader then took it for a coarse voxel and, the region's copy filling only
      // where the tree knows nothing, served that block without the region's voxels.
      if (!(going = going && step())) return;
      ++deleted;  // a leaf
    }
    if (emptied) {
      expandNode(child);
      pruneNode(child);
    }
    deleteNodeChild(parent, i);
  }
};

// One queue slot: a scan, or several merged when the worker fell behind.
struct Batch {
  std::vector<std::shared_ptr<const LabelledScan>> scans;
  // The first `hits_only` scans were looked at for thinning to their obstacle points (submit).
  std::size_t hits_only = 0;
};

// Whether an update splits between two consecutive scans (Impl::update): they lie more than an
// anchor step apart (`step_m` 0: never).
bool splitsBetween(const LabelledScan& a, const LabelledScan& b, double step_m) {
  const Eigen::Vector2d jump = b.origin.head<2>() - a.origin.head<2>();
  return step_m > 0.0 && jump.cwiseAbs().maxCoeff() > step_m;
}

// A scan with only what an update reads of it once its points are collected (its origin and
// source), plus its obstacle points when `obstacles`: all that collect() reads of a scan that
// casts no free space. Labelled scans queued or in an update held ~0.6 MiB each, up to ~30 of
// them while the worker was behind (docs/benchmarks.md, twelfth session, `heap`).
std::shared_ptr<const LabelledScan> lighter(const LabelledScan& s, bool obstacles) {
  auto out = std::make_shared<LabelledScan>();
  out->sequence = s.sequence;
  out->origin = s.origin;
  out->source = s.source;
  if (!obstacles) return out;
  const auto obstacle = static_cast<std::uint8_t>(Label::kObstacle);
  const std::size_t n = std::min(s.points.size(), s.labels.size());
  std::size_t kept = 0;
  for (std::size_t i = 0; i < n; ++i) kept += s.labels[i] == obstacle && s.points[i].allFinite();
  out->points.reserve(kept);
  for (std::size_t i = 0; i < n; ++i)
    if (s.labels[i] == obstacle && s.points[i].allFinite()) out->points.push_back(s.points[i]);
  out->labels.assign(kept, obstacle);
  return out;
}

constexpr std::size_t kMaxScansPerSlot = 16;  // the last slot absorbs at most this many

long floorDivide(long a, long b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }

}  // namespace

// Runs a task on a thread of its own at normal priority and waits for it. The worker lowers its
// priority (lowerWorkerPriority: ray casting must not take a core from segmentation); applying
// to the tree holds the exclusive lock, and a low-priority thread holding it is the one the
// scheduler of a loaded machine passes over — readers then wait far longer than a slice (247 ms
// measured at load 30 with the worker applying itself). Without a thread (tests calling
// processPending), the task runs on the caller.
class Applier {
 public:
  Applier() = default;
  Applier(const Applier&) = delete;
  Applier& operator=(const Applier&) = delete;
  ~Applier() { stop(); }
  void start() {
    thread_ = std::thread([this] { loop(); });
  }
  // Finishes a task under way, then ends the thread.
  void stop() {
    {
      std::lock_guard lock(mutex_);
      stop_ = true;
    }
    cv_.notify_all();
    if (thread_.joinable()) thread_.join();
  }
  void run(const std::function<void()>& task) {
    if (!thread_.joinable()) {
      task();
      return;
    }
    std::unique_lock lock(mutex_);
    task_ = &task;
    done_ = false;
    cv_.notify_all();
    done_cv_.wait(lock, [&] { return done_; });
  }

 private:
  void loop() {
#ifdef __linux__
    pthread_setname_np(pthread_self(), "octree-apply");  // bench_server's CPU per thread
#endif
    std::unique_lock lock(mutex_);
    for (;;) {
      cv_.wait(lock, [&] { return stop_ || task_ != nullptr; });
      if (task_ == nullptr) return;  // stopping
      const std::function<void()>* task = task_;
      lock.unlock();
      (*task)();
      lock.lock();
      task_ = nullptr;
      done_ = true;
      done_cv_.notify_all();
    }
  }
  std::mutex mutex_;
  std::condition_variable cv_, done_cv_;
  const std::function<void()>* task_ = nullptr;
  bool done_ = false;
  bool stop_ = false;
  std::thread thread_;
};

struct ObstacleOctree::Impl {
  explicit Impl(const OctreeConfig& c)
      : config(c), tree(c.resolution_m), coarse_tree(c.resolution_m * (1 << kCoarseShift)) {
    tree.setProbHit(c.prob_hit);
    tree.setProbMiss(c.prob_miss);
    tree.setClampingThresMin(c.clamping_min);
    tree.setClampingThresMax(c.clamping_max);
    free_update = tree.getProbMissLog();
    hit_update = tree.getProbHitLog();
  }

  OctreeConfig config;
  MapTree tree;
  float free_update = 0.f;
  float hit_update = 0.f;
  mutable std::shared_mutex tree_mutex;  // exclusive while applying, shared for readers
  // One writer of the tree at a time (update, trim, clear, reset, region moves): a writer that
  // lets go of tree_mutex between two slices of its work keeps this, so that only readers get in
  // between and its node pointers stay valid. Lock order: write_mutex, tree_mutex, queue_mutex.
  std::mutex write_mutex;
  // The longest single hold of the exclusive tree lock since start, any writer, and how many
  // holds took longer than kLongHold (the readers' promise: none should).
  std::atomic<double> longest_hold_ms{0.0};
  std::atomic<std::uint64_t> long_holds{0};
  static constexpr double kLongHoldMs = 50.0;
  // The tree's version (mapVersion()): raised at the end of every exclusive hold, after its
  // change and before the lock is let go (every writer's hold ends in recordHold).
  std::atomic<std::uint64_t> map_version{0};
  void recordHold(double ms) {
    map_version.fetch_add(1);
    double seen = longest_hold_ms.load(std::memory_order_relaxed);
    while (ms > seen && !longest_hold_ms.compare_exchange_weak(seen, ms)) {
    }
    if (ms > kLongHoldMs) long_holds.fetch_add(1, std::memory_order_relaxed);
  }

  std::mutex queue_mutex;
  std::condition_variable queue_cv;
  std::condition_variable idle_cv;
  std::deque<Batch> queue;
  std::size_t queued_scans = 0;
  std::size_t in_progress = 0;
  bool stop = false;
  // Bumped by reset() (under queue_mutex): an update cast before it is discarded, a sliced
  // writer stops at its next slice.
  std::atomic<std::uint64_t> generation{0};
  std::atomic<bool> stopping{false};  // the destructor runs: an update in progress stops
  std::thread worker;
  Applier applier;  // applies the worker's updates to the tree at normal priority

  // holdOff(): while segmentation runs the worker waits at its next checkpoint, so the
  // segmenter has every core (insertion must never delay the labels).
  std::atomic<int> holds{0};  // holdOff(true) calls not yet matched by holdOff(false)
  // Off when a store moves regions out instead (setRadiusTrim).
  std::atomic<bool> radius_trim{true};
  std::mutex hold_mutex;
  std::condition_variable hold_cv;
  Clock::time_point unheld_until{};                // worker only
  static constexpr std::size_t kCheckEvery = 256;  // keys between checkpoints
  // Between two checkpoints the worker keeps a core the hold wants (256 rays are ~0.7 ms at ~13 ms
  // for ~5000 rays), and the kernel does hand the niced worker a core in the middle of a
  // segmentation (it is eligible after a wait; docs/benchmarks.md, fourteenth session `post`).
  static constexpr std::size_t kRayCheckEvery = 32;        // rays between checkpoints
  static constexpr std::size_t kCollectCheckEvery = 2048;  // points between checkpoints
  // After a pause that ran out, the worker runs this long before it pauses again.
  static constexpr auto kUnheldRun = std::chrono::milliseconds(10);

  void waitWhileHeld() {
    if (holds.load(std::memory_order_acquire) <= 0) return;
    if (unheld_until != Clock::time_point{}) {
      if (Clock::now() < unheld_until) return;
      unheld_until = {};
    }
    std::unique_lock lock(hold_mutex);
    // Bounded: a request that takes long (a slow client) must not stop insertion. After a
    // pause of 20 ms the worker runs kUnheldRun before it pauses again.
    if (!hold_cv.wait_for(lock, std::chrono::milliseconds(20), [&] { return holds.load() <= 0; }))
      unheld_until = Clock::now() + kUnheldRun;
  }

  // Region files written from the live nodes (writeRegionOt); off, from a copy of the region's
  // leaves (setRegionFilesFromLiveNodes, the tests' reference).
  std::atomic<bool> region_files_direct{true};
  // Anchor (voxels of the map frame at the tree's key origin, multiples of anchor_step_vox):
  // changed only under write_mutex and the exclusive tree_mutex together (reanchor()), so a
  // holder of either reads it steady.
  std::atomic<long> anchor_vx{0}, anchor_vy{0};
  std::atomic<long> anchor_step_vox{8192};
  ObstacleOctree* self = nullptr;
  std::mutex handler_mutex;  // held while the handler runs (setAnchorHandler waits for it)
  AnchorHandler anchor_handler;
  ReachHandler reach_handler;
  double reach_square_m = 0.0;
  int reach_shift = -1;  // log2 of the square's side in voxels
  // The worker's scratch for reach_handler: the squares around the update's origins (reach_x0,
  // reach_y0, reach_w × reach_h; none when the geometry is skipped), marked by the rays and hits
  // (1) and passed to the handler; the squares passed outside that grid; the cast keys' squares.
  std::int64_t reach_x0 = 0, reach_y0 = 0, reach_w = 0, reach_h = 0;
  std::vector<std::uint8_t> reach_grid;
  std::vector<std::pair<std::int64_t, std::int64_t>> reach_squares, reach_given;
  // The squares the update in flight passed to the reach handler, until it has applied and
  // stamped them: a region take there is refused (regionSnapshot), or the update would write
  // into a region that left after the handler found its stored voxels in the tree.
  mutable std::mutex claim_mutex;
  std::vector<std::pair<std::int64_t, std::int64_t>> claimed;
  void claim(const std::vector<std::pair<std::int64_t, std::int64_t>>& squares) {
    std::lock_guard lock(claim_mutex);
    claimed.insert(claimed.end(), squares.begin(), squares.end());
  }
  void unclaim() {
    std::lock_guard lock(claim_mutex);
    claimed.clear();
  }
  bool claims(std::int64_t rx, std::int64_t ry, double size_m) const {
    std::lock_guard lock(claim_mutex);
    if (claimed.empty() || !(reach_square_m > 0.0)) return false;
    const auto per = static_cast<std::int64_t>(std::lround(size_m / reach_square_m));
    for (const auto& [i, j] : claimed) {
      const std::int64_t ci = per > 1 ? floorDivide(i, per) : i,
                         cj = per > 1 ? floorDivide(j, per) : j;
      if (ci == rx && cj == ry) return true;
    }
    return false;
  }
  // Every vehicle's newest origin, for the anchor (under sources_mutex).
  std::map<std::uint32_t, Eigen::Vector2d> anchor_positions;
  // Map frame → the tree's frame (map minus the anchor; z unchanged).
  Eigen::Vector3d anchorOffset() const {
    return {static_cast<double>(anchor_vx.load()) * config.resolution_m,
            static_cast<double>(anchor_vy.load()) * config.resolution_m, 0.0};
  }

  // Region change stamps (trackRegionChanges): a clock raised by every writer after its change,
  // and per region of side 2^stamp_shift voxels the clock of the last change there; stamp_all:
  // every region changed then (reset, reanchor, a clear of an unbounded box, a radius trim).
  // Under stamp_mutex.
  mutable std::mutex stamp_mutex;
  int stamp_shift = -1;  // -1: not tracked
  std::uint64_t stamp_clock = 0, stamp_all = 0;
  std::map<std::pair<std::int64_t, std::int64_t>, std::uint64_t> stamps;
  void stampRegions(std::vector<std::pair<std::int64_t, std::int64_t>>& regions) {
    std::sort(regions.begin(), regions.end());
    regions.erase(std::unique(regions.begin(), regions.end()), regions.end());
    std::lock_guard lock(stamp_mutex);
    const std::uint64_t now = ++stamp_clock;
    for (const auto& r : regions) stamps[r] = now;
  }
  void stampAll() {
    std::lock_guard lock(stamp_mutex);
    stamp_all = ++stamp_clock;
  }
  int stampShift() const {
    std::lock_guard lock(stamp_mutex);
    return stamp_shift;
  }
  // The regions of the voxel keys an update touched (Z-order codes, sorted: a region's keys at
  // one height are consecutive), with the anchor of the update (the worker's: steady).
  void stampTouched(const std::vector<std::uint64_t>& codes) {
    const int shift = stampShift();
    if (shift < 0 || codes.empty()) return;
    const long side = 1L << shift;
    const long ax = anchor_vx.load(), ay = anchor_vy.load();
    std::vector<std::pair<std::int64_t, std::int64_t>> regions;
    std::uint64_t last = ~std::uint64_t{0};
    for (const std::uint64_t code : codes) {
      const std::uint64_t high = code >> (3 * shift);
      if (high == last) continue;
      last = high;
      const long kx = static_cast<long>(compactBits(high)) << shift;
      const long ky = static_cast<long>(compactBits(high >> 1)) << shift;
      regions.emplace_back(floorDivide(kx - kTreeMaxVal + ax, side),
                           floorDivide(ky - kTreeMaxVal + ay, side));
    }
    stampRegions(regions);
  }
  // The regions a map-frame box touches (an unbounded one: all).
  void stampBox(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
    const int shift = stampShift();
    if (shift < 0) return;
    const double size = static_cast<double>(1L << shift) * config.resolution_m;
    const double span = std::max(hi.x() - lo.x(), hi.y() - lo.y());
    if (!lo.head<2>().allFinite() || !hi.head<2>().allFinite() || span > 1e5 * size) {
      stampAll();
      return;
    }
    std::vector<std::pair<std::int64_t, std::int64_t>> regions;
    const auto x0 = static_cast<std::int64_t>(std::floor(lo.x() / size)),
               x1 = static_cast<std::int64_t>(std::floor(hi.x() / size)),
               y0 = static_cast<std::int64_t>(std::floor(lo.y() / size)),
               y1 = static_cast<std::int64_t>(std::floor(hi.y() / size));
    if ((x1 - x0 + 1) * (y1 - y0 + 1) > 100000) {
      stampAll();
      return;
    }
    for (std::int64_t x = x0; x <= x1; ++x)
      for (std::int64_t y = y0; y <= y1; ++y) regions.emplace_back(x, y);
    stampRegions(regions);
  }

  // The live bound (liveMayMeet): map-frame squares of 2^kBoundShift voxels (51.2 m at 0.2 m),
  // sorted, a superset of the squares any leaf of the tree lies in, read by readers without the
  // tree lock. A writer that adds leaves announces its squares before its first change
  // (announce: into `bound_pending` and the published set) and retires them after its last
  // (retire: the tree then holds what it wrote, or the write stopped); writers that delete
  // shrink it afterwards (shrinkBound: the squares the tree holds under the shared lock, plus
  // the announced ones still pending). A far reader whose box meets none of them skips the
  // tree's lock: a writer's exclusive slice whose thread lost its core kept a far
  // /terrain/height waiting 20-98 ms (docs/benchmarks.md, eighth and tenth sessions).
  static constexpr int kBoundShift = 8;
  using Square = std::pair<std::int64_t, std::int64_t>;
  using Squares = std::vector<Square>;  // sorted, unique
  std::atomic<std::shared_ptr<const Squares>> bound{std::make_shared<const Squares>()};
  std::mutex bound_mutex;  // announce, retire and shrinkBound, one at a time
  std::map<Square, int> bound_pending;

  // The squares of the voxel keys of an update (Z-order codes, sorted), with the worker's anchor.
  Squares squaresOfCodes(const std::vector<std::uint64_t>& codes) const {
    const long side = 1L << kBoundShift;
    const long ax = anchor_vx.load(), ay = anchor_vy.load();
    Squares out;
    std::uint64_t last = ~std::uint64_t{0};
    for (const std::uint64_t code : codes) {
      const std::uint64_t high = code >> (3 * kBoundShift);
      if (high == last) continue;
      last = high;
      const long kx = static_cast<long>(compactBits(high)) << kBoundShift;
      const long ky = static_cast<long>(compactBits(high >> 1)) << kBoundShift;
      out.emplace_back(floorDivide(kx - kTreeMaxVal + ax, side),
                       floorDivide(ky - kTreeMaxVal + ay, side));
    }
    std::sort(out.begin(), out.end());
    out.erase(std::unique(out.begin(), out.end()), out.end());
    return out;
  }
  // The squares of map voxels [x0, x1] × [y0, y1].
  static Squares squaresOfVoxels(long x0, long y0, long x1, long y1) {
    const long side = 1L << kBoundShift;
    Squares out;
    for (long x = floorDivide(x0, side); x <= floorDivide(x1, side); ++x)
      for (long y = floorDivide(y0, side); y <= floorDivide(y1, side); ++y) out.emplace_back(x, y);
    return out;
  }
  void announce(const Squares& squares) {
    if (squares.empty()) return;
    std::lock_guard lock(bound_mutex);
    for (const Square& s : squares) ++bound_pending[s];
    const std::shared_ptr<const Squares> now = bound.load();
    if (std::includes(now->begin(), now->end(), squares.begin(), squares.end())) return;
    auto merged = std::make_shared<Squares>();
    merged->reserve(now->size() + squares.size());
    std::set_union(now->begin(), now->end(), squares.begin(), squares.end(),
                   std::back_inserter(*merged));
    bound.store(std::move(merged));
  }
  void retire(const Squares& squares) {
    if (squares.empty()) return;
    std::lock_guard lock(bound_mutex);
    for (const Square& s : squares) {
      const auto it = bound_pending.find(s);
      if (it != bound_pending.end() && --it->second <= 0) bound_pending.erase(it);
    }
  }
  // After a deletion. Caller holds no tree lock. The shared lock is held until the new set is
  // published: a writer that retires meanwhile has its leaves in the walk (it wrote before the
  // lock) or is still pending.
  void shrinkBound() {
    std::shared_lock lock(tree_mutex);
    Squares live;
    const long ax = anchor_vx.load(), ay = anchor_vy.load();
    const unsigned depth = kTreeDepth - kBoundShift;
    for (auto it = tree.begin_tree(static_cast<unsigned char>(depth)), end = tree.end_tree();
         it != end; ++it) {
      if (it.getDepth() != depth && !it.isLeaf()) continue;
      const octomap::OcTreeKey corner = it.getIndexKey();
      const long span = 1L << (kTreeDepth - std::min<unsigned>(it.getDepth(), depth));
      const long x0 = corner.k[0] - kTreeMaxVal + ax, y0 = corner.k[1] - kTreeMaxVal + ay;
      const Squares s = squaresOfVoxels(x0, y0, x0 + span - 1, y0 + span - 1);
      live.insert(live.end(), s.begin(), s.end());
    }
    std::lock_guard b(bound_mutex);
    for (const auto& [s, n] : bound_pending) live.push_back(s);
    std::sort(live.begin(), live.end());
    live.erase(std::unique(live.begin(), live.end()), live.end());
    bound.store(std::make_shared<const Squares>(std::move(live)));
  }

  // Stats, under queue_mutex.
  OctreeStats stats;
  Clock::time_point last_count = Clock::now() - std::chrono::hours(1);
  // A region taken out or loaded back changed the node and leaf counts: the next stats() counts
  // them (or the worker's next count, at most a second after its last). A store keeper moves
  // regions at every region check (a quarter part of travel): a walk of the whole tree after each
  // was a third of its thread's CPU on a revisit (docs/benchmarks.md, tenth session `slice`).
  std::atomic<bool> counts_due{false};
  // Each count takes a ticket while it holds the tree's shared lock, so tickets order the trees
  // the counts saw; a count writes its figures only over older ones (stats_ticket, under
  // queue_mutex). Without it a stats() count (a region moved: counts_due) that read the tree
  // before an update and wrote after the worker's own count of it put the older counts back.
  std::atomic<std::uint64_t> count_tickets{0};
  std::uint64_t stats_ticket = 0;
  // Rolling window, per vehicle (scan source): its newest origin and where it last trimmed.
  // Under sources_mutex (the worker writes, forgetSource() erases).
  std::mutex sources_mutex;
  std::map<std::uint32_t, Eigen::Vector2d> source_positions;
  std::map<std::uint32_t, Eigen::Vector2d> last_trim_positions;

  // Scratch of the update (worker only).
  KeySet free_keys;
  KeySet hit_keys;
  KeySet ray_ends;
  // Depth-14 cells: walked at full resolution (detailed), known to have no detail (plain), or
  // cleared as a whole by a ray (freed).
  CellStates cells;
  std::vector<MortonKey> free_sorted, hit_sorted, coarse_sorted;  // of one update, Z-ordered
  std::vector<std::uint64_t> touched;  // Z-order codes whose ancestors are refreshed
  struct Ray {
    octomap::point3d origin, end;
    std::uint64_t end_key;
  };
  std::vector<Ray> rays;
  std::uint64_t unstored_points = 0;  // points of this update outside the key range
  octomap::OcTree coarse_tree;        // only for coarse ray keys; holds no nodes
  octomap::KeyRay key_ray, fine_ray;
  // The scratch above keeps the capacity of the largest update it held: a merged update of a
  // worker behind holds several scans' hits (7.4 -> 11.2 MiB of buffers over a revisit,
  // docs/benchmarks.md, twelfth session). Every kSettleUpdates updates, a buffer far larger than
  // the most any of them needed goes down to twice that (a table: ProbedWords::shrinkFor, one
  // doubling to spare); one that fits is left alone, so in steady state nothing is reallocated.
  static constexpr std::uint64_t kSettleUpdates = 16;
  static constexpr std::size_t kKeptBufferBytes = std::size_t{256} << 10;
  std::array<std::size_t, 12> buffer_high{};  // the most each held since the last settle
  std::uint64_t updates_since_settle = 0;

  // Before an update, with the last one's contents still in place (they are kept).
  void settleBuffers() {
    const bool due = ++updates_since_settle >= kSettleUpdates;
    if (due) updates_since_settle = 0;
    std::size_t i = 0;
    auto table = [&](ProbedWords& t) {
      std::size_t& high = buffer_high[i++];
      high = std::max(high, t.size());
      if (!due) return;
      t.shrinkFor(high);
      high = 0;
    };
    auto vector = [&](auto& v) {
      std::size_t& high = buffer_high[i++];
      high = std::max(high, v.size());
      if (!due) return;
      using Vector = std::decay_t<decltype(v)>;
      if (v.capacity() * sizeof(typename Vector::value_type) > kKeptBufferBytes &&
          v.capacity() > 4 * high) {
        Vector fitted;
        fitted.reserve(2 * high);
        fitted.assign(v.begin(), v.end());
        v.swap(fitted);
      }
      high = 0;
    };
    table(free_keys.table());
    table(hit_keys.table());
    table(ray_ends.table());
    table(cells.table());
    vector(free_keys.scratch());
    vector(hit_keys.scratch());
    vector(cells.scratch());
    vector(free_sorted);
    vector(hit_sorted);
    vector(coarse_sorted);
    vector(touched);
    vector(rays);
  }

  void run() {
    for (;;) {
      std::vector<std::shared_ptr<const LabelledScan>> scans;
      std::uint64_t gen = 0;
      {
        std::unique_lock lock(queue_mutex);
        queue_cv.wait(lock, [&] { return stop || !queue.empty(); });
        if (stop) return;
        // Keeping up: one slot (normally one scan) per update, so the tree does not depend on
        // how requests were timed. Behind (every slot in use): everything queued at once.
        const auto slots = static_cast<std::size_t>(std::max(config.queue_capacity, 1));
        scans = queue.size() < slots ? takeFront() : takeAll();
        gen = generation;
      }
      const ActivitySpan busy(Activity::kOctree);
      update(scans, gen);
    }
  }

  std::vector<std::shared_ptr<const LabelledScan>> takeFront() {
    std::vector<std::shared_ptr<const LabelledScan>> scans = std::move(queue.front().scans);
    queue.pop_front();
    queued_scans -= scans.size();
    in_progress = scans.size();
    stats.queue_depth = queued_scans;
    return scans;
  }

  std::vector<std::shared_ptr<const LabelledScan>> takeAll() {
    std::vector<std::shared_ptr<const LabelledScan>> scans;
    for (Batch& b : queue)
      for (auto& s : b.scans) scans.push_back(std::move(s));
    queue.clear();
    queued_scans = 0;
    in_progress = scans.size();
    stats.queue_depth = 0;
    return scans;
  }

  // Pass 1 over a scan: hit voxels, and the free-space rays to cast (one per end voxel and
  // update: the end-point voxel downsampling), ends cut at max_range.
  void collect(const LabelledScan& scan, bool with_rays) {
    // In the tree's frame: the anchor is subtracted in double before the floats OctoMap takes,
    // so voxel keys keep their precision however far the map reaches.
    const Eigen::Vector3d offset = anchorOffset();
    const Eigen::Vector3d local_origin = scan.origin - offset;

    const octomap::point3d origin(static_cast<float>(local_origin.x()),
                                  static_cast<float>(local_origin.y()),
                                  static_cast<float>(local_origin.z()));
    const double max_range = config.max_range_m;
    const bool rays_on = config.ray_casting && with_rays;
    const std::size_t n = std::min(scan.points.size(), scan.labels.size());
    for (std::size_t i = 0; i < n; ++i) {
      if (i % kCollectCheckEvery == 0) waitWhileHeld();  // a scan's points take a few ms
      const std::uint8_t label = scan.labels[i];
      const bool obstacle = label == static_cast<std::uint8_t>(Label::kObstacle);
      const bool ground = label == static_cast<std::uint8_t>(Label::kGround);
      if (!obstacle && !(ground && config.ground_clears && rays_on)) continue;
      const Eigen::Vector3f& p = scan.points[i];
      if (!p.allFinite()) continue;
      octomap::point3d end(static_cast<float>(static_cast<double>(p.x()) - offset.x()),
                           static_cast<float>(static_cast<double>(p.y()) - offset.y()), p.z());
      const double range = (end - origin).norm();
      const bool too_far = max_range > 0.0 && range > max_range;
      if (too_far) {
        // Too far to trust the hit: the ray only clears, up to max_range.
        if (!rays_on) continue;
        end = origin + (end - origin) * static_cast<float>(max_range / range);
      }
      octomap::OcTreeKey key;
      if (!tree.coordToKeyChecked(end, key)) {
        ++unstored_points;  // beyond OctoMap's key range (±2^15 voxels from the anchor)
        continue;
      }
      const std::uint64_t packed = packKey(key);
      if (obstacle && !too_far) {
        if (reach_w > 0) markReach(p.x(), p.y());
        hit_keys.insert(packed);
        CellStates::set(cells.word(coarseOf(packed)), CellStates::kDetailed);
      }
      if (rays_on && ray_ends.insert(coarseOf(packed))) rays.push_back({origin, end, packed});
    }
  }

  // ---- the reach handler's squares (ObstacleOctree::setReachHandler) ----
  // The grid of squares that the update's rays and hits may reach: its origins' box widened by
  // the rays' range and a square. None (reach_w 0) without a range limit or for origins far
  // apart (a grid of more than 2^16 squares): the check after the cast finds the squares then.
  void reachGridFor(const std::vector<std::shared_ptr<const LabelledScan>>& scans) {
    reach_w = reach_h = 0;
    reach_given.clear();
    if (!reach_handler || reach_shift < 0 || !(config.max_range_m > 0.0)) return;
    double x0 = std::numeric_limits<double>::infinity(), y0 = x0, x1 = -x0, y1 = -x0;
    for (const auto& scan : scans) {
      if (!scan->origin.allFinite()) continue;
      x0 = std::min(x0, scan->origin.x());
      y0 = std::min(y0, scan->origin.y());
      x1 = std::max(x1, scan->origin.x());
      y1 = std::max(y1, scan->origin.y());
    }
    if (!(x0 <= x1 && y0 <= y1)) return;
    const double reach = config.max_range_m + reach_square_m;
    const auto sq = [&](double v) {
      return static_cast<std::int64_t>(std::floor(v / reach_square_m));
    };
    const std::int64_t w = sq(x1 + reach) - sq(x0 - reach) + 1,
                       h = sq(y1 + reach) - sq(y0 - reach) + 1;
    if (w <= 0 || h <= 0 || w * h > (std::int64_t{1} << 16)) return;
    reach_x0 = sq(x0 - reach);
    reach_y0 = sq(y0 - reach);
    reach_w = w;
    reach_h = h;
    reach_grid.assign(static_cast<std::size_t>(w * h), 0);
  }
  void markReach(double x, double y) {
    const auto i = static_cast<std::int64_t>(std::floor(x / reach_square_m)) - reach_x0;
    const auto j = static_cast<std::int64_t>(std::floor(y / reach_square_m)) - reach_y0;
    if (i >= 0 && j >= 0 && i < reach_w && j < reach_h)
      reach_grid[static_cast<std::size_t>(j * reach_w + i)] = 1;
  }
  // The squares a ray's x-y segment crosses (map frame), cell by cell.
  void markRay(double ax, double ay, double bx, double by) {
    const double side = reach_square_m;
    std::int64_t i = static_cast<std::int64_t>(std::floor(ax / side)),
                 j = static_cast<std::int64_t>(std::floor(ay / side));
    const std::int64_t ie = static_cast<std::int64_t>(std::floor(bx / side)),
                       je = static_cast<std::int64_t>(std::floor(by / side));
    auto mark = [&] {
      const std::int64_t gi = i - reach_x0, gj = j - reach_y0;
      if (gi >= 0 && gj >= 0 && gi < reach_w && gj < reach_h)
        reach_grid[static_cast<std::size_t>(gj * reach_w + gi)] = 1;
    };
    mark();
    const double dx = bx - ax, dy = by - ay;
    const std::int64_t si = dx > 0 ? 1 : -1, sj = dy > 0 ? 1 : -1;
    const double inf = std::numeric_limits<double>::infinity();
    double tx =
        dx != 0.0 ? ((static_cast<double>(i) + (dx > 0 ? 1.0 : 0.0)) * side - ax) / dx : inf;
    double ty =
        dy != 0.0 ? ((static_cast<double>(j) + (dy > 0 ? 1.0 : 0.0)) * side - ay) / dy : inf;
    const double step_x = dx != 0.0 ? side / std::abs(dx) : inf;
    const double step_y = dy != 0.0 ? side / std::abs(dy) : inf;
    for (std::int64_t n = std::abs(ie - i) + std::abs(je - j); n > 0; --n) {
      if (tx < ty) {
        i += si;
        tx += step_x;
      } else {
        j += sj;
        ty += step_y;
      }
      mark();
    }
  }
  // Before the cast: the squares the rays cross and the hits lie in, to the handler.
  void reachAhead() {
    if (reach_w <= 0) return;
    const Eigen::Vector3d offset = anchorOffset();
    for (const Ray& ray : rays)
      markRay(ray.origin.x() + offset.x(), ray.origin.y() + offset.y(), ray.end.x() + offset.x(),
              ray.end.y() + offset.y());
    reach_squares.clear();
    for (std::int64_t j = 0; j < reach_h; ++j)
      for (std::int64_t i = 0; i < reach_w; ++i)
        if (reach_grid[static_cast<std::size_t>(j * reach_w + i)] != 0)
          reach_squares.emplace_back(reach_x0 + i, reach_y0 + j);
    if (reach_squares.empty()) return;
    claim(reach_squares);
    std::lock_guard handler(handler_mutex);
    if (reach_handler) reach_handler(reach_squares);
  }
  // After the cast: the squares of every key the update writes (touched) that were not passed
  // before go to the handler now; true when it changed the tree (the update is cast again).
  bool reachMissed() {
    if (reach_shift < 0 || touched.empty()) return false;
    {
      std::lock_guard handler(handler_mutex);
      if (!reach_handler) return false;
    }
    const int shift = reach_shift;
    const long side = 1L << shift;
    const long ax = anchor_vx.load(), ay = anchor_vy.load();
    reach_squares.clear();
    std::uint64_t last = ~std::uint64_t{0};
    for (const std::uint64_t code : touched) {
      const std::uint64_t high = code >> (3 * shift);
      if (high == last) continue;
      last = high;
      const long kx = static_cast<long>(compactBits(high)) << shift;
      const long ky = static_cast<long>(compactBits(high >> 1)) << shift;
      const std::pair<std::int64_t, std::int64_t> q(floorDivide(kx - kTreeMaxVal + ax, side),
                                                    floorDivide(ky - kTreeMaxVal + ay, side));
      const std::int64_t gi = q.first - reach_x0, gj = q.second - reach_y0;
      if (gi >= 0 && gj >= 0 && gi < reach_w && gj < reach_h &&
          reach_grid[static_cast<std::size_t>(gj * reach_w + gi)] != 0)
        continue;
      reach_squares.push_back(q);
    }
    std::sort(reach_squares.begin(), reach_squares.end());
    reach_squares.erase(std::unique(reach_squares.begin(), reach_squares.end()),
                        reach_squares.end());
    std::vector<std::pair<std::int64_t, std::int64_t>> missed;
    std::set_difference(reach_squares.begin(), reach_squares.end(), reach_given.begin(),
                        reach_given.end(), std::back_inserter(missed));
    if (missed.empty()) return false;
    reach_given.insert(reach_given.end(), missed.begin(), missed.end());
    std::sort(reach_given.begin(), reach_given.end());
    claim(missed);
    std::lock_guard handler(handler_mutex);
    return reach_handler && reach_handler(missed);
  }

  // The depth-14 ancestor of a fine key (4 × 4 × 4 voxels, 0.8 m at 0.2 m), packed.
  static std::uint64_t coarseOf(std::uint64_t fine) {
    const octomap::OcTreeKey k = unpackKey(fine);
    return packKey(octomap::OcTreeKey(static_cast<octomap::key_type>(k.k[0] >> kCoarseShift),
                                      static_cast<octomap::key_type>(k.k[1] >> kCoarseShift),
                                      static_cast<octomap::key_type>(k.k[2] >> kCoarseShift)));
  }
  static octomap::OcTreeKey fineKeyOfCoarse(std::uint64_t coarse) {
    const octomap::OcTreeKey k = unpackKey(coarse);
    return octomap::OcTreeKey(static_cast<octomap::key_type>(k.k[0] << kCoarseShift),
                              static_cast<octomap::key_type>(k.k[1] << kCoarseShift),
                              static_cast<octomap::key_type>(k.k[2] << kCoarseShift));
  }

  // Whether a coarse cell holds finer detail (hits now or fine nodes in the tree). Caller holds
  // the tree lock (shared is enough).
  // `word` is the cell's state word (cells.word(coarse)); a cell not yet known is looked up.
  bool isDetailed(std::uint64_t coarse, std::uint64_t& word) {
    const CellStates::State state = CellStates::stateOf(word);
    if (state != CellStates::kUnknown) return state == CellStates::kDetailed;
    const octomap::OcTreeNode* node = tree.search(fineKeyOfCoarse(coarse), kCoarseDepth);
    const bool detail = node != nullptr && tree.nodeHasChildren(node);
    CellStates::set(word, detail ? CellStates::kDetailed : CellStates::kPlain);
    return detail;
  }

  // Pass 2: free space. Each ray is walked at the coarse level (0.8 m); a coarse cell with no
  // finer detail is cleared as one coarse leaf, a cell with detail (hits, occupied voxels) is
  // walked at full resolution so obstacles next to a ray are not eroded. Caller holds the tree
  // lock shared.
  void castRays() {
    const double coarse_size = config.resolution_m * (1 << kCoarseShift);
    const std::size_t every = kDetailRayStride;
    for (std::size_t r = 0; r < rays.size(); ++r) {
      if (r % kRayCheckEvery == 0) {
        if (stopping.load(std::memory_order_relaxed)) return;  // the octree goes away
        waitWhileHeld();
      }
      const Ray& ray = rays[r];
      // Detail crossed on the way (not at the end) is walked by every `every`-th ray only: enough
      // to clear what moved within a few scans at a fraction of the cost.
      const bool walk_detail = r % every == 0;
      if (!coarse_tree.computeRayKeys(ray.origin, ray.end, key_ray)) continue;
      // Coarse-tree keys → depth-14 keys of the fine tree: k_fine14 = k_coarse − 3·2^13.
      auto fine14 = [](const octomap::OcTreeKey& k) {
        return packKey(octomap::OcTreeKey(static_cast<octomap::key_type>(k.k[0] - 24576),
                                          static_cast<octomap::key_type>(k.k[1] - 24576),
                                          static_cast<octomap::key_type>(k.k[2] - 24576)));
      };
      for (const octomap::OcTreeKey& k : key_ray) {
        const std::uint64_t c = fine14(k);
        std::uint64_t& word = cells.word(c);
        if (isDetailed(c, word)) {
          if (walk_detail) fineSegment(ray, c, coarse_size);  // touches free_keys only
        } else {
          CellStates::set(word, CellStates::kFreed);
        }
      }
      // The end's own coarse cell (not in the ray keys): only its detail is walked.
      const std::uint64_t end_cell = coarseOf(ray.end_key);
      if (isDetailed(end_cell, cells.word(end_cell))) fineSegment(ray, end_cell, coarse_size);
    }
  }

  // Fine voxels of `ray` inside coarse cell `c` (end voxel excluded).
  void fineSegment(const Ray& ray, std::uint64_t c, double coarse_size) {
    const octomap::OcTreeKey k = unpackKey(c);
    const octomap::point3d d = ray.end - ray.origin;
    double t0 = 0.0, t1 = 1.0;
    for (unsigned a = 0; a < 3; ++a) {
      const double lo = (static_cast<int>(k.k[a]) - 8192) * coarse_size, hi = lo + coarse_size;
      const double o = ray.origin(a), v = d(a);
      if (std::abs(v) < 1e-12) {
        if (o < lo || o >= hi) return;
        continue;
      }
      double ta = (lo - o) / v, tb = (hi - o) / v;
      if (ta > tb) std::swap(ta, tb);
      t0 = std::max(t0, ta);
      t1 = std::min(t1, tb);
    }
    if (t0 >= t1) return;
    // A little past both faces; the ancestor test keeps only this cell's voxels.
    const double eps = 1e-3 / std::max(1e-6, static_cast<double>(d.norm()));
    const octomap::point3d a = ray.origin + d * static_cast<float>(std::max(0.0, t0 - eps));
    const octomap::point3d b = ray.origin + d * static_cast<float>(std::min(1.0, t1 + eps));
    if (!tree.computeRayKeys(a, b, fine_ray)) return;
    for (const octomap::OcTreeKey& f : fine_ray) {
      const std::uint64_t packed = packKey(f);
      if (packed != ray.end_key && coarseOf(packed) == c) free_keys.insert(packed);
    }
    // computeRayKeys stops before b: add b's voxel when it is still inside and not the end.
    octomap::OcTreeKey last;
    if (t1 < 1.0 && tree.coordToKeyChecked(b, last)) {
      const std::uint64_t packed = packKey(last);
      if (packed != ray.end_key && coarseOf(packed) == c) free_keys.insert(packed);
    }
  }

  // Takes the scans' points: each scan is let go of once collected (see lighter()).
  void update(std::vector<std::shared_ptr<const LabelledScan>>& scans, std::uint64_t gen) {
    // A merged batch that jumps by more than an anchor step (a teleport, or vehicles far apart)
    // is applied in parts, so that each part's scans are inserted around an anchor that holds
    // them (one anchor for the whole batch left the earlier part's points out of range).
    const double step_m = static_cast<double>(anchor_step_vox.load()) * config.resolution_m;
    for (std::size_t i = 1; i < scans.size(); ++i) {
      if (!splitsBetween(*scans[i - 1], *scans[i], step_m)) continue;
      const auto cut = scans.begin() + static_cast<std::ptrdiff_t>(i);
      std::vector<std::shared_ptr<const LabelledScan>> head(std::make_move_iterator(scans.begin()),
                                                            std::make_move_iterator(cut));
      std::vector<std::shared_ptr<const LabelledScan>> rest(std::make_move_iterator(cut),
                                                            std::make_move_iterator(scans.end()));
      scans.clear();
      updateOne(head, gen);
      update(rest, gen);
      return;
    }
    updateOne(scans, gen);
  }

  void updateOne(std::vector<std::shared_ptr<const LabelledScan>>& scans, std::uint64_t gen) {
    const auto start = Clock::now();
    settleBuffers();
    followVehicles(scans);
    // Cast again (at most twice) when the reach handler put back squares found only after the
    // cast: the cast reads the tree's detail along the rays (setReachHandler).
    for (int pass = 0; pass < 3; ++pass) {
      free_keys.clear();
      hit_keys.clear();
      ray_ends.clear();
      cells.clear();
      rays.clear();
      unstored_points = 0;
      if (pass == 0) reachGridFor(scans);
      // Newest first: with end-voxel thinning the newest origin casts the ray.
      // Behind (several scans merged): every scan's hits go in, free space is cast from the
      // newest kRayScansPerUpdate only; ray casting is most of the cost, so the worker catches up.
      std::size_t k = 0;
      for (auto it = scans.rbegin(); it != scans.rend(); ++it, ++k)
        collect(**it, k < kRayScansPerUpdate);  // checks the hold-off as it goes
      if (pass == 0) reachAhead();
      {
        std::shared_lock lock(tree_mutex);
        castRays();
      }
      // Sorted outside the lock (Z-order, see mortonOf), and every key whose ancestors are
      // refreshed afterwards (free, hit and coarse cells) merged into one Z-ordered list.
      // A checkpoint between these passes: none of them has one inside.
      waitWhileHeld();
      free_keys.sortedInto(free_sorted, [&](std::uint64_t key) {
        return !hit_keys.contains(key);  // hit wins (computeUpdate's rule)
      });
      waitWhileHeld();
      hit_keys.sortedInto(hit_sorted, [](std::uint64_t) { return true; });
      cells.sortedInto(coarse_sorted, CellStates::kFreed);
      waitWhileHeld();
      mergeTouched();
      waitWhileHeld();
      if (!reachMissed()) break;
      std::lock_guard q(queue_mutex);
      stats.reach_recasts += 1;
    }
    for (auto& s : scans) s = lighter(*s, false);  // their points are not read again
    const std::uint64_t ray_count = rays.size();
    double max_lock_ms = 0.0;
    const double raycast_ms = msSince(start);
    const auto apply_start = Clock::now();
    std::size_t free_count = 0;
    // Announced before the first slice, retired after the last (the live bound, liveMayMeet).
    const Squares squares = squaresOfCodes(touched);
    announce(squares);
    std::size_t trimmed = 0;
    bool live = true;
    // On the applier thread (normal priority): a thread the scheduler passes over must not be
    // the one holding the exclusive lock while readers wait (see Applier).
    applier.run([&] {
      std::lock_guard writer(write_mutex);
      MapTree graveyard(config.resolution_m);  // a trim that takes the whole tree: freed unlocked
      // Applied in slices of at most kSliceBudget under the exclusive lock: readers (.bt, voxels)
      // get the tree between two slices, so none waits long on a big (merged) update. They may
      // see part of an update: every slice leaves a consistent tree, inner nodes refreshed last.
      ExclusiveSlices slices(*this, gen, true);
      live = slices.begin();
      MapTree::SortedUpdater free_updater(tree, free_update);
      for (std::size_t i = 0; live && i < free_sorted.size(); ++i) {
        if (!(live = slices.step())) break;
        free_updater.update(free_sorted[i].morton, unpackKey(free_sorted[i].key));
        ++free_count;
      }
      MapTree::SortedUpdater hit_updater(tree, hit_update);
      for (std::size_t i = 0; live && i < hit_sorted.size(); ++i) {
        if (!(live = slices.step())) break;
        hit_updater.update(hit_sorted[i].morton, unpackKey(hit_sorted[i].key));
      }
      for (std::size_t i = 0; live && i < coarse_sorted.size(); ++i) {
        if (!(live = slices.step())) break;
        if (tree.updateCoarse(fineKeyOfCoarse(coarse_sorted[i].key), free_update)) ++free_count;
      }
      // Bottom up, the root last.
      if (live) {
        auto step = [&] { return slices.step(); };
        live = tree.refreshAncestors(touched.data(), touched.data() + touched.size(), step);
      }
      if (live) {
        octomap::OcTreeNode* root = tree.getRoot();
        if (root != nullptr && tree.nodeHasChildren(root)) root->updateOccupancyChildren();
        trimmed = trimToRadius(scans, slices, graveyard);
        live = slices.live();
      }
      slices.end();
      max_lock_ms = slices.longestMs();
    });
    retire(squares);
    if (trimmed > 0) shrinkBound();
    if (!live) {  // reset() between two slices, or the octree is going away: drop the rest
      unclaim();
      std::lock_guard q(queue_mutex);
      stats.scans_dropped += scans.size();
      stats.max_lock_ms_last = max_lock_ms;
      in_progress -= std::min(in_progress, scans.size());  // a part of a batch: the rest follows
      idle_cv.notify_all();
      return;
    }
    // After the change (a reader that took the stamps before its copy then sees them move).
    stampTouched(touched);
    unclaim();  // applied and stamped: its regions may leave
    if (trimmed > 0) stampAll();
    const double apply_ms = msSince(apply_start);
    const double total_ms = msSince(start);
    bool recount = false;
    {
      std::lock_guard q(queue_mutex);
      // Small trees are cheap to count: always; big ones at most once a second.
      recount = trimmed > 0 || Clock::now() - last_count > std::chrono::seconds(1) ||
                stats.nodes < 200000;
    }
    if (recount) refreshCounts(true);
    std::lock_guard q(queue_mutex);
    stats.scans_inserted += scans.size();
    stats.updates += 1;
    stats.insert_ms_last = total_ms / static_cast<double>(scans.size());
    stats.raycast_ms_last = raycast_ms;
    stats.apply_ms_last = apply_ms;
    stats.rays_last = ray_count;
    stats.free_voxels_last = free_count;
    stats.occupied_voxels_last = hit_keys.size();
    stats.max_lock_ms_last = max_lock_ms;
    stats.points_unstored += unstored_points;
    stats.points_unstored_last = unstored_points;
    if (trimmed > 0) {
      stats.window_deleted_leaves += trimmed;
      stats.window_deleted_leaves_last = trimmed;
      stats.window_trims += 1;
    }
    in_progress -= std::min(in_progress, scans.size());
    idle_cv.notify_all();
  }

  // Lazy updates leave the inner nodes stale. OctoMap's updateInnerOccupancy() walks the whole
  // tree; only the ancestors of the voxels just updated are recomputed (MapTree::
  // refreshAncestors). Their Z-order codes: the three sorted lists merged (a coarse cell's code
  // is its corner voxel's: four levels' bits lower, shifted by 6). Needs no tree lock.
  void mergeTouched() {
    touched.clear();
    touched.reserve(free_sorted.size() + hit_sorted.size() + coarse_sorted.size());
    std::size_t f = 0, h = 0;
    auto fine = [&](std::uint64_t bound) {
      while (f < free_sorted.size() || h < hit_sorted.size()) {
        const bool take_free =
            h >= hit_sorted.size() ||
            (f < free_sorted.size() && free_sorted[f].morton < hit_sorted[h].morton);
        const std::uint64_t m = take_free ? free_sorted[f].morton : hit_sorted[h].morton;
        if (m >= bound) return;
        touched.push_back(m);
        ++(take_free ? f : h);
      }
    };
    for (const MortonKey& c : coarse_sorted) {
      const std::uint64_t m = c.morton << (3 * kCoarseShift);
      fine(m);
      touched.push_back(m);
    }
    fine(std::numeric_limits<std::uint64_t>::max());
  }

  // The exclusive tree lock of a writer, taken in slices: step() before each unit of work
  // releases it once the slice has run kSliceBudget, and returns false when the work must stop
  // (reset() in between: generation changed; or the octree is being destroyed). For the worker
  // (`worker`), a slice also ends when segmentation wants the CPU, and the pause of holdOff()
  // then happens without the lock. The caller holds write_mutex throughout. Every hold is
  // recorded (recordHold).
  class ExclusiveSlices {
   public:
    ExclusiveSlices(Impl& impl, std::uint64_t gen, bool worker)
        : impl_(impl), gen_(gen), worker_(worker) {}
    ~ExclusiveSlices() { end(); }
    bool begin() {
      lock_ = std::unique_lock(impl_.tree_mutex);
      start_ = Clock::now();
      return live();
    }
    bool step() {
      if (++count_ % kStepsPerCheck != 0) return true;
      const bool held = worker_ && impl_.holds.load(std::memory_order_acquire) > 0;
      if (!held && Clock::now() - start_ < kSliceBudget) return live();
      end();
      if (worker_) impl_.waitWhileHeld();
      if (!held) std::this_thread::yield();  // let a waiting reader take the lock
      return begin();
    }
    void end() {
      if (!lock_.owns_lock()) return;
      const double ms = msSince(start_);
      longest_ms_ = std::max(longest_ms_, ms);
      impl_.recordHold(ms);
      lock_.unlock();
    }
    double longestMs() const { return longest_ms_; }
    bool live() const {
      return gen_ == impl_.generation.load() && !impl_.stopping.load(std::memory_order_relaxed);
    }

   private:
    static constexpr std::size_t kStepsPerCheck = 256;
    // Short: on a loaded machine a slice can lose its core midway, and readers wait until it gets
    // it back (one noisy comparison at load 28-30: 24 holds over 50 ms in 20 s with 10 ms slices,
    // 16 with 3 ms; docs/benchmarks.md).
    static constexpr auto kSliceBudget = std::chrono::milliseconds(3);
    Impl& impl_;
    std::uint64_t gen_;
    bool worker_;
    std::unique_lock<std::shared_mutex> lock_;
    Clock::time_point start_;
    std::size_t count_ = 0;
    double longest_ms_ = 0.0;
  };

  // Deletes every node inside the region `classify` describes, in slices of the exclusive lock
  // (the caller holds write_mutex); a whole-tree delete frees the nodes after the lock is let go.
  // Returns the leaves deleted.
  template <typename Classify>
  std::size_t deleteSliced(Classify&& classify, bool worker) {
    MapTree graveyard(config.resolution_m);  // destroyed after `slices` let go of the lock
    ExclusiveSlices slices(*this, generation.load(), worker);
    if (!slices.begin()) return 0;
    return tree.deleteRegion(
        classify, [&] { return slices.step(); }, graveyard);
  }

  // Rolling window: deletes what is farther (horizontally) than keep_radius from the vehicle,
  // each time the vehicle has moved a tenth of the radius. Returns the leaves deleted (counted in
  // the stats: a teleport that empties the tree is visible in /status). Caller holds the tree
  // lock in `slices` (and write_mutex); a whole tree deleted goes to `graveyard`. Several
  // vehicles (scan sources): what is beyond the radius of every vehicle's newest origin goes,
  // each time the newest scan's vehicle has moved a tenth of the radius.
  std::size_t trimToRadius(const std::vector<std::shared_ptr<const LabelledScan>>& scans,
                           ExclusiveSlices& slices, MapTree& graveyard) {
    const double radius = config.keep_radius_m;
    if (radius <= 0.0 || !radius_trim.load() || scans.empty()) return 0;
    std::vector<Eigen::Vector2d> keep;
    {
      std::lock_guard lock(sources_mutex);
      for (const auto& s : scans) source_positions[s->source] = s->origin.head<2>();
      const LabelledScan& newest = *scans.back();
      const Eigen::Vector2d here = newest.origin.head<2>();
      const auto last = last_trim_positions.find(newest.source);
      if (last != last_trim_positions.end() && (here - last->second).norm() < radius / 10.0)
        return 0;
      last_trim_positions[newest.source] = here;
      const Eigen::Vector2d offset = anchorOffset().head<2>();  // node centres are tree-frame
      for (const auto& [source, at] : source_positions) keep.push_back(at - offset);
    }
    return tree.deleteRegion(
        [&](const octomap::point3d& c, double half) {
          // Horizontal distances from each vehicle to the nearest and farthest point of the box:
          // it goes when it is beyond the radius of every vehicle, stays whole within one's.
          bool partial = false;
          for (const Eigen::Vector2d& at : keep) {
            const double dx = std::abs(c.x() - at.x()), dy = std::abs(c.y() - at.y());
            const double near = std::hypot(std::max(dx - half, 0.0), std::max(dy - half, 0.0));
            const double far = std::hypot(dx + half, dy + half);
            if (far <= radius) return Overlap::kOutside;
            if (near <= radius) partial = true;
          }
          return partial ? Overlap::kPartial : Overlap::kInside;  // kInside: to delete
        },
        [&] { return slices.step(); }, graveyard);
  }

  // Before an update (worker, no lock held): moves the anchor when a vehicle is more than two
  // steps from it (see the header's "Anchor"), to the step nearest the centre of every vehicle's
  // newest origin; two steps of margin are left before the key range's edge (3.3 km at 0.2 m), so
  // a handler that is busy may wait for a later update, past three it must move now. Vehicles
  // spread wider than five steps cannot all be held with a margin: the anchor then follows the
  // first one (lowest source: the server's default vehicle), never hopping between them (each
  // move copies the tree), and the others' points beyond the range are counted as unstored.
  void followVehicles(const std::vector<std::shared_ptr<const LabelledScan>>& scans) {
    const long step = anchor_step_vox.load();
    if (step <= 0 || scans.empty()) return;
    const double res = config.resolution_m, step_m = static_cast<double>(step) * res;
    Eigen::Vector2d lo = Eigen::Vector2d::Constant(std::numeric_limits<double>::infinity());
    Eigen::Vector2d hi = -lo, first = Eigen::Vector2d::Zero();
    {
      std::lock_guard lock(sources_mutex);
      for (const auto& s : scans)
        if (s->origin.allFinite() && s->origin.cwiseAbs().maxCoeff() < 1e12)
          anchor_positions[s->source] = s->origin.head<2>();
      if (anchor_positions.empty()) return;
      first = anchor_positions.begin()->second;
      for (const auto& [source, at] : anchor_positions) {
        lo = lo.cwiseMin(at);
        hi = hi.cwiseMax(at);
      }
    }
    if ((hi - lo).maxCoeff() > 5.0 * step_m) lo = hi = first;
    const Eigen::Vector2d a = anchorOffset().head<2>();
    const double worst = std::max((hi - a).cwiseAbs().maxCoeff(), (lo - a).cwiseAbs().maxCoeff());
    if (worst <= 2.0 * step_m) return;
    const Eigen::Vector2d centre = 0.5 * (lo + hi);
    const Eigen::Vector2d wanted(std::round(centre.x() / step_m) * step_m,
                                 std::round(centre.y() / step_m) * step_m);
    if ((wanted - a).cwiseAbs().maxCoeff() < 0.5 * step_m) return;  // already the nearest step
    std::lock_guard handler(handler_mutex);
    if (anchor_handler) {
      anchor_handler(wanted, worst > 3.0 * step_m);
    } else {
      self->reanchor(wanted, 0.0);
    }
  }

  // Node and leaf counts walk the whole tree: done at most once a second (and after a trim,
  // clear or reset). Caller holds no lock. The worker's walk pauses for segmentation at its
  // checkpoints (holding the shared lock, as while casting rays).
  void refreshCounts(bool worker = false) {
    counts_due = false;  // before the walk: a change after it marks the counts due again
    std::size_t nodes = 0, leaves = 0;
    std::uint64_t ticket = 0;
    {
      std::shared_lock lock(tree_mutex);
      ticket = ++count_tickets;
      nodes = tree.size();
      leaves = worker ? tree.countLeaves([&] { waitWhileHeld(); }) : tree.getNumLeafNodes();
    }
    std::lock_guard q(queue_mutex);
    if (ticket < stats_ticket) return;  // a count of a later tree is already there
    stats_ticket = ticket;
    stats.nodes = nodes;
    stats.leaves = leaves;
    stats.memory_bytes = sizeof(MapTree) + tree.memoryUsageNode() * nodes +
                         (nodes - leaves) * sizeof(octomap::OcTreeNode* [8]);
    last_count = Clock::now();
  }
};

// The worker yields the CPU to segmentation and to the HTTP threads: insertion must never delay
// the labels (ARCHITECTURE "Data flow"), and on a 2-core machine ray casting would otherwise take
// a whole core from them (octree.worker_nice steps below the process, background_thread.hpp).
// When the machine is otherwise idle it still runs at full speed.
// SCHED_IDLE was tried instead (issue 15, docs/benchmarks.md): on the loaded machine it made the
// time beside segmentation longer in every one of four interleaved rounds, likely because a
// starved SCHED_IDLE worker preempted inside queue_mutex or hold_mutex makes the ingest thread's
// submit() and holdOff(false) wait for it.

ObstacleOctree::ObstacleOctree(const OctreeConfig& config, bool start_worker)
    : config_(config), impl_(std::make_unique<Impl>(config)) {
  impl_->self = this;
  impl_->stats.resolution_m = config.resolution_m;
  if (start_worker) {
    impl_->applier.start();
    impl_->worker = std::thread([this] {
      becomeBackgroundThread("octree-worker",
                             config_.worker_nice);  // bench_server's CPU per thread
      impl_->run();
    });
  }
}

ObstacleOctree::~ObstacleOctree() {
  // Let go of any hold (under the mutex, so a worker about to wait sees it).
  {
    std::lock_guard lock(impl_->hold_mutex);
    impl_->holds.store(0);
  }
  impl_->hold_cv.notify_all();
  impl_->stopping.store(true);
  {
    std::lock_guard lock(impl_->queue_mutex);
    impl_->stop = true;
  }
  impl_->queue_cv.notify_all();
  if (impl_->worker.joinable()) impl_->worker.join();
  impl_->applier.stop();  // after the worker: it may be waiting for its last task
}

void ObstacleOctree::holdOff(bool on) {
  if (on) {
    impl_->holds.fetch_add(1, std::memory_order_acq_rel);
    return;
  }
  int left = 0;
  {
    std::lock_guard lock(impl_->hold_mutex);
    left = impl_->holds.fetch_sub(1, std::memory_order_acq_rel) - 1;
  }
  if (left <= 0) impl_->hold_cv.notify_all();
}

void ObstacleOctree::submit(std::shared_ptr<const LabelledScan> scan) {
  if (!scan) return;
  {
    std::lock_guard lock(impl_->queue_mutex);
    Impl& m = *impl_;
    m.stats.scans_submitted += 1;
    const std::size_t capacity = static_cast<std::size_t>(std::max(config_.queue_capacity, 1));
    if (m.queue.size() < capacity) {
      m.queue.push_back(Batch{{std::move(scan)}});
      m.queued_scans += 1;
    } else {
      // Behind: merge into the last slot; past its limit thin out its oldest scan.
      Batch& last = m.queue.back();
      last.scans.push_back(std::move(scan));
      m.queued_scans += 1;
      if (last.scans.size() > kMaxScansPerSlot) {
        last.scans.erase(last.scans.begin());
        if (last.hits_only > 0) last.hits_only -= 1;
        m.queued_scans -= 1;
        m.stats.scans_dropped += 1;
      }
    }
    if (m.queue.size() == capacity) {
      // A full queue goes to the worker whole (takeAll), where only the update's newest
      // kRayScansPerUpdate scans cast free space: a scan with two newer ones after it that stay
      // next to it, and no split of the update between them (Impl::update), gives the update only
      // its obstacle points. Those stay next to it for the single slots but the last two (the
      // oldest scan of the last slot may be thinned out) and within the last slot.
      static_assert(kRayScansPerUpdate == 2, "two newer scans decide");
      const double step_m = static_cast<double>(m.anchor_step_vox.load()) * config_.resolution_m;
      auto thin = [&](std::shared_ptr<const LabelledScan>& s, const LabelledScan& next,
                      const LabelledScan& after) {
        if (!splitsBetween(*s, next, step_m) && !splitsBetween(next, after, step_m))
          s = lighter(*s, true);
      };
      for (std::size_t k = 0; k + 3 < capacity; ++k)
        if (m.queue[k].hits_only == 0) {
          thin(m.queue[k].scans.front(), *m.queue[k + 1].scans.front(),
               *m.queue[k + 2].scans.front());
          m.queue[k].hits_only = 1;
        }
      Batch& last = m.queue.back();
      for (; last.hits_only + 2 < last.scans.size(); ++last.hits_only) {
        const std::size_t i = last.hits_only;
        thin(last.scans[i], *last.scans[i + 1], *last.scans[i + 2]);
      }
    }
    m.stats.queue_depth = m.queued_scans;
  }
  impl_->queue_cv.notify_one();
}

std::size_t ObstacleOctree::processPending() {
  std::vector<std::shared_ptr<const LabelledScan>> scans;
  std::uint64_t gen = 0;
  {
    std::lock_guard lock(impl_->queue_mutex);
    if (impl_->queue.empty()) return 0;
    scans = impl_->takeAll();
    gen = impl_->generation;
  }
  const std::size_t taken = scans.size();
  impl_->update(scans, gen);  // takes the scans
  return taken;
}

void ObstacleOctree::waitIdle() {
  std::unique_lock lock(impl_->queue_mutex);
  impl_->idle_cv.wait(lock, [&] {
    return (impl_->queue.empty() && impl_->in_progress == 0) || impl_->stop ||
           !impl_->worker.joinable();
  });
}

std::size_t ObstacleOctree::clearBox(const Eigen::Vector3d& map_lo, const Eigen::Vector3d& map_hi) {
  std::size_t deleted = 0;
  {
    std::lock_guard writer(impl_->write_mutex);
    // Node centres are in the tree's frame (the anchor is steady under write_mutex).
    const Eigen::Vector3d lo = map_lo - impl_->anchorOffset(), hi = map_hi - impl_->anchorOffset();
    deleted = impl_->deleteSliced(
        [&](const octomap::point3d& c, double half) {
          bool inside = true, outside = false;
          for (int a = 0; a < 3; ++a) {
            const double v = c(static_cast<unsigned>(a));
            if (v + half < lo[a] || v - half > hi[a]) outside = true;
            if (v - half < lo[a] || v + half > hi[a]) inside = false;
          }
          if (outside) return Overlap::kOutside;
          return inside ? Overlap::kInside : Overlap::kPartial;
        },
        false);
  }
  if (deleted > 0) {
    impl_->shrinkBound();
    impl_->stampBox(map_lo, map_hi);
  }
  impl_->refreshCounts();
  return deleted;
}

void ObstacleOctree::reset() {
  Impl& m = *impl_;
  auto dropQueue = [&m] {
    std::lock_guard q(m.queue_mutex);
    m.stats.scans_dropped += m.queued_scans;
    m.queue.clear();
    m.queued_scans = 0;
    m.stats.queue_depth = 0;
    m.generation += 1;
  };
  dropQueue();  // an update under way stops at its next slice and lets go of write_mutex
  {
    MapTree old(m.config.resolution_m);  // the old tree, freed after the lock is let go
    std::lock_guard writer(m.write_mutex);
    std::unique_lock lock(m.tree_mutex);
    const auto start = Clock::now();
    dropQueue();  // what was submitted while the update stopped belongs to the old map too
    m.tree.moveInto(old);
    {
      std::lock_guard sources(m.sources_mutex);
      m.source_positions.clear();
      m.last_trim_positions.clear();
      m.anchor_positions.clear();  // the anchor stays: the next scan moves it if it must
    }
    m.recordHold(msSince(start));
    lock.unlock();
  }
  m.shrinkBound();
  m.stampAll();
  m.refreshCounts();
}

std::string ObstacleOctree::binarySnapshot() const {
  std::ostringstream out;
  std::shared_lock lock(impl_->tree_mutex);
  impl_->tree.writeBinaryConst(out);
  return std::move(out).str();
}

std::string ObstacleOctree::prunedBinarySnapshot() const {
  std::shared_lock lock(impl_->tree_mutex);
  return prunedBinaryTree(impl_->tree);
}

std::string ObstacleOctree::fullSnapshot() const {
  std::ostringstream out;
  std::shared_lock lock(impl_->tree_mutex);
  impl_->tree.write(out);
  return std::move(out).str();
}

namespace {
// Keeps every k-th voxel (four floats each) of `out`, k = ceil(count / max); all when max is 0.
void thinVoxels(std::vector<float>& out, std::size_t max_voxels) {
  const std::size_t count = out.size() / 4;
  if (max_voxels == 0 || count <= max_voxels) return;
  const std::size_t k = (count + max_voxels - 1) / max_voxels;
  std::size_t kept = 0;
  for (std::size_t i = 0; i < count; i += k, ++kept)
    std::copy_n(out.begin() + static_cast<std::ptrdiff_t>(4 * i), 4,
                out.begin() + static_cast<std::ptrdiff_t>(4 * kept));
  out.resize(4 * kept);
}
}  // namespace

std::vector<float> ObstacleOctree::occupiedVoxels(std::size_t max_voxels) const {
  std::vector<float> out;
  std::shared_lock lock(impl_->tree_mutex);
  const MapTree& tree = impl_->tree;
  const Eigen::Vector3d offset = impl_->anchorOffset();
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    if (!tree.isNodeOccupied(*it)) continue;
    const octomap::point3d c = it.getCoordinate();
    out.insert(out.end(),
               {static_cast<float>(c.x() + offset.x()), static_cast<float>(c.y() + offset.y()),
                c.z(), static_cast<float>(it.getSize())});
  }
  thinVoxels(out, max_voxels);
  return out;
}

double ObstacleOctree::occupancy(const Eigen::Vector3d& map_p) const {
  std::shared_lock lock(impl_->tree_mutex);
  const Eigen::Vector3d p = map_p - impl_->anchorOffset();
  const octomap::OcTreeNode* node = impl_->tree.search(p.x(), p.y(), p.z());
  return node == nullptr ? -1.0 : node->getOccupancy();
}

bool ObstacleOctree::isOccupied(const Eigen::Vector3d& map_p) const {
  std::shared_lock lock(impl_->tree_mutex);
  const Eigen::Vector3d p = map_p - impl_->anchorOffset();
  const octomap::OcTreeNode* node = impl_->tree.search(p.x(), p.y(), p.z());
  return node != nullptr && impl_->tree.isNodeOccupied(node);
}

// ---- regions --------------------------------------------------------------------------------

namespace {

// A region's place in the live tree's keys: x keys [kx0, kx0 + side), y likewise, all z; `depth`
// is the depth of a node exactly one region wide.
struct RegionKeys {
  bool inside = false;  // within the live tree's key range
  long kx0 = 0, ky0 = 0;
  long side = 0;
  unsigned depth = 0;
};

// `ax`, `ay`: the anchor in voxels (the map voxel at key kTreeMaxVal).
RegionKeys regionKeys(std::int64_t rx, std::int64_t ry, double size_m, double resolution, long ax,
                      long ay) {
  RegionKeys k;
  k.side = std::lround(size_m / resolution);
  unsigned levels = 0;
  while ((1L << levels) < k.side) ++levels;
  k.depth = kTreeDepth - levels;
  const long x0 = static_cast<long>(rx) * k.side + kTreeMaxVal - ax;
  const long y0 = static_cast<long>(ry) * k.side + kTreeMaxVal - ay;
  k.kx0 = x0;
  k.ky0 = y0;
  k.inside = (1L << levels) == k.side && x0 >= 0 && y0 >= 0 && x0 + k.side <= 65536 &&
             y0 + k.side <= 65536;
  return k;
}

octomap::OcTreeKey offsetKey(const octomap::OcTreeKey& k, long dx, long dy) {
  return octomap::OcTreeKey(static_cast<octomap::key_type>(k.k[0] + dx),
                            static_cast<octomap::key_type>(k.k[1] + dy), k.k[2]);
}

void configureTree(octomap::OcTree& tree, const OctreeConfig& c) {
  tree.setProbHit(c.prob_hit);
  tree.setProbMiss(c.prob_miss);
  tree.setClampingThresMin(c.clamping_min);
  tree.setClampingThresMax(c.clamping_max);
}

// Copies the leaves of `from` inside the key box into `to` (empty where `to` knows the voxel),
// keys shifted by (dx, dy). A leaf wider than the box is cut to it in nodes of `clip_depth`.
// `step()` runs before each leaf (it may release and retake the lock on `to`); the copy stops
// when it returns false.
template <typename From, typename Step>
std::size_t copyLeaves(const From& from, MapTree& to, const octomap::OcTreeKey& lo,
                       const octomap::OcTreeKey& hi, unsigned clip_depth, long dx, long dy,
                       Step&& step) {
  std::size_t copied = 0;
  for (auto it = from.begin_leafs_bbx(lo, hi), end = from.end_leafs_bbx(); it != end; ++it) {
    if (!step()) break;
    const unsigned depth = it.getDepth();
    const float value = it->getLogOdds();
    const octomap::OcTreeKey corner = it.getIndexKey();
    // OctoMap's box iterator also yields a node whose last key lies one below the box (its test
    // is min <= centre + half, one past the node): a leaf of the west or south neighbour along
    // the edge. Not the box's: a region's file would carry its neighbours' edge leaves as they
    // were when it was written, and those would come and go with the neighbour's nodes.
    const long width = 1L << (kTreeDepth - depth);
    bool outside = false;
    for (int a = 0; a < 3; ++a) outside |= corner.k[a] + width <= lo.k[a] || corner.k[a] > hi.k[a];
    if (outside) continue;
    if (depth >= clip_depth) {
      copied += to.setUnknownAtDepth(offsetKey(corner, dx, dy), depth, value);
      continue;
    }
    // Wider than the box: its part inside, as nodes one box wide (z in the same steps).
    const long step = 1L << (kTreeDepth - clip_depth);
    const long span = 1L << (kTreeDepth - depth);
    for (long z = corner.k[2]; z < corner.k[2] + span; z += step) {
      const octomap::OcTreeKey k(lo.k[0], lo.k[1], static_cast<octomap::key_type>(z));
      copied += to.setUnknownAtDepth(offsetKey(k, dx, dy), clip_depth, value);
    }
  }
  return copied;
}

}  // namespace

namespace {

// An ostream's bytes appended to a string the caller keeps (its capacity reused from one region
// to the next, where an ostringstream grows a buffer of its own per file and str() copies it).
class StringSink : public std::streambuf {
 public:
  explicit StringSink(std::string& out) : out_(out) {}

 protected:
  int_type overflow(int_type c) override {
    if (c != traits_type::eof()) out_.push_back(traits_type::to_char_type(c));
    return traits_type::not_eof(c);
  }
  std::streamsize xsputn(const char* data, std::streamsize n) override {
    out_.append(data, static_cast<std::size_t>(n));
    return n;
  }

 private:
  std::string& out_;
};

}  // namespace

std::string ObstacleOctree::regionSnapshot(std::int64_t rx, std::int64_t ry, double size_m,
                                           bool take,
                                           const std::function<void(const std::string&)>& copied,
                                           const std::string* under, bool* refused) {
  std::string data;
  regionSnapshotInto(data, rx, ry, size_m, take, copied, under, refused);
  return data;
}

void ObstacleOctree::regionSnapshotInto(std::string& data, std::int64_t rx, std::int64_t ry,
                                        double size_m, bool take,
                                        const std::function<void(const std::string&)>& copied,
                                        const std::string* under, bool* refused) {
  data.clear();
  if (refused != nullptr) *refused = false;
  // The copy's tree (only where a file is not written from the live nodes: a tree's
  // construction alone allocates OctoMap's ray buffer, ~600 KB).
  std::optional<MapTree> local_tree;
  auto always = [] { return true; };
  // The region's leaves into `local`; false when the live tree's key range does not hold it. The
  // anchor the keys depend on moves only under write_mutex and the exclusive tree lock together,
  // so under the shared lock it is steady.
  std::size_t n = 0;
  auto copy = [&]() -> bool {
    std::shared_lock lock(impl_->tree_mutex);
    const RegionKeys k = regionKeys(rx, ry, size_m, config_.resolution_m, impl_->anchor_vx.load(),
                                    impl_->anchor_vy.load());
    if (!k.inside) return false;
    const octomap::OcTreeKey lo(static_cast<octomap::key_type>(k.kx0),
                                static_cast<octomap::key_type>(k.ky0), 0);
    const octomap::OcTreeKey hi(static_cast<octomap::key_type>(k.kx0 + k.side - 1),
                                static_cast<octomap::key_type>(k.ky0 + k.side - 1), 65535);
    // Local keys: the region's corner moves to the local origin (key 32768).
    local_tree.emplace(config_.resolution_m);
    configureTree(*local_tree, config_);
    n = copyLeaves(impl_->tree, *local_tree, lo, hi, k.depth, kTreeMaxVal - k.kx0,
                   kTreeMaxVal - k.ky0, always);
    return true;
  };
  auto serialize = [&] {
    MapTree& local = *local_tree;
    if (under != nullptr && !under->empty()) {
      // The stored copy under the live leaves (local keys, both with the corner at kTreeMaxVal).
      const long side = std::lround(size_m / config_.resolution_m);
      const octomap::OcTreeKey lo(kTreeMaxVal, kTreeMaxVal, 0);
      const octomap::OcTreeKey hi(static_cast<octomap::key_type>(kTreeMaxVal + side - 1),
                                  static_cast<octomap::key_type>(kTreeMaxVal + side - 1), 65535);
      forEachOtLeafInBox(*under, config_.resolution_m, lo, hi,
                         [&](const octomap::OcTreeKey& key, unsigned depth, float log_odds) {
                           const octomap::OcTreeKey corner = octomap::computeIndexKey(
                               static_cast<octomap::key_type>(kTreeDepth - depth), key);
                           const long w = 1L << (kTreeDepth - depth);
                           for (int a = 0; a < 2; ++a)
                             if (corner.k[a] < kTreeMaxVal || corner.k[a] + w > kTreeMaxVal + side)
                               return;  // not the region's own leaf
                           local.setUnknownAtDepth(corner, depth, log_odds);
                         });
    }
    local.updateInnerOccupancy();
    StringSink sink(data);
    std::ostream out(&sink);
    local.write(out);
  };
  // Without a stored copy under it, the file is written straight from the live nodes under the
  // shared lock (writeRegionOt: the same bytes as the copy's, without the copy).
  const bool direct = (under == nullptr || under->empty()) && impl_->region_files_direct;
  auto fill = [&] {
    if (direct) {
      std::shared_lock lock(impl_->tree_mutex);
      const RegionKeys k = regionKeys(rx, ry, size_m, config_.resolution_m, impl_->anchor_vx.load(),
                                      impl_->anchor_vy.load());
      if (!k.inside) return;
      if (k.kx0 % k.side == 0 && k.ky0 % k.side == 0) {
        writeRegionOt(impl_->tree, k.depth, k.kx0, k.ky0, data);
        return;
      }
    }
    if (copy() && n > 0) serialize();
  };
  if (!take) {
    fill();
    return;
  }
  // Copied under the shared lock, then deleted in slices of the exclusive one; write_mutex
  // keeps every other writer out in between, so nothing inserted meanwhile is lost. `copied`
  // sees the bytes before the deletion starts (readers of the caller then find the region in
  // its copy while the live tree loses it).
  {
    std::lock_guard writer(impl_->write_mutex);
    if (impl_->claims(rx, ry, size_m)) {
      if (refused != nullptr) *refused = true;
      return;
    }
    fill();
    if (data.empty()) return;
    if (copied) copied(data);
    // The region's corner in the tree's frame (node centres are there).
    const Eigen::Vector3d offset = impl_->anchorOffset();
    const double x0 = static_cast<double>(rx) * size_m - offset.x(),
                 y0 = static_cast<double>(ry) * size_m - offset.y();
    impl_->deleteSliced(
        [&](const octomap::point3d& c, double half) {
          const bool out = c.x() + half <= x0 || c.x() - half >= x0 + size_m ||
                           c.y() + half <= y0 || c.y() - half >= y0 + size_m;
          if (out) return Overlap::kOutside;
          const bool in = c.x() - half >= x0 && c.x() + half <= x0 + size_m && c.y() - half >= y0 &&
                          c.y() + half <= y0 + size_m;
          return in ? Overlap::kInside : Overlap::kPartial;
        },
        false);
  }
  impl_->shrinkBound();  // the region's squares leave the live bound
  std::vector<std::pair<std::int64_t, std::int64_t>> region{{rx, ry}};
  impl_->stampRegions(region);
  impl_->counts_due = true;
}

bool ObstacleOctree::streamRegionFile(
    std::int64_t rx, std::int64_t ry, double size_m, std::size_t piece_bytes,
    const std::function<void(std::size_t)>& begin,
    const std::function<void(std::size_t, const char*, std::size_t)>& write) const {
  if (!impl_->region_files_direct) return false;
  std::shared_lock lock(impl_->tree_mutex);
  const RegionKeys k = regionKeys(rx, ry, size_m, config_.resolution_m, impl_->anchor_vx.load(),
                                  impl_->anchor_vy.load());
  if (!k.inside) return true;  // the key range does not hold it: nothing live there
  if (k.kx0 % k.side != 0 || k.ky0 % k.side != 0) return false;
  streamRegionOt(impl_->tree, k.depth, k.kx0, k.ky0, piece_bytes, begin, write);
  return true;
}

void ObstacleOctree::setRegionFilesFromLiveNodes(bool on) { impl_->region_files_direct = on; }

void ObstacleOctree::setMergeFreeSpace(bool on) {
  std::lock_guard writer(impl_->write_mutex);
  impl_->tree.setMergeFree(on);
}

std::size_t ObstacleOctree::loadRegion(std::int64_t rx, std::int64_t ry, double size_m,
                                       const std::string& data) {
  return loadRegionParts(rx, ry, size_m, data, 1, 1);
}

std::size_t ObstacleOctree::loadRegionParts(std::int64_t rx, std::int64_t ry, double size_m,
                                            const std::string& data, unsigned per_side,
                                            std::uint64_t parts) {
  if (data.empty() || parts == 0 || !holdsRegion(rx, ry, size_m)) return 0;
  const long side = std::lround(size_m / config_.resolution_m);
  if (per_side == 0 || per_side > 8 || (per_side & (per_side - 1)) != 0 || side % per_side != 0)
    throw std::invalid_argument("a region's parts must be 1, 2, 4 or 8 per side");
  const long part = side / static_cast<long>(per_side);
  unsigned part_levels = 0;
  while ((1L << part_levels) < part) ++part_levels;
  const unsigned part_depth = kTreeDepth - part_levels;
  auto wanted = [&](long i, long j) {
    return i >= 0 && j >= 0 && i < static_cast<long>(per_side) && j < static_cast<long>(per_side) &&
           ((parts >> (j * static_cast<long>(per_side) + i)) & 1u) != 0;
  };
  // The wanted parts' leaves (region keys: its corner at kTreeMaxVal), read from the bytes before
  // any lock is taken; a leaf wider than a part is cut into part-wide nodes, as copyLeaves does.
  struct Leaf {
    octomap::OcTreeKey corner;
    unsigned depth;
    float log_odds;
  };
  std::vector<Leaf> leaves;
  long lo_i = per_side, lo_j = per_side, hi_i = -1, hi_j = -1;
  for (long j = 0; j < static_cast<long>(per_side); ++j)
    for (long i = 0; i < static_cast<long>(per_side); ++i)
      if (wanted(i, j)) {
        lo_i = std::min(lo_i, i), hi_i = std::max(hi_i, i);
        lo_j = std::min(lo_j, j), hi_j = std::max(hi_j, j);
      }
  const octomap::OcTreeKey lo(static_cast<octomap::key_type>(kTreeMaxVal + lo_i * part),
                              static_cast<octomap::key_type>(kTreeMaxVal + lo_j * part), 0);
  const octomap::OcTreeKey hi(static_cast<octomap::key_type>(kTreeMaxVal + (hi_i + 1) * part - 1),
                              static_cast<octomap::key_type>(kTreeMaxVal + (hi_j + 1) * part - 1),
                              65535);
  forEachOtLeafInBox(
      data, config_.resolution_m, lo, hi,
      [&](const octomap::OcTreeKey& key, unsigned depth, float log_odds) {
        const octomap::OcTreeKey corner =
            octomap::computeIndexKey(static_cast<octomap::key_type>(kTreeDepth - depth), key);
        const long width = 1L << (kTreeDepth - depth);
        const long x = static_cast<long>(corner.k[0]) - kTreeMaxVal,
                   y = static_cast<long>(corner.k[1]) - kTreeMaxVal;
        if (width <= part) {
          // Not the region's (a neighbour's edge leaf in an older file): left out.
          if (x < 0 || y < 0 || x >= side || y >= side) return;
          if (wanted(x / part, y / part)) leaves.push_back({corner, depth, log_odds});
          return;
        }
        for (long px = std::max(x, 0L); px < std::min(x + width, side); px += part)
          for (long py = std::max(y, 0L); py < std::min(y + width, side); py += part) {
            if (!wanted(px / part, py / part)) continue;
            for (long z = corner.k[2]; z < corner.k[2] + width; z += part)
              leaves.push_back({octomap::OcTreeKey(static_cast<octomap::key_type>(kTreeMaxVal + px),
                                                   static_cast<octomap::key_type>(kTreeMaxVal + py),
                                                   static_cast<octomap::key_type>(z)),
                                part_depth, log_odds});
          }
      });
  // Nothing stored in those parts: no writer's turn taken (the worker's update waited for one).
  if (leaves.empty()) return 0;
  std::size_t copied = 0;
  // The parts' squares into the live bound before the first leaf, retired after the last.
  const long rx0 = static_cast<long>(rx) * side, ry0 = static_cast<long>(ry) * side;
  const Impl::Squares squares =
      leaves.empty()
          ? Impl::Squares{}
          : Impl::squaresOfVoxels(rx0 + lo_i * part, ry0 + lo_j * part, rx0 + (hi_i + 1) * part - 1,
                                  ry0 + (hi_j + 1) * part - 1);
  impl_->announce(squares);
  {
    // The anchor moves only under write_mutex: held throughout, the keys stay the region's.
    std::lock_guard writer(impl_->write_mutex);
    const RegionKeys k = regionKeys(rx, ry, size_m, config_.resolution_m, impl_->anchor_vx.load(),
                                    impl_->anchor_vy.load());
    if (!k.inside) return 0;
    const long dx = k.kx0 - kTreeMaxVal, dy = k.ky0 - kTreeMaxVal;
    // In slices of the exclusive lock (write_mutex keeps other writers out in between); then the
    // inner nodes of the parts and their ancestors only, not the whole tree.
    Impl::ExclusiveSlices slices(*impl_, impl_->generation.load(), false);
    if (slices.begin()) {
      for (const Leaf& leaf : leaves) {
        if (!slices.step()) break;
        copied += impl_->tree.setUnknownAtDepth(offsetKey(leaf.corner, dx, dy), leaf.depth,
                                                leaf.log_odds);
      }
      for (long j = 0; j < static_cast<long>(per_side) && copied > 0 && slices.live(); ++j)
        for (long i = 0; i < static_cast<long>(per_side) && slices.live(); ++i) {
          if (!wanted(i, j)) continue;
          const octomap::OcTreeKey corner(static_cast<octomap::key_type>(k.kx0 + i * part),
                                          static_cast<octomap::key_type>(k.ky0 + j * part), 0);
          impl_->tree.refreshInner(corner, part_depth, [&] { return slices.step(); });
        }
    }
  }
  impl_->retire(squares);
  if (copied > 0) {
    std::vector<std::pair<std::int64_t, std::int64_t>> region{{rx, ry}};
    impl_->stampRegions(region);
    impl_->counts_due = true;
  }
  return copied;
}

void ObstacleOctree::trackRegionChanges(double size_m) {
  const long side = std::lround(size_m / config_.resolution_m);
  int shift = 0;
  while (shift < 16 && (1L << shift) < side) ++shift;
  std::lock_guard lock(impl_->stamp_mutex);
  impl_->stamp_shift = (1L << shift) == side && shift <= 15 ? shift : -1;
  impl_->stamps.clear();
  impl_->stamp_all = ++impl_->stamp_clock;
}

std::uint64_t ObstacleOctree::regionStamp(std::int64_t rx, std::int64_t ry) const {
  std::lock_guard lock(impl_->stamp_mutex);
  const auto it = impl_->stamps.find({rx, ry});
  return std::max(impl_->stamp_all, it == impl_->stamps.end() ? 0 : it->second);
}

std::vector<std::pair<std::int64_t, std::int64_t>> ObstacleOctree::liveRegions(
    double size_m) const {
  std::vector<std::pair<std::int64_t, std::int64_t>> out;
  TimedSharedLock lock(impl_->tree_mutex, "octree_tree");
  const long ax = impl_->anchor_vx.load(), ay = impl_->anchor_vy.load();
  const RegionKeys k0 = regionKeys(0, 0, size_m, config_.resolution_m, 0, 0);
  const MapTree& tree = impl_->tree;
  for (auto it = tree.begin_tree(static_cast<unsigned char>(k0.depth)), end = tree.end_tree();
       it != end; ++it) {
    if (it.getDepth() != k0.depth && !it.isLeaf()) continue;
    if (it.getDepth() < k0.depth && !it.isLeaf()) continue;
    const octomap::OcTreeKey corner = it.getIndexKey();
    const long span = 1L << (kTreeDepth - std::min<unsigned>(it.getDepth(), k0.depth));
    for (long x = corner.k[0]; x < corner.k[0] + span; x += k0.side)
      for (long y = corner.k[1]; y < corner.k[1] + span; y += k0.side)
        out.emplace_back(floorDivide(x - kTreeMaxVal + ax, k0.side),
                         floorDivide(y - kTreeMaxVal + ay, k0.side));
  }
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

void ObstacleOctree::setRadiusTrim(bool on) { impl_->radius_trim.store(on); }

// ---- anchor ---------------------------------------------------------------------------------

Eigen::Vector2d ObstacleOctree::anchor() const { return impl_->anchorOffset().head<2>(); }

void ObstacleOctree::alignAnchor(double region_size_m) {
  const long side = std::lround(region_size_m / config_.resolution_m);
  long step = 8192;  // 2^13 voxels: the key range (2^16) is ±4 steps
  while (side > 0 && step % side != 0 && step <= 16384) step *= 2;
  impl_->anchor_step_vox.store(side > 0 && step <= 16384 ? step : 0);
}

double ObstacleOctree::anchorStep() const {
  return static_cast<double>(impl_->anchor_step_vox.load()) * config_.resolution_m;
}

void ObstacleOctree::setReachHandler(ReachHandler handler, double square_m) {
  int shift = -1;
  if (handler) {
    const long side = std::lround(square_m / config_.resolution_m);
    for (int b = 0; b <= 15; ++b)
      if ((1L << b) == side) shift = b;
    if (shift < 0 || std::abs(static_cast<double>(side) * config_.resolution_m - square_m) > 1e-9)
      throw std::invalid_argument("the reach handler's square must be resolution · 2^k, k ≤ 15");
  }
  std::lock_guard lock(impl_->handler_mutex);
  impl_->reach_handler = std::move(handler);
  impl_->reach_square_m = impl_->reach_handler ? square_m : 0.0;
  impl_->reach_shift = impl_->reach_handler ? shift : -1;
}

void ObstacleOctree::setAnchorHandler(AnchorHandler handler) {
  std::lock_guard lock(impl_->handler_mutex);
  impl_->anchor_handler = std::move(handler);
}

bool ObstacleOctree::holdsRegion(std::int64_t rx, std::int64_t ry, double size_m) const {
  return holdsRegion(rx, ry, size_m, anchor());
}

bool ObstacleOctree::holdsRegion(std::int64_t rx, std::int64_t ry, double size_m,
                                 const Eigen::Vector2d& at) const {
  const double res = config_.resolution_m;
  return regionKeys(rx, ry, size_m, res, std::lround(at.x() / res), std::lround(at.y() / res))
      .inside;
}

std::vector<ObstacleOctree::RegionFile> ObstacleOctree::reanchor(
    const Eigen::Vector2d& anchor, double region_size_m,
    const std::function<void(const std::vector<RegionFile>&)>& handed) {
  Impl& m = *impl_;
  std::vector<RegionFile> spilled;
  const long step = m.anchor_step_vox.load();
  const double res = config_.resolution_m, step_m = static_cast<double>(step) * res;
  if (step <= 0 || !anchor.allFinite() || anchor.cwiseAbs().maxCoeff() > 1e12) return spilled;
  const long nx = std::lround(anchor.x() / step_m) * step;
  const long ny = std::lround(anchor.y() / step_m) * step;
  const auto start = Clock::now();
  std::lock_guard writer(m.write_mutex);
  const long ox = m.anchor_vx.load(), oy = m.anchor_vy.load();
  if (nx == ox && ny == oy) return spilled;
  const long dx = ox - nx, dy = oy - ny;  // new key = old key + (dx, dy)
  const long side = region_size_m > 0.0 ? std::lround(region_size_m / res) : 0;
  // A leaf wider than `unit` is cut into nodes that wide, so that none crosses the new key range's
  // edge (a multiple of the step) or a region's (never in practice: leaves are at most a region).
  const long unit = side > 0 ? std::min(step, side) : step;
  unsigned unit_levels = 0;
  while ((1L << unit_levels) < unit) ++unit_levels;
  const unsigned unit_depth = kTreeDepth - unit_levels;
  MapTree fresh(res);
  configureTree(fresh, config_);
  std::map<std::pair<std::int64_t, std::int64_t>, std::unique_ptr<MapTree>> regions;
  std::size_t dropped = 0;
  const std::uint64_t gen = m.generation.load();
  auto live = [&] { return gen == m.generation.load() && !m.stopping.load(); };
  const bool on_worker = std::this_thread::get_id() == m.worker.get_id();
  auto place = [&](const octomap::OcTreeKey& corner, unsigned depth, float value) {
    const long span = 1L << (kTreeDepth - depth);
    const long x = corner.k[0] + dx, y = corner.k[1] + dy;
    if (x >= 0 && y >= 0 && x + span <= 65536 && y + span <= 65536) {
      fresh.setUnknownAtDepth(offsetKey(corner, dx, dy), depth, value);
      return;
    }
    if (side <= 0) {
      ++dropped;
      return;
    }
    // Map voxel of the corner, then the region's own keys (its corner at the local origin).
    const long mx = corner.k[0] - kTreeMaxVal + ox, my = corner.k[1] - kTreeMaxVal + oy;
    const std::int64_t rx = floorDivide(mx, side), ry = floorDivide(my, side);
    std::unique_ptr<MapTree>& tree = regions[{rx, ry}];
    if (!tree) {
      tree = std::make_unique<MapTree>(res);
      configureTree(*tree, config_);
    }
    tree->setUnknownAtDepth(
        offsetKey(corner, ox - static_cast<long>(rx) * side, oy - static_cast<long>(ry) * side),
        depth, value);
  };
  {
    // Copied under the shared lock: readers go on with the old tree; write_mutex keeps every
    // other writer (and the worker's next update) out, so nothing changes under the copy.
    std::shared_lock lock(m.tree_mutex);
    std::size_t n = 0;
    for (auto it = m.tree.begin_leafs(), end = m.tree.end_leafs(); it != end; ++it) {
      if (++n % Impl::kCheckEvery == 0) {
        if (!live()) return {};  // reset() waits for write_mutex: the old tree goes anyway
        if (on_worker) m.waitWhileHeld();
      }
      const unsigned depth = it.getDepth();
      const float value = it->getLogOdds();
      const octomap::OcTreeKey corner = it.getIndexKey();
      const long span = 1L << (kTreeDepth - depth);
      if (span <= unit) {
        place(corner, depth, value);
        continue;
      }
      for (long x = 0; x < span; x += unit)
        for (long y = 0; y < span; y += unit)
          for (long z = 0; z < span; z += unit)
            place(octomap::OcTreeKey(static_cast<octomap::key_type>(corner.k[0] + x),
                                     static_cast<octomap::key_type>(corner.k[1] + y),
                                     static_cast<octomap::key_type>(corner.k[2] + z)),
                  unit_depth, value);
    }
  }
  fresh.updateInnerOccupancy();
  for (auto& [key, tree] : regions) {
    tree->updateInnerOccupancy();
    std::ostringstream file;
    tree->write(file);
    spilled.push_back({key.first, key.second, std::move(file).str()});
  }
  if (!live()) return {};
  if (handed) handed(spilled);
  {
    MapTree old(res);  // declared before the lock: freed after it is let go
    std::unique_lock lock(m.tree_mutex);
    const auto hold = Clock::now();
    m.tree.moveInto(old);
    fresh.moveInto(m.tree);
    m.anchor_vx.store(nx);
    m.anchor_vy.store(ny);
    m.recordHold(msSince(hold));
    lock.unlock();
  }
  m.shrinkBound();  // without what the move handed on or dropped
  m.stampAll();     // the same voxels in the map frame, but a store writes its regions anew
  {
    std::lock_guard q(m.queue_mutex);
    m.stats.reanchors += 1;
    m.stats.reanchor_ms_last = msSince(start);
    m.stats.reanchor_dropped_leaves += dropped;
  }
  m.refreshCounts();
  return spilled;
}

void ObstacleOctree::forgetSource(std::uint32_t source) {
  std::lock_guard lock(impl_->sources_mutex);
  impl_->source_positions.erase(source);
  impl_->last_trim_positions.erase(source);
  impl_->anchor_positions.erase(source);
}

namespace {
// The key of coordinate v (tree frame: map minus the tree's origin) on one axis, clamped to the
// key range (an infinite or out-of-range bound becomes its end); OctoMap's coordToKey otherwise.
octomap::key_type clampedKey(double v, double resolution) {
  const double k = std::floor(v / resolution) + static_cast<double>(kTreeMaxVal);
  if (!(k > 0.0)) return 0;  // NaN and below the range
  return k >= 65535.0 ? octomap::key_type{65535} : static_cast<octomap::key_type>(k);
}

// The keys of the map box [min, max] in a tree whose coordinate origin is map (ox, oy, 0);
// false when the box holds no key.
bool keyBox(const Eigen::Vector3d& min, const Eigen::Vector3d& max, double ox, double oy,
            double res, octomap::OcTreeKey& lo, octomap::OcTreeKey& hi) {
  lo = octomap::OcTreeKey(clampedKey(min.x() - ox, res), clampedKey(min.y() - oy, res),
                          clampedKey(min.z(), res));
  hi = octomap::OcTreeKey(clampedKey(max.x() - ox, res), clampedKey(max.y() - oy, res),
                          clampedKey(max.z(), res));
  return lo.k[0] <= hi.k[0] && lo.k[1] <= hi.k[1] && lo.k[2] <= hi.k[2];
}

// One leaf (its iterator key and depth; `c` its centre, map frame) into `to` when the centre
// lies in the map box, keys shifted by (dx, dy).
void copyLeaf(MapTree& to, const Eigen::Vector3d& c, const octomap::OcTreeKey& key, unsigned depth,
              float log_odds, long dx, long dy, const Eigen::Vector3d& min,
              const Eigen::Vector3d& max) {
  const double half = to.getNodeSize(depth) / 2.0, res = to.getResolution();
  if (depth < kTreeDepth) {
    // A leaf wider than a voxel: whole when every finest voxel's centre is in the box, else its
    // eight children (the same value) each by the same rule, so that the box holds the finest
    // voxels whose centre is inside however the tree is pruned.
    const Eigen::Vector3d inner = Eigen::Vector3d::Constant(half - res / 2.0);
    const bool whole =
        ((c - inner).array() >= min.array()).all() && ((c + inner).array() <= max.array()).all();
    const bool none =
        ((c + inner).array() < min.array()).any() || ((c - inner).array() > max.array()).any();
    if (none) return;
    if (!whole) {
      const octomap::OcTreeKey corner =
          octomap::computeIndexKey(static_cast<octomap::key_type>(kTreeDepth - depth), key);
      const auto w = static_cast<octomap::key_type>(1u << (kTreeDepth - depth - 1));
      for (unsigned i = 0; i < 8; ++i) {
        const octomap::OcTreeKey child(
            static_cast<octomap::key_type>(corner.k[0] + ((i & 1u) ? w : 0)),
            static_cast<octomap::key_type>(corner.k[1] + ((i & 2u) ? w : 0)),
            static_cast<octomap::key_type>(corner.k[2] + ((i & 4u) ? w : 0)));
        const Eigen::Vector3d cc(c.x() + ((i & 1u) ? half : -half) / 2.0,
                                 c.y() + ((i & 2u) ? half : -half) / 2.0,
                                 c.z() + ((i & 4u) ? half : -half) / 2.0);
        copyLeaf(to, cc, child, depth + 1, log_odds, dx, dy, min, max);
      }
      return;
    }
  } else if ((c.array() < min.array()).any() || (c.array() > max.array()).any()) {
    return;
  }
  const octomap::OcTreeKey corner =
      octomap::computeIndexKey(static_cast<octomap::key_type>(kTreeDepth - depth), key);
  const long x = corner.k[0] + dx, y = corner.k[1] + dy;
  if (x < 0 || y < 0 || x > 65535 || y > 65535) return;
  to.setUnknownAtDepth(offsetKey(corner, dx, dy), depth, log_odds);
}

// Copies the leaves of the live tree (its origin at map (ox, oy, 0): the anchor) whose centre
// lies in the map box into `to`, keys shifted by (dx, dy). Only the leaves that overlap the box's
// keys are visited (a leaf whose centre is inside does): a small box over a big live tree was a
// walk of every leaf (measured: 40 % of a server's CPU answering /terrain/height far behind, whose
// occupancy reads a 7 x 7-cell box).
void copyBox(const MapTree& from, MapTree& to, long dx, long dy, double ox, double oy,
             const Eigen::Vector3d& min, const Eigen::Vector3d& max) {
  octomap::OcTreeKey lo, hi;
  if (!keyBox(min, max, ox, oy, from.getResolution(), lo, hi)) return;
  for (auto it = from.begin_leafs_bbx(lo, hi), end = from.end_leafs_bbx(); it != end; ++it) {
    const unsigned depth = it.getDepth();
    const octomap::OcTreeKey& k = it.getKey();
    const Eigen::Vector3d c(ox + from.keyToCoord(k[0], depth), oy + from.keyToCoord(k[1], depth),
                            from.keyToCoord(k[2], depth));
    copyLeaf(to, c, k, depth, it->getLogOdds(), dx, dy, min, max);
  }
}
}  // namespace

std::string ObstacleOctree::exportMapMerged(const std::vector<StoredRegion>& stored, double size_m,
                                            const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                            bool full, std::int64_t shift_rx, std::int64_t shift_ry,
                                            bool live) const {
  const double res = config_.resolution_m;
  const long side = std::lround(size_m / res);
  MapTree out(res);
  configureTree(out, config_);
  const long sx = static_cast<long>(shift_rx) * side, sy = static_cast<long>(shift_ry) * side;
  if (live) {
    TimedSharedLock lock(impl_->tree_mutex, "octree_tree");
    // Live keys are relative to the anchor: key + anchor − file shift is the file's key.
    const Eigen::Vector3d offset = impl_->anchorOffset();
    copyBox(impl_->tree, out, impl_->anchor_vx.load() - sx, impl_->anchor_vy.load() - sy,
            offset.x(), offset.y(), min, max);
  }
  // Stored regions: their leaves near the box read from the bytes (no tree built per region),
  // by the same centre test as the live tree's, in the order a parsed tree's iterator gives.
  const MapTree& coords = out;  // keyToCoord of the stored trees' keys (same resolution)
  for (const StoredRegion& r : stored) {
    if (r.data == nullptr || r.data->empty()) continue;
    const double ox = static_cast<double>(r.rx) * size_m, oy = static_cast<double>(r.ry) * size_m;
    const long dx = static_cast<long>(r.rx) * side - sx, dy = static_cast<long>(r.ry) * side - sy;
    octomap::OcTreeKey lo, hi;
    if (!keyBox(min, max, ox, oy, res, lo, hi)) continue;
    forEachOtLeafInBox(*r.data, res, lo, hi,
                       [&](const octomap::OcTreeKey& k, unsigned depth, float log_odds) {
                         const Eigen::Vector3d c(ox + coords.keyToCoord(k[0], depth),
                                                 oy + coords.keyToCoord(k[1], depth),
                                                 coords.keyToCoord(k[2], depth));
                         copyLeaf(out, c, k, depth, log_odds, dx, dy, min, max);
                       });
  }
  out.updateInnerOccupancy();
  std::ostringstream file;
  if (full) {
    out.write(file);
  } else {
    out.writeBinary(file);  // a copy: pruning it to maximum likelihood is fine
  }
  return std::move(file).str();
}

namespace {
// The leaf (its key in `from`'s keys, its centre `c` in the map frame) into region tree `to`
// (keys + (dx, dy)) as copyLeaf does, but a leaf wider than the region (depth < region_depth)
// as its region-wide nodes in the column whose x, y keys start at (kx0, ky0) in `from`'s keys.
void copyRegionLeaf(MapTree& to, const Eigen::Vector3d& c, const octomap::OcTreeKey& key,
                    unsigned depth, float log_odds, long dx, long dy, const Eigen::Vector3d& min,
                    const Eigen::Vector3d& max, unsigned region_depth, long kx0, long ky0) {
  if (depth >= region_depth) {
    copyLeaf(to, c, key, depth, log_odds, dx, dy, min, max);
    return;
  }
  const long side = 1L << (kTreeDepth - region_depth);
  const long span = 1L << (kTreeDepth - depth);
  const octomap::OcTreeKey corner =
      octomap::computeIndexKey(static_cast<octomap::key_type>(kTreeDepth - depth), key);
  if (kx0 < corner.k[0] || kx0 >= corner.k[0] + span || ky0 < corner.k[1] ||
      ky0 >= corner.k[1] + span)
    return;  // it does not cover the column
  const double res = to.getResolution(), half = to.getNodeSize(depth) / 2.0;
  const double piece = static_cast<double>(side) * res;
  // The leaf's corner in the map frame, then each piece's centre.
  const Eigen::Vector3d low = c - Eigen::Vector3d::Constant(half);
  const double px = low.x() + static_cast<double>(kx0 - corner.k[0]) * res + piece / 2.0;
  const double py = low.y() + static_cast<double>(ky0 - corner.k[1]) * res + piece / 2.0;
  for (long z = corner.k[2]; z < corner.k[2] + span; z += side) {
    const octomap::OcTreeKey k(static_cast<octomap::key_type>(kx0),
                               static_cast<octomap::key_type>(ky0),
                               static_cast<octomap::key_type>(z));
    const double pz = low.z() + static_cast<double>(z - corner.k[2]) * res + piece / 2.0;
    copyLeaf(to, Eigen::Vector3d(px, py, pz), k, region_depth, log_odds, dx, dy, min, max);
  }
}
}  // namespace

std::string ObstacleOctree::exportMap(const std::vector<StoredRegion>& stored, double size_m,
                                      const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                      bool full, std::int64_t shift_rx, std::int64_t shift_ry,
                                      bool live) const {
  MapFileRegions regions;
  std::map<std::pair<std::int64_t, std::int64_t>, const std::string*> data;
  for (const StoredRegion& r : stored) {
    if (r.data == nullptr || r.data->empty()) continue;
    regions.keys.emplace_back(r.rx, r.ry);
    data[{r.rx, r.ry}] = r.data;
  }
  regions.read = [&](std::int64_t rx, std::int64_t ry, bool&) {
    const auto it = data.find({rx, ry});
    return it == data.end() ? std::string() : *it->second;
  };
  std::string file;
  const std::pair<std::int64_t, std::int64_t> shift{shift_rx, shift_ry};
  writeMapFile(regions, size_m, min, max, full, live, &shift,
               [&](const char* bytes, std::size_t n) { file.append(bytes, n); });
  return file;
}

std::pair<std::int64_t, std::int64_t> ObstacleOctree::writeMapFile(
    const MapFileRegions& stored, double size_m, const Eigen::Vector3d& min,
    const Eigen::Vector3d& max, bool full, bool live,
    const std::pair<std::int64_t, std::int64_t>* shift,
    const std::function<void(const char*, std::size_t)>& out) const {
  const double res = config_.resolution_m;
  const RegionKeys unit = regionKeys(0, 0, size_m, res, 0, 0);
  const long side = unit.side;
  const unsigned region_depth = unit.depth;
  auto inBox = [&](std::int64_t rx, std::int64_t ry) {
    const double x0 = static_cast<double>(rx) * size_m, y0 = static_cast<double>(ry) * size_m;
    return x0 <= max.x() && x0 + size_m >= min.x() && y0 <= max.y() && y0 + size_m >= min.y();
  };
  // Every region the file may hold: the stored ones given, the live ones in the box.
  std::set<std::pair<std::int64_t, std::int64_t>> regions(stored.keys.begin(), stored.keys.end());
  RegionSpan span;
  if (live)
    for (const auto& [rx, ry] : liveRegions(size_m))
      if (inBox(rx, ry)) {
        regions.insert({rx, ry});
        span.add(rx, ry);
      }
  MapTree params(res);
  configureTree(params, config_);
  MapFileWriter writer(params, full, region_depth);
  const MapTree& coords = params;        // keyToCoord of region keys (same resolution)
  constexpr long kCorner = kTreeMaxVal;  // a region's corner in its own keys
  for (const auto& [rx, ry] : regions) {
    MapTree tree(res);
    configureTree(tree, config_);
    auto turn = [&] {
      bool with_live = live;
      const std::string data = stored.read ? stored.read(rx, ry, with_live) : std::string();
      if (with_live) {
        // The live tree's leaves of the region: live key + (anchor − region corner) is the
        // region's own key.
        TimedSharedLock lock(impl_->tree_mutex, "octree_tree");
        const MapTree& from = impl_->tree;
        const long ax = impl_->anchor_vx.load(), ay = impl_->anchor_vy.load();
        const Eigen::Vector3d offset = impl_->anchorOffset();
        const RegionKeys rk = regionKeys(rx, ry, size_m, res, ax, ay);
        octomap::OcTreeKey lo, hi;
        if (rk.inside && keyBox(min, max, offset.x(), offset.y(), res, lo, hi)) {
          const long x0 = std::max<long>(lo.k[0], rk.kx0),
                     x1 = std::min<long>(hi.k[0], rk.kx0 + side - 1);
          const long y0 = std::max<long>(lo.k[1], rk.ky0),
                     y1 = std::min<long>(hi.k[1], rk.ky0 + side - 1);
          if (x0 <= x1 && y0 <= y1) {
            lo.k[0] = static_cast<octomap::key_type>(x0),
            hi.k[0] = static_cast<octomap::key_type>(x1);
            lo.k[1] = static_cast<octomap::key_type>(y0),
            hi.k[1] = static_cast<octomap::key_type>(y1);
            const long dx = ax - static_cast<long>(rx) * side,
                       dy = ay - static_cast<long>(ry) * side;
            for (auto it = from.begin_leafs_bbx(lo, hi), end = from.end_leafs_bbx(); it != end;
                 ++it) {
              const unsigned depth = it.getDepth();
              const octomap::OcTreeKey& k = it.getKey();
              if (depth >= region_depth) {
                // The box iterator's neighbours along the edge (see copyLeaves) are not this
                // region's: no leaf this deep crosses two.
                const octomap::OcTreeKey corner =
                    octomap::computeIndexKey(static_cast<octomap::key_type>(kTreeDepth - depth), k);
                if (corner.k[0] < rk.kx0 || corner.k[0] >= rk.kx0 + side || corner.k[1] < rk.ky0 ||
                    corner.k[1] >= rk.ky0 + side)
                  continue;
              }
              const Eigen::Vector3d c(offset.x() + from.keyToCoord(k[0], depth),
                                      offset.y() + from.keyToCoord(k[1], depth),
                                      from.keyToCoord(k[2], depth));
              copyRegionLeaf(tree, c, k, depth, it->getLogOdds(), dx, dy, min, max, region_depth,
                             rk.kx0, rk.ky0);
            }
          }
        }
      }
      {
        const double ox = static_cast<double>(rx) * size_m, oy = static_cast<double>(ry) * size_m;
        octomap::OcTreeKey lo, hi;
        if (!data.empty()) {
          span.add(rx, ry);
          if (keyBox(min, max, ox, oy, res, lo, hi))
            forEachOtLeafInBox(data, res, lo, hi,
                               [&](const octomap::OcTreeKey& k, unsigned depth, float v) {
                                 // Only the region's own column (a region's file holds nothing
                                 // else).
                                 if (depth >= region_depth) {
                                   const octomap::OcTreeKey corner = octomap::computeIndexKey(
                                       static_cast<octomap::key_type>(kTreeDepth - depth), k);
                                   if (corner.k[0] < kCorner || corner.k[0] >= kCorner + side ||
                                       corner.k[1] < kCorner || corner.k[1] >= kCorner + side)
                                     return;
                                 }
                                 const Eigen::Vector3d c(ox + coords.keyToCoord(k[0], depth),
                                                         oy + coords.keyToCoord(k[1], depth),
                                                         coords.keyToCoord(k[2], depth));
                                 copyRegionLeaf(tree, c, k, depth, v, 0, 0, min, max, region_depth,
                                                kCorner, kCorner);
                               });
        }
      }
    };
    if (stored.turn) {
      stored.turn(turn);
    } else {
      turn();
    }
    tree.updateInnerOccupancy();
    writer.addRegion(rx, ry, tree);
  }
  const std::pair<std::int64_t, std::int64_t> chosen =
      shift != nullptr ? *shift : octreeFileShift(span, size_m, res);
  writer.finish(chosen.first, chosen.second, out);
  return chosen;
}

std::string ObstacleOctree::exportLive(double size_m, const Eigen::Vector3d& min,
                                       const Eigen::Vector3d& max, bool full,
                                       Eigen::Vector3d& origin) const {
  std::string file;
  // Without stored regions the origin is chosen over the live regions in the box.
  const auto [shift_x, shift_y] =
      writeMapFile({}, size_m, min, max, full, liveMayMeet(min, max), nullptr,
                   [&](const char* bytes, std::size_t n) { file.append(bytes, n); });
  origin = {static_cast<double>(shift_x) * size_m, static_cast<double>(shift_y) * size_m, 0.0};
  return file;
}

// The occupied leaves of exportMap's tree, listed without building it whole: a live leaf wins
// outright, a stored region the live tree has no leaf of in the box is read straight from its
// bytes, and only a stored region that also has live leaves there goes through a tree of its own
// (live leaves first, the stored ones filling what they leave unknown: exportMap's merge, one
// region at a time: a region is a whole node, so no leaf crosses two). No key range is involved:
// the centres are map coordinates, at any distance.
std::vector<float> ObstacleOctree::mapVoxels(const std::vector<StoredRegion>& stored, double size_m,
                                             const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                             std::size_t max_voxels, bool live) const {
  const double res = config_.resolution_m;
  const long side = std::lround(size_m / res);
  MapTree coords(res);  // keyToCoord and the occupancy threshold (configureTree keeps 0.5)
  configureTree(coords, config_);
  const float occupied = coords.getOccupancyThresLog();
  std::vector<float> out;
  auto add = [&](double x, double y, double z, double size) {
    out.insert(out.end(), {static_cast<float>(x), static_cast<float>(y), static_cast<float>(z),
                           static_cast<float>(size)});
  };
  // The stored regions' trees, made for those the live tree has leaves of in the box.
  std::map<std::pair<std::int64_t, std::int64_t>, std::unique_ptr<MapTree>> merged;
  for (const StoredRegion& r : stored)
    if (r.data != nullptr && !r.data->empty()) merged[{r.rx, r.ry}] = nullptr;
  if (live) {
    TimedSharedLock lock(impl_->tree_mutex, "octree_tree");
    const MapTree& tree = impl_->tree;
    const long ax = impl_->anchor_vx.load(), ay = impl_->anchor_vy.load();
    const Eigen::Vector3d offset = impl_->anchorOffset();
    octomap::OcTreeKey lo, hi;
    if (keyBox(min, max, offset.x(), offset.y(), res, lo, hi))
      for (auto it = tree.begin_leafs_bbx(lo, hi), end = tree.end_leafs_bbx(); it != end; ++it) {
        const unsigned depth = it.getDepth();
        const octomap::OcTreeKey& k = it.getKey();
        const Eigen::Vector3d c(offset.x() + tree.keyToCoord(k[0], depth),
                                offset.y() + tree.keyToCoord(k[1], depth),
                                tree.keyToCoord(k[2], depth));
        const std::pair<std::int64_t, std::int64_t> region{
            floorDivide(static_cast<long>(k[0]) - kTreeMaxVal + ax, side),
            floorDivide(static_cast<long>(k[1]) - kTreeMaxVal + ay, side)};
        const auto m = merged.find(region);
        if (m == merged.end()) {
          if (it->getLogOdds() >= occupied && (c.array() >= min.array()).all() &&
              (c.array() <= max.array()).all())
            add(c.x(), c.y(), c.z(), it.getSize());
          continue;
        }
        // copyLeaf's box test: a leaf wider than a voxel across the box's side by its voxels.
        if (!m->second) {
          m->second = std::make_unique<MapTree>(res);
          configureTree(*m->second, config_);
        }
        // Into the region's own frame (its corner at key kTreeMaxVal), as it is stored.
        const RegionKeys rk = regionKeys(region.first, region.second, size_m, res, ax, ay);
        copyLeaf(*m->second, c, k, depth, it->getLogOdds(), kTreeMaxVal - rk.kx0,
                 kTreeMaxVal - rk.ky0, min, max);
      }
  }
  for (const StoredRegion& r : stored) {
    if (r.data == nullptr || r.data->empty()) continue;
    const double ox = static_cast<double>(r.rx) * size_m, oy = static_cast<double>(r.ry) * size_m;
    octomap::OcTreeKey lo, hi;
    if (!keyBox(min, max, ox, oy, res, lo, hi)) continue;
    MapTree* tree = merged[{r.rx, r.ry}].get();
    forEachOtLeafInBox(*r.data, res, lo, hi,
                       [&](const octomap::OcTreeKey& k, unsigned depth, float log_odds) {
                         const Eigen::Vector3d c(ox + coords.keyToCoord(k[0], depth),
                                                 oy + coords.keyToCoord(k[1], depth),
                                                 coords.keyToCoord(k[2], depth));
                         if (tree != nullptr) {
                           copyLeaf(*tree, c, k, depth, log_odds, 0, 0, min, max);
                         } else if (log_odds >= occupied && (c.array() >= min.array()).all() &&
                                    (c.array() <= max.array()).all()) {
                           add(c.x(), c.y(), c.z(), coords.getNodeSize(depth));
                         }
                       });
    if (tree == nullptr) continue;
    for (auto it = tree->begin_leafs(), end = tree->end_leafs(); it != end; ++it)
      if (it->getLogOdds() >= occupied)
        add(ox + it.getX(), oy + it.getY(), it.getZ(), it.getSize());
  }
  thinVoxels(out, max_voxels);
  return out;
}

bool ObstacleOctree::liveMayMeet(const Eigen::Vector3d& min, const Eigen::Vector3d& max) const {
  if (std::isnan(min.x()) || std::isnan(min.y()) || std::isnan(max.x()) || std::isnan(max.y()))
    return true;
  const std::shared_ptr<const Impl::Squares> squares = impl_->bound.load();
  // A leaf's centre lies inside its square; one voxel of room for the rounding of the box.
  const double res = config_.resolution_m;
  const double size = static_cast<double>(1L << Impl::kBoundShift) * res;
  for (const auto& [sx, sy] : *squares) {
    const double x0 = static_cast<double>(sx) * size, y0 = static_cast<double>(sy) * size;
    if (x0 <= max.x() + res && x0 + size >= min.x() - res && y0 <= max.y() + res &&
        y0 + size >= min.y() - res)
      return true;
  }
  return false;
}

std::string ObstacleOctree::clearRegionBox(std::int64_t rx, std::int64_t ry, double size_m,
                                           const std::string& data, const Eigen::Vector3d& min,
                                           const Eigen::Vector3d& max, std::size_t& deleted) const {
  deleted = 0;
  if (data.empty()) return {};
  std::istringstream in(data);
  std::unique_ptr<octomap::AbstractOcTree> read(octomap::AbstractOcTree::read(in));
  const auto* stored = dynamic_cast<const octomap::OcTree*>(read.get());
  if (stored == nullptr || std::abs(stored->getResolution() - config_.resolution_m) > 1e-9)
    throw std::invalid_argument("obstacle region is not an OcTree of this resolution");
  MapTree tree(config_.resolution_m);
  configureTree(tree, config_);
  const long side = std::lround(size_m / config_.resolution_m);
  unsigned levels = 0;
  while ((1L << levels) < side) ++levels;
  const octomap::OcTreeKey lo(kTreeMaxVal, kTreeMaxVal, 0);
  const octomap::OcTreeKey hi(static_cast<octomap::key_type>(kTreeMaxVal + side - 1),
                              static_cast<octomap::key_type>(kTreeMaxVal + side - 1), 65535);
  copyLeaves(*stored, tree, lo, hi, kTreeDepth - levels, 0, 0, [] { return true; });
  // The box in the region's own frame (its corner at the origin), as clearBox decides it.
  const Eigen::Vector3d corner(static_cast<double>(rx) * size_m, static_cast<double>(ry) * size_m,
                               0.0);
  const Eigen::Vector3d a = min - corner, b = max - corner;
  MapTree graveyard(config_.resolution_m);
  deleted = tree.deleteRegion(
      [&](const octomap::point3d& c, double half) {
        bool inside = true, outside = false;
        for (unsigned axis = 0; axis < 3; ++axis) {
          const double v = c(axis);
          if (v + half < a[axis] || v - half > b[axis]) outside = true;
          if (v - half < a[axis] || v + half > b[axis]) inside = false;
        }
        if (outside) return Overlap::kOutside;
        return inside ? Overlap::kInside : Overlap::kPartial;
      },
      [] { return true; }, graveyard);
  if (tree.getRoot() == nullptr || tree.getNumLeafNodes() == 0) return {};
  if (deleted == 0) return data;
  tree.updateInnerOccupancy();
  std::ostringstream file;
  tree.write(file);
  return std::move(file).str();
}

std::uint64_t ObstacleOctree::mapVersion() const { return impl_->map_version.load(); }

OctreeStats ObstacleOctree::stats() const {
  if (impl_->counts_due) impl_->refreshCounts();
  std::lock_guard lock(impl_->queue_mutex);
  OctreeStats s = impl_->stats;
  s.anchor_x = static_cast<double>(impl_->anchor_vx.load()) * config_.resolution_m;
  s.anchor_y = static_cast<double>(impl_->anchor_vy.load()) * config_.resolution_m;
  s.lag_scans = s.scans_submitted - s.scans_inserted - s.scans_dropped;
  s.lock_hold_max_ms = impl_->longest_hold_ms.load();
  s.lock_holds_over_50ms = impl_->long_holds.load();
  return s;
}

}  // namespace terragrid
