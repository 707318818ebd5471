#include "ot_leaf_reader.hpp"

#include <cmath>
#include <cstring>
#include <sstream>
#include <stdexcept>

namespace terragrid {
namespace {

constexpr unsigned kTreeDepth = 16;
constexpr octomap::key_type kTreeMaxVal = 32768;

struct Walk {
  const char* p;
  const char* end;
  const octomap::OcTreeKey& lo;
  const octomap::OcTreeKey& hi;
  const std::function<void(const octomap::OcTreeKey&, unsigned, float)>& leaf;

  // One node's value and child bits (OcTreeNode::writeData: the float; then a byte, bit i set
  // when child i exists).
  void node(float& value, unsigned char& children) {
    if (end - p < 5) throw std::invalid_argument("OctoMap .ot data cut short");
    std::memcpy(&value, p, sizeof(float));
    children = static_cast<unsigned char>(p[4]);
    p += 5;
  }

  // A subtree passed over: a loop over its nodes in file order with a count of the nodes still
  // due per level (depth first), instead of a call per node (the recursive form was a quarter of
  // a far /terrain/height's CPU under perf).
  void skip(unsigned depth) {
    unsigned pending[kTreeDepth + 1];
    unsigned d = depth;
    pending[d] = 1;
    for (;;) {
      while (pending[d] == 0) {
        if (d == depth) return;
        --d;
      }
      --pending[d];
      float value;
      unsigned char children;
      node(value, children);
      if (children == 0) continue;
      if (d >= kTreeDepth) throw std::invalid_argument("OctoMap .ot deeper than 16 levels");
      pending[++d] = static_cast<unsigned>(__builtin_popcount(children));
    }
  }

  // The node at `depth` with centre key `key` (the leaf iterator's key); the caller checked it
  // overlaps the box.
  void visit(const octomap::OcTreeKey& key, unsigned depth) {
    float value;
    unsigned char children;
    node(value, children);
    if (children == 0) {
      leaf(key, depth, value);
      return;
    }
    if (depth >= kTreeDepth) throw std::invalid_argument("OctoMap .ot deeper than 16 levels");
    // As OctoMap's iterators step to a child (computeChildKey); the child spans `off` keys on
    // either side of its key, a depth-16 child only its own.
    const auto off = static_cast<octomap::key_type>(kTreeMaxVal >> (depth + 1));
    for (unsigned i = 0; i < 8; ++i) {
      if (!(children & (1u << i))) continue;
      octomap::OcTreeKey child;
      octomap::computeChildKey(i, off, key, child);
      bool overlaps = true;
      for (int a = 0; a < 3 && overlaps; ++a) {
        const long first = off ? static_cast<long>(child[a]) - off : child[a];
        const long last = off ? static_cast<long>(child[a]) + off - 1 : child[a];
        overlaps = first <= hi[a] && last >= lo[a];
      }
      if (overlaps) {
        visit(child, depth + 1);
      } else {
        skip(depth + 1);
      }
    }
  }
};

}  // namespace

void forEachOtLeafInBox(
    const std::string& ot, double resolution, const octomap::OcTreeKey& lo,
    const octomap::OcTreeKey& hi,
    const std::function<void(const octomap::OcTreeKey&, unsigned, float)>& leaf) {
  if (ot.empty()) return;
  // The header as AbstractOcTree::read takes it: the file line, then keywords up to "data".
  std::istringstream in(ot);
  std::string line;
  std::getline(in, line);
  static const std::string kFileHeader = "# Octomap OcTree file";
  if (line.compare(0, kFileHeader.size(), kFileHeader) != 0)
    throw std::invalid_argument("not an OctoMap .ot file");
  std::string id, token;
  double res = 0.0;
  unsigned long size = 0;
  bool data = false;
  while (!data && in >> token) {
    if (token == "data") {
      data = true;
      std::getline(in, line);  // the rest of the line
    } else if (token.compare(0, 1, "#") == 0) {
      std::getline(in, line);
    } else if (token == "id") {
      in >> id;
    } else if (token == "res") {
      in >> res;
    } else if (token == "size") {
      in >> size;
    } else {
      std::getline(in, line);  // an unknown keyword: OctoMap skips its line too
    }
  }
  if (!data || !in) throw std::invalid_argument("OctoMap .ot header without data");
  if (id != "OcTree" || !(std::abs(res - resolution) <= 1e-9))
    throw std::invalid_argument("obstacle region is not an OcTree of this resolution");
  if (size == 0) return;
  // tellg() is -1 once the header's last line ran into the end of the bytes (eofbit): no node
  // follows it then, so a tree of nonzero size is cut short (not a read before the buffer).
  const std::streamoff at = in.tellg();
  if (at < 0 || static_cast<std::size_t>(at) > ot.size())
    throw std::invalid_argument("OctoMap .ot data cut short");
  const auto start = static_cast<std::size_t>(at);
  Walk walk{ot.data() + start, ot.data() + ot.size(), lo, hi, leaf};
  const octomap::OcTreeKey root(kTreeMaxVal, kTreeMaxVal, kTreeMaxVal);
  walk.visit(root, 0);
}

}  // namespace terragrid
