#include "region_ot_writer.hpp"

#include <algorithm>
#include <cstring>
#include <functional>
#include <limits>
#include <sstream>

namespace terragrid {
namespace {

constexpr unsigned kTreeDepth = 16;
constexpr long kCorner = 32768;  // the column's corner in the file's keys

// The walk's outputs: `append` adds bytes at the end and returns their offset, `patch` writes a
// float over bytes appended earlier (an inner node's value, known once its children are written).
// The file whole in a string:
struct StringOut {
  std::string& out;
  std::size_t append(const char* bytes, std::size_t n) {
    const std::size_t at = out.size();
    out.append(bytes, n);
    return at;
  }
  void patch(std::size_t at, const char* bytes, std::size_t n) {
    std::memcpy(out.data() + at, bytes, n);
  }
};

// The file in pieces of about `piece` bytes, each handed on once full; a patch of bytes handed on
// already is handed on by itself (only inner nodes whose subtree outgrew a piece: the few near
// the column's top).
struct PieceOut {
  std::size_t piece;
  const std::function<void(std::size_t, const char*, std::size_t)>& write;
  std::string buffer = {};
  std::size_t base = 0;  // the file offset of buffer[0]
  std::size_t append(const char* bytes, std::size_t n) {
    const std::size_t at = base + buffer.size();
    buffer.append(bytes, n);
    if (buffer.size() >= piece) flush();
    return at;
  }
  void patch(std::size_t at, const char* bytes, std::size_t n) {
    if (at >= base) {
      std::memcpy(buffer.data() + (at - base), bytes, n);
    } else {
      write(at, bytes, n);
    }
  }
  void flush() {
    if (buffer.empty()) return;
    write(base, buffer.data(), buffer.size());
    base += buffer.size();
    buffer.clear();
  }
};

// One walk of the column in the order OcTree::write visits the file's tree (a node's value, a
// byte of child bits, then its children in index order). Counting (out == nullptr) or writing.
template <class Out>
class ColumnWalk {
 public:
  ColumnWalk(const octomap::OcTree& tree, unsigned column_depth, long kx0, long ky0, Out* out)
      : tree_(tree), column_depth_(column_depth), kx0_(kx0), ky0_(ky0), out_(out) {}

  std::size_t nodes() const { return nodes_; }

  // The root's column (the root itself when the column holds anything).
  void run() {
    const octomap::OcTreeNode* root = tree_.getRoot();
    if (root != nullptr && hasLeaves(root, 0)) above(root, 0);
  }

 private:
  // Child index bits of x and y at `depth`: in the tree's keys, and in the file's.
  unsigned treeXY(unsigned depth) const {
    const unsigned bit = kTreeDepth - 1 - depth;
    return static_cast<unsigned>(((kx0_ >> bit) & 1) | (((ky0_ >> bit) & 1) << 1));
  }
  static unsigned fileXY(unsigned depth) {
    const unsigned bit = kTreeDepth - 1 - depth;
    return static_cast<unsigned>(((kCorner >> bit) & 1) | (((kCorner >> bit) & 1) << 1));
  }

  // Whether a node on the column's path (above the column's depth) has a leaf in the column.
  bool hasLeaves(const octomap::OcTreeNode* node, unsigned depth) const {
    if (depth >= column_depth_ || !tree_.nodeHasChildren(node)) return true;
    const unsigned xy = treeXY(depth);
    for (unsigned z = 0; z < 2; ++z) {
      const unsigned pos = xy | (z << 2);
      if (tree_.nodeChildExists(node, pos) && hasLeaves(tree_.getNodeChild(node, pos), depth + 1))
        return true;
    }
    return false;
  }

  // A node's value (patched later for an inner node) and its child bits; returns the value's
  // offset.
  std::size_t put(float value, unsigned char children) {
    ++nodes_;
    if (out_ == nullptr) return 0;
    char bytes[sizeof(float) + 1];
    std::memcpy(bytes, &value, sizeof(float));
    bytes[sizeof(float)] = static_cast<char>(children);
    return out_->append(bytes, sizeof(bytes));
  }
  void patch(std::size_t at, float value) {
    if (out_ == nullptr) return;
    char bytes[sizeof(float)];
    std::memcpy(bytes, &value, sizeof(float));
    out_->patch(at, bytes, sizeof(bytes));
  }

