#include "ot_leaf_reader.hpp"

#include <cmath>
#include <cstring>
#include <istream>
#include <stdexcept>
#include <streambuf>

namespace terragrid {
namespace {

// The bytes as a read-only stream without a copy: std::istringstream copied the whole file (a
// stored region: ~343 KB, the third copy of it on a far /terrain/height's path) to read a
// header of ~120 bytes. Nothing is ever written through it (no put area; putback only steps
// back over the same byte, anything else fails); tellg() is the offset read so far.
class BytesBuf : public std::streambuf {
 public:
  BytesBuf(const char* begin, const char* end) {
    setg(const_cast<char*>(begin), const_cast<char*>(begin), const_cast<char*>(end));
  }

 protected:
  pos_type seekoff(off_type off, std::ios_base::seekdir dir,
                   std::ios_base::openmode which) override {
    if (off != 0 || dir != std::ios_base::cur || !(which & std::ios_base::in))
      return pos_type(off_type(-1));
    return pos_type(static_cast<off_type>(gptr() - eback()));
  }
};

constexpr unsigned kTreeDepth = 16;
constexpr octomap::key_type kTreeMaxVal = 32768;

// The children of a node's child bits: two nibbles from a table. __builtin_popcount is a call
// into libgcc (__popcountdi2) without -mpopcnt, 4-6 % of a server's CPU answering far
// /terrain/heights under perf, where the skip below runs once per node of a ~343 KB region.
inline unsigned childCount(unsigned char bits) {
  static constexpr unsigned char kNibble[16] = {0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4};
  return kNibble[bits & 15u] + kNibble[bits >> 4];
}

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

  // A subtree passed over: its nodes in file order, counted down (a node leaves the count, its
  // children join it) until none is due, instead of a call per node (the recursive form was a
  // quarter of a far /terrain/height's CPU under perf) or a count per level (a branch per node
  // on whether it has children, a coin toss in a region's file). It runs once per node of a
  // ~343 KB region for a 7 x 7-cell box. Depth is not tracked here: a node at depth 16 with
  // children (never in OctoMap's files) is passed over like any other; the leaves reported are
  // those visit() reaches, whose depth it checks.
  void skip() {
    std::size_t due = 1;
    do {
      if (end - p < 5) throw std::invalid_argument("OctoMap .ot data cut short");
      due += childCount(static_cast<unsigned char>(p[4]));
      --due;  // this node
      p += 5;
    } while (due != 0);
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
        skip();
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
  BytesBuf bytes(ot.data(), ot.data() + ot.size());
  std::istream in(&bytes);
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
