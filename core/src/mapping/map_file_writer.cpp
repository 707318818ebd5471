#include "map_file_writer.hpp"

#include <algorithm>
#include <cstring>
#include <limits>
#include <sstream>
#include <stdexcept>

#include "terragrid/temporary_file.hpp"

namespace terragrid {
namespace {

constexpr unsigned kTreeDepth = 16;
// Slice bytes kept in memory before they go to a temporary file: a small box's (a far
// /terrain/height's occupancy: a few KB) never touches the disk; the whole map's does at once.
constexpr std::size_t kMemoryBytes = std::size_t{1} << 20;
// The .bt's 2-bit child codes (OccupancyOcTreeBase::writeBinaryNode: bit 2i set for a free child,
// bit 2i + 1 for an occupied one, both for one with children, none for an unknown one).
constexpr std::uint8_t kUnknown = 0b00, kOccupied = 0b10, kFree = 0b01, kInner = 0b11;

std::uint64_t spread(std::uint64_t v) {
  std::uint64_t out = 0;
  for (unsigned b = 0; b < 16; ++b) out |= ((v >> b) & 1u) << (3 * b);
  return out;
}

std::string header(const octomap::OcTree& params, bool full, std::uint64_t nodes) {
  std::ostringstream s;
  // AbstractOcTree::write's and AbstractOccupancyOcTree::writeBinaryConst's headers.
  s << (full ? "# Octomap OcTree file" : "# Octomap OcTree binary file")
    << "\n# (feel free to add / change comments, but leave the first line as it is!)\n#\n";
  s << "id " << params.getTreeType() << "\n";
  s << "size " << nodes << "\n";
  s << "res " << params.getResolution() << "\n";
  s << "data\n";
  return std::move(s).str();
}

}  // namespace

// ---- SpillBuffer ---------------------------------------------------------------------------

SpillBuffer::~SpillBuffer() {
  if (file_ != nullptr) std::fclose(file_);
}

std::uint64_t SpillBuffer::append(const char* data, std::size_t n) {
  const std::uint64_t at = size_;
  if (file_ == nullptr && memory_.size() + n > limit_) {
    file_ = openTemporaryFile("the octree");
    if (!memory_.empty() && std::fwrite(memory_.data(), 1, memory_.size(), file_) != memory_.size())
      throw std::runtime_error("cannot write the octree's temporary file");
    std::string().swap(memory_);
  }
  if (file_ != nullptr) {
    if (n > 0 && std::fwrite(data, 1, n, file_) != n)
      throw std::runtime_error("cannot write the octree's temporary file");
  } else {
    memory_.append(data, n);
  }
  size_ += n;
  return at;
}

void SpillBuffer::emit(std::uint64_t offset, std::uint64_t n, const FileSink& out) {
  if (n == 0) return;
  if (file_ == nullptr) {
    out(memory_.data() + offset, static_cast<std::size_t>(n));
    return;
  }
  constexpr std::size_t kPiece = std::size_t{1} << 20;
  if (std::fflush(file_) != 0 || std::fseek(file_, static_cast<long>(offset), SEEK_SET) != 0)
    throw std::runtime_error("cannot read the octree's temporary file");
  piece_.resize(kPiece);
  while (n > 0) {
    const std::size_t want = static_cast<std::size_t>(std::min<std::uint64_t>(n, kPiece));
    if (std::fread(piece_.data(), 1, want, file_) != want)
      throw std::runtime_error("cannot read the octree's temporary file");
    out(piece_.data(), want);
    n -= want;
  }
  std::fseek(file_, 0, SEEK_END);  // appends go on at the end
}

void SpillBuffer::clear() {
  if (file_ != nullptr) std::fclose(file_);
  file_ = nullptr;
  std::string().swap(memory_);
  size_ = 0;
}

// ---- MapFileWriter -------------------------------------------------------------------------

MapFileWriter::MapFileWriter(const octomap::OcTree& params, bool full, unsigned region_depth)
    : params_(params),
      full_(full),
      depth_(region_depth),
      occupied_(params.getOccupancyThresLog()),
      ml_max_(params.getClampingThresMaxLog()),
      ml_min_(params.getClampingThresMinLog()),
      spill_(kMemoryBytes) {
  if (region_depth < 1 || region_depth >= kTreeDepth)
    throw std::invalid_argument("region depth outside 1..15");
}

// OcTreeBaseImpl::writeNodesRecurs: the value, a byte of child bits, the children in order.
void MapFileWriter::putOt(const octomap::OcTreeNode* node, std::uint64_t& nodes) {
  char record[sizeof(float) + 1];
  const float value = node->getLogOdds();
  std::memcpy(record, &value, sizeof(float));
  unsigned char bits = 0;
  for (unsigned i = 0; i < 8; ++i)
    if (tree_->nodeChildExists(node, i)) bits = static_cast<unsigned char>(bits | (1u << i));
  record[sizeof(float)] = static_cast<char>(bits);
  bytes_.append(record, sizeof(record));
  ++nodes;
  for (unsigned i = 0; i < 8; ++i)
    if (bits & (1u << i)) putOt(tree_->getNodeChild(node, i), nodes);
}

// The node in the maximum-likelihood tree (toMaxLikelihood): its record (two bytes of child
// codes, then its inner children's records) appended unmerged when it has children. Returned: its
// code and value as prune() with no stop would leave them (a node whose eight children are leaves
// of one value becomes a leaf of it, deepest first), those merges counted per depth; where
// prune() actually stops is known only when every region is in (finish() merges then).
MapFileWriter::Coded MapFileWriter::putBt(const octomap::OcTreeNode* node, unsigned depth) {
  if (!tree_->nodeHasChildren(node)) {
    const float ml = node->getLogOdds() >= occupied_ ? ml_max_ : ml_min_;
    return {ml >= occupied_ ? kOccupied : kFree, ml, 1};
  }
  const std::size_t start = bytes_.size();
  bytes_.append(2, '\0');
  Coded child[8];
  unsigned low = 0, high = 0;
  bool uniform = true;
  for (unsigned i = 0; i < 8; ++i) {
    if (!tree_->nodeChildExists(node, i)) {
      child[i] = {kUnknown, 0.f, 0};
      uniform = false;
      continue;
    }
    const octomap::OcTreeNode* c = tree_->getNodeChild(node, i);
    child[i] = putBt(c, depth + 1);
    // Unmerged: a child with children is inner here whatever prune() makes of it.
    const unsigned code = tree_->nodeHasChildren(c) ? kInner : child[i].state;
    (i < 4 ? low : high) |= code << (2 * (i & 3u));
    if (child[i].state == kInner || !(child[i].ml == child[0].ml)) uniform = false;
  }
  bytes_[start] = static_cast<char>(low);
  bytes_[start + 1] = static_cast<char>(high);
  if (uniform) {
    ++merged_[depth];
    return {child[0].state, child[0].ml, 1};
  }
  return {kInner, 0.f, 0};
}

namespace {
// A slice's unmerged .bt records (putBt) merged as prune() does when it stops at depth `limit`
// (nodes at depth <= limit are not merged): the records kept appended to `out`; returns the
// node's code and its node count.
std::pair<std::uint8_t, std::uint64_t> merge(const char*& p, unsigned depth, unsigned limit,
                                             std::string& out) {
  const auto low = static_cast<unsigned char>(p[0]), high = static_cast<unsigned char>(p[1]);
  p += 2;
  const std::size_t start = out.size();
  out.append(2, '\0');
  std::uint8_t code[8];
  std::uint64_t nodes = 1;
  for (unsigned i = 0; i < 8; ++i) {
    code[i] = static_cast<std::uint8_t>(((i < 4 ? low : high) >> (2 * (i & 3u))) & 3u);
    if (code[i] == kInner) {
      const auto [c, n] = merge(p, depth + 1, limit, out);
      code[i] = c;
      nodes += n;
    } else if (code[i] != kUnknown) {
      ++nodes;
    }
  }
  bool uniform = code[0] != kUnknown && code[0] != kInner;
  for (unsigned i = 1; i < 8 && uniform; ++i) uniform = code[i] == code[0];
  if (uniform && depth > limit) {
    out.resize(start);
    return {code[0], 1};
  }
  unsigned l = 0, h = 0;
  for (unsigned i = 0; i < 4; ++i) l |= static_cast<unsigned>(code[i]) << (2 * i);
  for (unsigned i = 0; i < 4; ++i) h |= static_cast<unsigned>(code[i + 4]) << (2 * i);
  out[start] = static_cast<char>(l);
  out[start + 1] = static_cast<char>(h);
  return {kInner, nodes};
}
}  // namespace

// Down the region's tree to its column's nodes at the region depth, each written as a slice.
void MapFileWriter::collect(const octomap::OcTree& tree, const octomap::OcTreeNode* node,
                            unsigned depth, std::uint32_t z, std::int64_t rx, std::int64_t ry) {
  if (depth == depth_) {
    Slice s;
    s.rx = rx, s.ry = ry, s.z = z;
    bytes_.clear();
    if (full_) {
      s.value = node->getLogOdds();
      putOt(node, s.nodes);
      s.state = kInner;
    } else {
      const Coded c = putBt(node, depth);
      s.state = tree_->nodeHasChildren(node) ? kInner : c.state;  // unmerged: finish() merges
      s.value = c.ml;
    }
    s.bytes = bytes_.size();
    s.offset = spill_.append(bytes_.data(), bytes_.size());
    slices_.push_back(s);
    return;
  }
  if (!tree.nodeHasChildren(node))
    throw std::logic_error("a region's leaf wider than the region");  // the caller cuts them
  // The column's x and y key bits (its corner at 32768): 1 at depth 0, 0 below.
  const unsigned xy = depth == 0 ? 3u : 0u;
  for (unsigned i = 0; i < 8; ++i)
    if (tree.nodeChildExists(node, i)) {
      if ((i & 3u) != xy) throw std::logic_error("a region's node outside its column");
      collect(tree, tree.getNodeChild(node, i), depth + 1, (z << 1) | ((i >> 2) & 1u), rx, ry);
    }
}

void MapFileWriter::addRegion(std::int64_t rx, std::int64_t ry, const octomap::OcTree& tree) {
  const octomap::OcTreeNode* root = tree.getRoot();
  if (root == nullptr || !tree.nodeHasChildren(root)) return;
  tree_ = &tree;
  collect(tree, root, 0, 0, rx, ry);
  tree_ = nullptr;
  if (bytes_.capacity() > (std::size_t{1} << 20)) std::string().swap(bytes_);
}

namespace {

// A node above the regions: its children are other such nodes (index >= 0), slices (index
// -2 - slice) or none (-1).
struct Upper {
  int child[8];
  float value = 0.f;
  std::uint8_t state = 0;  // .bt: its code as a child after merging
  std::uint64_t nodes = 0;
};

}  // namespace

void MapFileWriter::finish(std::int64_t shift_rx, std::int64_t shift_ry, const FileSink& out) {
  // The slices in the file's keys, in file order (Morton order of their x, y, z index).
  const std::int64_t half = std::int64_t{1} << (depth_ - 1), width = std::int64_t{1} << depth_;
  std::vector<Slice> kept;
  kept.reserve(slices_.size());
  for (const Slice& s : slices_) {
    const std::int64_t x = s.rx - shift_rx + half, y = s.ry - shift_ry + half;
    if (x < 0 || y < 0 || x >= width || y >= width) continue;
    Slice k = s;
    k.code = spread(static_cast<std::uint64_t>(x)) | (spread(static_cast<std::uint64_t>(y)) << 1) |
             (spread(s.z) << 2);
    kept.push_back(k);
  }
  std::sort(kept.begin(), kept.end(),
            [](const Slice& a, const Slice& b) { return a.code < b.code; });
  if (kept.empty()) {
    const std::string head = header(params_, full_, 0);
    out(head.data(), head.size());
    return;
  }
  std::vector<Upper> upper;
  // Builds the node at `depth` over kept[begin, end) (one slice when depth == depth_).
  std::function<int(std::size_t, std::size_t, unsigned)> build =
      [&](std::size_t begin, std::size_t end, unsigned depth) -> int {
    if (depth == depth_) return -2 - static_cast<int>(begin);
    const int at = static_cast<int>(upper.size());
    upper.emplace_back();
    std::fill(std::begin(upper[at].child), std::end(upper[at].child), -1);
    const unsigned shift = 3 * (depth_ - 1 - depth);
    std::size_t i = begin;
    while (i < end) {
      const unsigned idx = static_cast<unsigned>((kept[i].code >> shift) & 7u);
      std::size_t j = i;
      while (j < end && ((kept[j].code >> shift) & 7u) == idx) ++j;
      const int c = build(i, j, depth + 1);
      upper[at].child[idx] = c;
      i = j;
    }
    return at;
  };
  build(0, kept.size(), 0);

  std::uint64_t nodes = 0;
  SpillBuffer merged_bytes(kMemoryBytes);  // .bt: the slices merged
  SpillBuffer* source = &spill_;
  if (full_) {
    // Values bottom up (children come after their parent in `upper`), as updateInnerOccupancy.
    for (std::size_t n = upper.size(); n-- > 0;) {
      float max = -std::numeric_limits<float>::max();
      for (int c : upper[n].child) {
        if (c == -1) continue;
        const float v = c >= 0 ? upper[c].value : kept[-2 - c].value;
        if (v > max) max = v;
      }
      upper[n].value = max;
    }
    nodes = upper.size();
    for (const Slice& s : kept) nodes += s.nodes;
  } else {
    // Merging above the regions, deepest first; it goes on at depth d only while every depth
    // below merged something.
    // Depth of each upper node (a parent before its children in `upper`).
    std::vector<unsigned> depth_of(upper.size(), 0);
    for (std::size_t n = 0; n < upper.size(); ++n)
      for (int c : upper[n].child)
        if (c >= 0) depth_of[c] = depth_of[n] + 1;
    auto run = [&](unsigned limit, std::uint64_t* merged) {
      for (std::size_t n = upper.size(); n-- > 0;) {
        Upper& u = upper[n];
        bool uniform = true;
        std::uint8_t state0 = kUnknown;
        float ml0 = 0.f;
        std::uint64_t count = 1;
        for (unsigned i = 0; i < 8; ++i) {
          const int c = u.child[i];
          if (c == -1) {
            uniform = false;
            continue;
          }
          const std::uint8_t st = c >= 0 ? upper[c].state : kept[-2 - c].state;
          const float ml = c >= 0 ? upper[c].value : kept[-2 - c].value;
          count += c >= 0 ? upper[c].nodes : kept[-2 - c].nodes;
          if (i == 0) state0 = st, ml0 = ml;
          if (st == kInner || !(ml == ml0)) uniform = false;
        }
        if (uniform && depth_of[n] > limit) {
          if (merged != nullptr) ++merged[depth_of[n]];
          u.state = state0, u.value = ml0, u.nodes = 1;
        } else {
          u.state = kInner, u.value = 0.f, u.nodes = count;
        }
      }
    };
    // prune() stops at the first depth from 15 up where nothing merged anywhere: in the
    // slices, or (when they merged at every depth) above them.
    unsigned limit = 0;
    for (unsigned d = kTreeDepth - 1; d >= depth_ && limit == 0; --d)
      if (merged_[d] == 0) limit = d;
    // The slices merged up to there, into a buffer of their own.
    std::string unmerged, out_bytes;
    for (Slice& s : kept) {
      if (s.state != kInner) {
        s.nodes = 1, s.bytes = 0;
        continue;
      }
      unmerged.clear();
      spill_.emit(s.offset, s.bytes, [&](const char* b, std::size_t n) { unmerged.append(b, n); });
      out_bytes.clear();
      const char* p = unmerged.data();
      const auto [code, n] = merge(p, depth_, limit, out_bytes);
      s.state = code, s.nodes = n;
      if (code != kInner) s.value = code == kOccupied ? ml_max_ : ml_min_;
      s.bytes = out_bytes.size();
      s.offset = merged_bytes.append(out_bytes.data(), out_bytes.size());
    }
    spill_.clear();
    source = &merged_bytes;
    if (limit == 0) {
      // The slices merged at every depth from theirs: where does merging stop above them?
      std::uint64_t merged[17] = {};
      run(0, merged);
      for (unsigned d = depth_; d-- > 1;)
        if (merged[d] == 0) {
          limit = d;
          break;
        }
    }
    run(limit, nullptr);
    nodes = upper[0].nodes;
  }
  const std::string head = header(params_, full_, nodes);
  out(head.data(), head.size());
  std::function<void(int)> write = [&](int n) {
    const Upper& u = upper[n];
    if (full_) {
      char record[sizeof(float) + 1];
      std::memcpy(record, &u.value, sizeof(float));
      unsigned char bits = 0;
      for (unsigned i = 0; i < 8; ++i)
        if (u.child[i] != -1) bits = static_cast<unsigned char>(bits | (1u << i));
      record[sizeof(float)] = static_cast<char>(bits);
      out(record, sizeof(record));
    } else {
      unsigned low = 0, high = 0;
      for (unsigned i = 0; i < 8; ++i) {
        const int c = u.child[i];
        const unsigned st = c == -1 ? kUnknown : c >= 0 ? upper[c].state : kept[-2 - c].state;
        (i < 4 ? low : high) |= st << (2 * (i & 3u));
      }
      const char record[2] = {static_cast<char>(low), static_cast<char>(high)};
      out(record, sizeof(record));
    }
    for (int c : u.child) {
      if (c >= 0 && (full_ || upper[c].state == kInner)) write(c);
      if (c <= -2 && (full_ || kept[-2 - c].state == kInner))
        source->emit(kept[-2 - c].offset, kept[-2 - c].bytes, out);
    }
  };
  write(0);
}

}  // namespace terragrid