  // The file's node of depth `depth` on the column's path (x and y at the file's corner), from
  // the tree's node there; returns its value.
  float above(const octomap::OcTreeNode* node, unsigned depth) {
    if (!tree_.nodeHasChildren(node)) return wide(node->getLogOdds(), depth);
    const unsigned xy = treeXY(depth), file_xy = fileXY(depth);
    const octomap::OcTreeNode* child[2] = {nullptr, nullptr};
    unsigned char bits = 0;
    for (unsigned z = 0; z < 2; ++z) {
      const unsigned pos = xy | (z << 2);
      if (!tree_.nodeChildExists(node, pos)) continue;
      const octomap::OcTreeNode* c = tree_.getNodeChild(node, pos);
      if (!hasLeaves(c, depth + 1)) continue;
      child[z] = c;
      bits = static_cast<unsigned char>(bits | (1u << (file_xy | (z << 2))));
    }
    const std::size_t at = put(0.f, bits);
    float max = -std::numeric_limits<float>::max();  // OcTreeNode::getMaxChildLogOdds
    for (const octomap::OcTreeNode* c : child) {
      if (c == nullptr) continue;
      const float v = depth + 1 >= column_depth_ ? inside(c) : above(c, depth + 1);
      if (v > max) max = v;
    }
    patch(at, max);
    return max;
  }

  // A leaf of the tree wider than the column, at `depth` above the column's: cut into
  // column-wide nodes of its value (both z halves at every depth down to the column's).
  float wide(float value, unsigned depth) {
    if (depth >= column_depth_) {
      put(value, 0);
      return value;
    }
    const unsigned file_xy = fileXY(depth);
    put(value, static_cast<unsigned char>((1u << file_xy) | (1u << (file_xy | 4u))));
    wide(value, depth + 1);
    wide(value, depth + 1);
    return value;
  }

  // A node in the column: as it is in the tree, its inner values recomputed.
  float inside(const octomap::OcTreeNode* node) {
    if (!tree_.nodeHasChildren(node)) {
      const float v = node->getLogOdds();
      put(v, 0);
      return v;
    }
    unsigned char bits = 0;
    for (unsigned i = 0; i < 8; ++i)
      if (tree_.nodeChildExists(node, i)) bits = static_cast<unsigned char>(bits | (1u << i));
    const std::size_t at = put(0.f, bits);
    float max = -std::numeric_limits<float>::max();
    for (unsigned i = 0; i < 8; ++i) {
      if ((bits & (1u << i)) == 0) continue;
      const float v = inside(tree_.getNodeChild(node, i));
      if (v > max) max = v;
    }
    patch(at, max);
    return max;
  }

  const octomap::OcTree& tree_;
  const unsigned column_depth_;
  const long kx0_, ky0_;
  Out* out_;
  std::size_t nodes_ = 0;
};

// AbstractOcTree::write's header for a file of `nodes` nodes.
std::string fileHeader(const octomap::OcTree& tree, std::size_t nodes) {
  std::ostringstream header;
  header << "# Octomap OcTree file"
         << "\n# (feel free to add / change comments, but leave the first line as it is!)\n#\n"
         << "id " << tree.getTreeType() << "\n"
         << "size " << nodes << "\n"
         << "res " << tree.getResolution() << "\n"
         << "data\n";
  return header.str();
}

}  // namespace

std::size_t writeRegionOt(const octomap::OcTree& tree, unsigned column_depth, long kx0, long ky0,
                          std::string& out) {
  out.clear();
  ColumnWalk<StringOut> count(tree, column_depth, kx0, ky0, nullptr);
  count.run();
  if (count.nodes() == 0) return 0;
  // AbstractOcTree::write's header, then OcTreeBaseImpl::writeData's nodes (5 bytes each).
  const std::string head = fileHeader(tree, count.nodes());
  const std::size_t bytes = head.size() + count.nodes() * (sizeof(float) + 1);
  if (out.capacity() < bytes) {
    std::string fresh;  // exactly the file: reserve() on a grown string would double it
    fresh.reserve(bytes);
    out.swap(fresh);
  }
  out.append(head);
  StringOut sink{out};
  ColumnWalk<StringOut> write(tree, column_depth, kx0, ky0, &sink);
  write.run();
  return write.nodes();
}

std::size_t streamRegionOt(
    const octomap::OcTree& tree, unsigned column_depth, long kx0, long ky0, std::size_t piece_bytes,
    const std::function<void(std::size_t)>& begin,
    const std::function<void(std::size_t, const char*, std::size_t)>& write) {
  ColumnWalk<PieceOut> count(tree, column_depth, kx0, ky0, nullptr);
  count.run();
  if (count.nodes() == 0) return 0;
  const std::string head = fileHeader(tree, count.nodes());
  begin(head.size() + count.nodes() * (sizeof(float) + 1));
  PieceOut sink{std::max<std::size_t>(piece_bytes, 1), write};
  sink.buffer.reserve(sink.piece + sizeof(float) + 1);
  sink.append(head.data(), head.size());
  ColumnWalk<PieceOut> walk(tree, column_depth, kx0, ky0, &sink);
  walk.run();
  sink.flush();
  return walk.nodes();
}

}  // namespace terragrid
