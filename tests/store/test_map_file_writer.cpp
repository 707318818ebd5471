// The whole map's .ot / .bt written region by region (ObstacleOctree::writeMapFile,
// map_file_writer.cpp) is byte for byte the file of one tree holding every leaf merged
// (exportMapMerged: the old exportMap), for live and stored regions mixed, regions with and
// without live leaves, boxes that cut regions, a region far from the origin, hostile boxes, and a
// .bt whose pruning stops early (a tiny map: OctoMap's prune() stops at the first depth where
// nothing merges anywhere).
#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "octree_drive.hpp"
#include "terragrid/label.hpp"
#include "terragrid/obstacle_octree.hpp"

namespace terragrid {
namespace {

using test::driveOctree;

struct Map {
  OctreeConfig c;
  const double size = 51.2;
  ObstacleOctree live{c, false};
  std::vector<std::int64_t> rx, ry;
  std::vector<std::string> data;
};

// Stored regions from a drive of their own (some where the live tree has leaves too, some
// beyond it), one of them also placed ~10 km away; the live tree from another drive.
void build(Map& m, bool far) {
  ObstacleOctree older(m.c, false);
  driveOctree(older, -60.0, 11, 10);
  for (const auto& [rx, ry] : older.liveRegions(m.size)) {
    m.rx.push_back(rx), m.ry.push_back(ry);
    m.data.push_back(older.regionSnapshot(rx, ry, m.size));
  }
  if (far) {
    m.rx.push_back(200), m.ry.push_back(-7);
    m.data.push_back(m.data.front());
  }
  driveOctree(m.live, 0.0, 5, 5);
}

std::string streamed(const Map& m, const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, bool full,
                     bool live, std::pair<std::int64_t, std::int64_t>& shift,
                     std::size_t* reads = nullptr) {
  ObstacleOctree::MapFileRegions regions;
  for (std::size_t i = 0; i < m.data.size(); ++i) regions.keys.emplace_back(m.rx[i], m.ry[i]);
  // Each read within its region's turn (a keeper's lock).
  auto in_turn = std::make_shared<bool>(false);
  regions.read = [&m, reads, in_turn](std::int64_t rx, std::int64_t ry, bool&) {
    EXPECT_TRUE(*in_turn);
    if (reads) ++*reads;
    for (std::size_t i = 0; i < m.data.size(); ++i)
      if (m.rx[i] == rx && m.ry[i] == ry) return m.data[i];
    return std::string();
  };
  regions.turn = [in_turn](const std::function<void()>& turn) {
    *in_turn = true;
    turn();
    *in_turn = false;
  };
  std::string file;
  shift = m.live.writeMapFile(regions, m.size, lo, hi, full, live, nullptr,
                              [&](const char* b, std::size_t n) { file.append(b, n); });
  return file;
}

std::string merged(const Map& m, const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, bool full,
                   bool live, std::pair<std::int64_t, std::int64_t> shift) {
  std::vector<ObstacleOctree::StoredRegion> refs;
  for (std::size_t i = 0; i < m.data.size(); ++i) refs.push_back({m.rx[i], m.ry[i], &m.data[i]});
  return m.live.exportMapMerged(refs, m.size, lo, hi, full, shift.first, shift.second, live);
}

std::size_t nodesOf(const std::string& file) {
  std::istringstream in(file);
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("size ", 0) == 0) return std::stoul(line.substr(5));
  return 0;
}

constexpr double kInf = std::numeric_limits<double>::infinity();

TEST(MapFileWriter, TheWholeMapAndBoxesAreTheMergedTreesBytes) {
  Map m;
  build(m, false);
  ASSERT_GT(m.data.size(), 3u);
  const std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> boxes = {
      {Eigen::Vector3d::Constant(-kInf), Eigen::Vector3d::Constant(kInf)},
      {{-37.3, -12.1, 0.3}, {41.7, 22.9, 2.1}},      // cuts regions and leaves
      {{-51.2, -51.2, -5.0}, {0.0, 0.0, 5.0}},       // on region edges
      {{-500.0, 200.0, 0.0}, {-400.0, 300.0, 3.0}},  // no region
  };
  for (const auto& [lo, hi] : boxes)
    for (bool full : {true, false})
      for (bool live : {true, false}) {
        std::pair<std::int64_t, std::int64_t> shift;
        const std::string a = streamed(m, lo, hi, full, live, shift);
        EXPECT_EQ(shift, std::make_pair(std::int64_t{0}, std::int64_t{0}));
        const std::string b = merged(m, lo, hi, full, live, shift);
        EXPECT_EQ(a.size(), b.size()) << lo.transpose() << " full " << full << " live " << live;
        EXPECT_TRUE(a == b) << lo.transpose() << " full " << full << " live " << live;
      }
  // The whole map holds something of every part: not an empty file equal to an empty file.
  std::pair<std::int64_t, std::int64_t> shift;
  EXPECT_GT(nodesOf(streamed(m, Eigen::Vector3d::Constant(-kInf), Eigen::Vector3d::Constant(kInf),
                             true, true, shift)),
            1000u);
}

TEST(MapFileWriter, AMapWiderThanOneTreeIsShiftedAsTheMergedOne) {
  Map m;
  build(m, true);
  for (bool full : {true, false}) {
    std::pair<std::int64_t, std::int64_t> shift;
    std::size_t reads = 0;
    const std::string a = streamed(m, Eigen::Vector3d::Constant(-kInf),
                                   Eigen::Vector3d::Constant(kInf), full, true, shift, &reads);
    EXPECT_NE(shift.first, 0);  // the span is wider than ±6553.6 m
    EXPECT_EQ(a, merged(m, Eigen::Vector3d::Constant(-kInf), Eigen::Vector3d::Constant(kInf), full,
                        true, shift));
    std::set<std::pair<std::int64_t, std::int64_t>> every;  // stored and live regions
    for (std::size_t i = 0; i < m.data.size(); ++i) every.insert({m.rx[i], m.ry[i]});
    for (const auto& k : m.live.liveRegions(m.size)) every.insert(k);
    EXPECT_EQ(reads, every.size());  // each region read once
    // The far region alone.
    const Eigen::Vector3d lo(200 * 51.2, -7 * 51.2, -100.0), hi(201 * 51.2, -6 * 51.2, 100.0);
    const std::string far = streamed(m, lo, hi, full, true, shift);
    EXPECT_EQ(far, merged(m, lo, hi, full, true, shift));
    EXPECT_GT(nodesOf(far), 100u);
  }
}

TEST(MapFileWriter, HostileBoxesGiveTheMergedTreesBytes) {
  Map m;
  build(m, false);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> boxes = {
      {Eigen::Vector3d::Constant(-1e300), Eigen::Vector3d::Constant(1e300)},  // huge
      {{40.0, 40.0, 3.0}, {-40.0, -40.0, 0.0}},                               // inverted
      {{nan, 0.0, 0.0}, {10.0, nan, 2.0}},                                    // NaN
      {{0.0, 0.0, nan}, {nan, nan, nan}},
      {{1e18, 1e18, 1e18}, {kInf, kInf, kInf}},  // beyond every region
  };
  for (const auto& [lo, hi] : boxes)
    for (bool full : {true, false}) {
      std::pair<std::int64_t, std::int64_t> shift;
      const std::string a = streamed(m, lo, hi, full, true, shift);
      EXPECT_EQ(a, merged(m, lo, hi, full, true, shift)) << lo.transpose() << " " << hi.transpose();
    }
}

// A .bt whose pruning stops below the regions' depth: a few voxels, so that some depth merges
// nothing anywhere (OctoMap stops there); the writer writes its regions again.
TEST(MapFileWriter, ATinyMapsBinaryFileStopsMergingWhereOctoMapDoes) {
  for (int points : {1, 8, 64}) {
    Map m;
    auto scan = std::make_shared<LabelledScan>();
    scan->origin = {0.0, 0.0, 1.7};
    for (int i = 0; i < points; ++i) {
      scan->points.push_back({5.f + 0.2f * static_cast<float>(i % 4),
                              0.2f * static_cast<float>(i / 4 % 4),
                              1.0f + 0.2f * static_cast<float>(i / 16)});
      scan->labels.push_back(static_cast<std::uint8_t>(Label::kObstacle));
    }
    m.live.submit(scan);
    m.live.processPending();
    for (bool full : {true, false}) {
      std::pair<std::int64_t, std::int64_t> shift;
      const Eigen::Vector3d lo = Eigen::Vector3d::Constant(-kInf),
                            hi = Eigen::Vector3d::Constant(kInf);
      const std::string a = streamed(m, lo, hi, full, true, shift);
      EXPECT_EQ(a, merged(m, lo, hi, full, true, shift)) << points << " points, full " << full;
    }
  }
  // Nothing at all: the header alone.
  Map empty;
  std::pair<std::int64_t, std::int64_t> shift;
  const std::string e = streamed(empty, Eigen::Vector3d::Constant(-kInf),
                                 Eigen::Vector3d::Constant(kInf), false, true, shift);
  EXPECT_EQ(e, merged(empty, Eigen::Vector3d::Constant(-kInf), Eigen::Vector3d::Constant(kInf),
                      false, true, shift));
  EXPECT_EQ(nodesOf(e), 0u);
}

// A region's .ot written by hand: leaves (index key in the region's own keys, depth, log-odds),
// the inner nodes' values the maximum of their children's (what OcTree::write writes).
struct HandNode {
  float value = -std::numeric_limits<float>::max();
  std::unique_ptr<HandNode> child[8];
};
void put(HandNode& root, const octomap::OcTreeKey& key, unsigned depth, float v) {
  HandNode* n = &root;
  for (unsigned d = 0; d < depth; ++d) {
    const unsigned i = octomap::computeChildIdx(key, static_cast<int>(15 - d));
    if (!n->child[i]) n->child[i] = std::make_unique<HandNode>();
    n = n->child[i].get();
  }
  n->value = v;
}
float settle(HandNode& n) {
  bool inner = false;
  float max = -std::numeric_limits<float>::max();
  for (auto& c : n.child)
    if (c) inner = true, max = std::max(max, settle(*c));
  if (inner) n.value = max;
  return n.value;
}
std::size_t emit(const HandNode& n, std::string& out) {
  char r[5];
  std::memcpy(r, &n.value, 4);
  unsigned char bits = 0;
  for (unsigned i = 0; i < 8; ++i)
    if (n.child[i]) bits = static_cast<unsigned char>(bits | (1u << i));
  r[4] = static_cast<char>(bits);
  out.append(r, 5);
  std::size_t nodes = 1;
  for (const auto& c : n.child)
    if (c) nodes += emit(*c, out);
  return nodes;
}
std::string handFile(HandNode& root) {
  settle(root);
  std::string body;
  const std::size_t nodes = emit(root, body);
  std::ostringstream s;
  s << "# Octomap OcTree file\n# (feel free to add / change comments, but leave the first line as "
       "it is!)\n#\nid OcTree\nsize "
    << nodes << "\nres 0.2\ndata\n"
    << body;
  return s.str();
}

// prune() stops at the first depth (from 15 up) where nothing merges anywhere, though a
// shallower one would: eight free 6.4 m leaves of one value under one node stay eight in the
// .bt while no depth below merges (a), and while only depth 15 merges (b: eight equal voxels
// elsewhere). Fails when the writer merges past the stop, or stops too soon.
TEST(MapFileWriter, BinaryMergingStopsAtTheFirstDepthWhereNothingMergesAnywhere) {
  for (bool fine : {false, true}) {
    Map m;
    HandNode wide;
    for (unsigned i = 0; i < 8; ++i)
      put(wide,
          octomap::OcTreeKey(static_cast<octomap::key_type>(32768 + ((i & 1) ? 32 : 0)),
                             static_cast<octomap::key_type>(32768 + ((i & 2) ? 32 : 0)),
                             static_cast<octomap::key_type>(32768 + ((i & 4) ? 32 : 0))),
          11, -2.f);
    m.rx.push_back(0), m.ry.push_back(0), m.data.push_back(handFile(wide));
    if (fine) {
      HandNode voxels;
      for (unsigned i = 0; i < 8; ++i)
        put(voxels,
            octomap::OcTreeKey(static_cast<octomap::key_type>(32768 + 10 + (i & 1)),
                               static_cast<octomap::key_type>(32768 + 10 + ((i >> 1) & 1)),
                               static_cast<octomap::key_type>(32778 + ((i >> 2) & 1))),
            16, 2.f);
      m.rx.push_back(1), m.ry.push_back(0), m.data.push_back(handFile(voxels));
    }
    const Eigen::Vector3d lo = Eigen::Vector3d::Constant(-kInf),
                          hi = Eigen::Vector3d::Constant(kInf);
    std::pair<std::int64_t, std::int64_t> shift;
    const std::string bt = streamed(m, lo, hi, false, true, shift);
    EXPECT_EQ(bt, merged(m, lo, hi, false, true, shift)) << "fine " << fine;
    // The eight wide leaves are still there: depths 0..10 and 8 leaves; (b) 8 nodes more (the
    // voxels merged into their depth-15 parent, its path from depth 8, where it leaves the
    // first region's path).
    EXPECT_EQ(nodesOf(bt), fine ? 27u : 19u) << "fine " << fine;
    EXPECT_EQ(streamed(m, lo, hi, true, true, shift), merged(m, lo, hi, true, true, shift));
  }
}

// What OctoMap reads back from the streamed .bt and .ot is the merged tree (its own reader).
TEST(MapFileWriter, OctoMapReadsTheStreamedFiles) {
  Map m;
  build(m, false);
  std::pair<std::int64_t, std::int64_t> shift;
  const Eigen::Vector3d lo = Eigen::Vector3d::Constant(-kInf), hi = Eigen::Vector3d::Constant(kInf);
  const std::string ot = streamed(m, lo, hi, true, true, shift);
  std::istringstream in(ot);
  std::unique_ptr<octomap::AbstractOcTree> read(octomap::AbstractOcTree::read(in));
  const auto* tree = dynamic_cast<const octomap::OcTree*>(read.get());
  ASSERT_NE(tree, nullptr);
  EXPECT_EQ(tree->size(), nodesOf(ot));
  std::ostringstream again;
  tree->write(again);
  EXPECT_TRUE(again.str() == ot);
  const std::string bt = streamed(m, lo, hi, false, true, shift);
  octomap::OcTree binary(0.2);
  std::istringstream bin(bt);
  ASSERT_TRUE(binary.readBinary(bin));
  EXPECT_EQ(binary.size(), nodesOf(bt));
}

}  // namespace
}  // namespace terragrid
