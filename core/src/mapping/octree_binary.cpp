#include "terragrid/octree_binary.hpp"

#include <algorithm>
#include <sstream>
#include <vector>

namespace terragrid {
namespace {

// The 2-bit codes of the .bt format, child i at bits 2i (low) and 2i + 1 of its byte.
enum class State : std::uint8_t { kUnknown = 0b00, kOccupied = 0b10, kFree = 0b01, kInner = 0b11 };

// Appends `node`'s record (two bytes of child codes, then the records of its inner children)
// to `out` and returns the node's state in the pruned maximum-likelihood tree: a leaf state
// when the node is a leaf or its eight children are leaves of one state (then nothing stays
// appended), else kInner. The root always stays inner, as in OctoMap's files.
State appendNode(const octomap::OcTree& tree, const octomap::OcTreeNode* node, bool is_root,
                 std::vector<char>& out) {
  if (!tree.nodeHasChildren(node))
    return tree.isNodeOccupied(node) ? State::kOccupied : State::kFree;
  const std::size_t start = out.size();
  out.push_back(0);
  out.push_back(0);
  State codes[8];
  for (unsigned i = 0; i < 8; ++i) {
    codes[i] = tree.nodeChildExists(node, i)
                   ? appendNode(tree, tree.getNodeChild(node, i), false, out)
                   : State::kUnknown;
  }
  const bool uniform = codes[0] != State::kUnknown && codes[0] != State::kInner &&
                       std::all_of(codes + 1, codes + 8, [&](State s) { return s == codes[0]; });
  if (uniform && !is_root) {
    out.resize(start);
    return codes[0];
  }
  // The bitsets of OctoMap: free = bit 2i set, occupied = bit 2i + 1 set, inner = both.
  unsigned low = 0, high = 0;
  for (unsigned i = 0; i < 4; ++i) low |= static_cast<unsigned>(codes[i]) << (2 * i);
  for (unsigned i = 0; i < 4; ++i) high |= static_cast<unsigned>(codes[i + 4]) << (2 * i);
  out[start] = static_cast<char>(low);
  out[start + 1] = static_cast<char>(high);
  return State::kInner;
}

}  // namespace

std::string prunedBinaryTree(const octomap::OcTree& tree) {
  std::vector<char> data;
  std::size_t nodes = 0;
  if (const octomap::OcTreeNode* root = tree.getRoot()) {
    appendNode(tree, root, true, data);
    // Every record is two bytes of codes; each non-zero code is one more node below the root.
    nodes = 1;
    for (char byte : data)
      for (unsigned i = 0; i < 4; ++i)
        nodes += ((static_cast<unsigned char>(byte) >> (2 * i)) & 3u) != 0;
  }
  std::ostringstream s;
  // The header of AbstractOccupancyOcTree::writeBinaryConst, formatted by a default ostream.
  s << "# Octomap OcTree binary file"
    << "\n# (feel free to add / change comments, but leave the first line as it is!)\n#\n";
  s << "id " << tree.getTreeType() << "\n";
  s << "size " << nodes << "\n";
  s << "res " << tree.getResolution() << "\n";
  s << "data\n";
  s.write(data.data(), static_cast<std::streamsize>(data.size()));
  return std::move(s).str();
}

}  // namespace terragrid
