// The segmenter on the shared KITTI scans: accuracy floors, agreement with the published
// GroundGrid's own output point by point, and identical labels for every thread count.
#include <gtest/gtest.h>

#include <fstream>
#include <map>

#include "kitti_fixture.hpp"
#include "terragrid/frame_list.hpp"
#include "terragrid/ground_segmenter.hpp"
#include "terragrid/kitti_sequence.hpp"
#include "terragrid/label.hpp"
#include "terragrid/segmentation_metrics.hpp"

using namespace terragrid;

namespace {

struct RunResult {
  std::map<int, std::vector<std::uint8_t>> labels;  // last labels of each scored scan
  std::map<int, std::vector<std::uint8_t>> every;   // last labels of every scan
  ConfusionCounts pooled;
};

// Processes `frames` with one segmenter (or a fresh one per scan) and scores `scored`.
// The floors and the agreement of the reference are pinned to its mode, "groundgrid".
RunResult run(const std::string& frames, const std::vector<int>& scored, int threads = 2,
              bool fresh_each_scan = false, const std::string& mode = "groundgrid") {
  KittiSequence seq(test::sharedSequence());
  Config config;
  config.segmentation.thread_count = threads;
  config.segmentation.mode = mode;
  auto seg = std::make_unique<GroundSegmenter>(config);
  SegmentationMetrics metrics;
  RunResult out;
  std::vector<std::uint8_t> labels;
  for (int f : parseFrameList(frames)) {
    if (fresh_each_scan) seg = std::make_unique<GroundSegmenter>(config);
    const PointCloud cloud = seq.readScan(f);
    seg->process(cloud, seq.pose(f), labels);
    out.every[f] = labels;
    if (std::find(scored.begin(), scored.end(), f) != scored.end()) {
      metrics.addScan(labels, seq.readLabels(f, cloud.size()));
      out.labels[f] = labels;
    }
  }
  out.pooled = metrics.pooled();
  return out;
}

std::vector<std::uint8_t> readReference(const std::string& run, int scan) {
  char name[32];
  std::snprintf(name, sizeof name, "/%06d.pred", scan);
  std::ifstream in(test::referenceDir(run) + name, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// The reference's own pooled counts on the scored scans, from its predictions.
ConfusionCounts referenceScores(const std::string& run_name) {
  KittiSequence seq(test::sharedSequence());
  SegmentationMetrics metrics;
  for (int scan : {0, 1, 2}) {
    std::vector<std::uint8_t> ref = readReference(run_name, scan);
    for (auto& v : ref) v = v == 255 ? 0 : (v == 1 ? 1 : 2);
    metrics.addScan(ref, seq.readLabels(scan, ref.size()));
  }
  return metrics.pooled();
}

// Share of the points the reference outputs on which we agree (ground vs non-ground).
double agreement(const std::vector<std::uint8_t>& ours, const std::vector<std::uint8_t>& ref) {
  EXPECT_EQ(ours.size(), ref.size());
  std::size_t out = 0, same = 0;
  for (std::size_t i = 0; i < ref.size() && i < ours.size(); ++i) {
    if (ref[i] == 255) continue;
    ++out;
    same += isGroundLabel(ours[i]) == (ref[i] == 1);
  }
  return out ? double(same) / double(out) : 0.0;
}

}  // namespace

TEST(KittiRegression, WarmRunReachesTheReferenceScores) {
  TERRAGRID_REQUIRE_KITTI();
  const RunResult b = run("9-0", {2, 1, 0});
  // Reference GroundGrid on these scans: F1 0.9922, IoU_ground 0.9845 (0.99218, 0.98448).
  const ConfusionCounts ref = referenceScores("b_seq00_rev_warm");
  EXPECT_GE(b.pooled.f1(), ref.f1());
  EXPECT_GE(b.pooled.iouGround(), ref.iouGround());
  EXPECT_GE(b.pooled.f1(), 0.99215);
  EXPECT_GE(b.pooled.iouGround(), 0.98445);
}

TEST(KittiRegression, ColdRunReachesTheReferenceScores) {
  TERRAGRID_REQUIRE_KITTI();
  const RunResult a = run("0-2", {0, 1, 2});
  const ConfusionCounts ref = referenceScores("a_seq00_fwd");
  EXPECT_GE(a.pooled.f1(), ref.f1());
  EXPECT_GE(a.pooled.f1(), 0.99095);
  EXPECT_GE(a.pooled.iouGround(), 0.98210);
}

TEST(KittiRegression, AgreesWithTheReferenceImplementationPointByPoint) {
  TERRAGRID_REQUIRE_KITTI();
  const RunResult a = run("0-2", {0, 1, 2});
  const RunResult b = run("9-0", {2, 1, 0});
  const RunResult d = run("0-2", {0, 1, 2}, 2, /*fresh_each_scan=*/true);
  for (int scan : {0, 1, 2}) {
    EXPECT_GE(agreement(a.labels.at(scan), readReference("a_seq00_fwd", scan)), 0.999) << scan;
    EXPECT_GE(agreement(b.labels.at(scan), readReference("b_seq00_rev_warm", scan)), 0.999) << scan;
    EXPECT_GE(agreement(d.labels.at(scan), readReference("d_seq00_cold", scan)), 0.999) << scan;
  }
}

// Issue 13: the default mode is never below the reference on the real scans: run b (warm)
// F1 ≥ 0.9922, run a (cold) ≥ 0.9910, run d (each scan alone on a fresh grid, pooled) ≥ 0.992.
// Measured: 0.9928, 0.9936, 0.9922 (docs/simulator.md, scripts/kitti_modes.sh).
TEST(KittiRegression, DefaultModeIsNeverBelowTheReference) {
  TERRAGRID_REQUIRE_KITTI();
  ASSERT_EQ(Config{}.segmentation.mode, "terragrid");
  const RunResult b = run("9-0", {2, 1, 0}, 2, false, "terragrid");
  const RunResult a = run("0-2", {0, 1, 2}, 2, false, "terragrid");
  const RunResult d = run("0-2", {0, 1, 2}, 2, /*fresh_each_scan=*/true, "terragrid");
  EXPECT_GE(b.pooled.f1(), 0.9922);
  EXPECT_GE(b.pooled.f1(), referenceScores("b_seq00_rev_warm").f1());
  EXPECT_GE(a.pooled.f1(), 0.9910);
  EXPECT_GE(a.pooled.f1(), referenceScores("a_seq00_fwd").f1());
  EXPECT_GE(d.pooled.f1(), 0.992);
}

TEST(KittiRegression, DefaultModeLabelsAreIdenticalForOneTwoAndEightThreads) {
  TERRAGRID_REQUIRE_KITTI();
  const RunResult one = run("9-0", {2, 1, 0}, 1, false, "terragrid");
  const RunResult two = run("9-0", {2, 1, 0}, 2, false, "terragrid");
  const RunResult eight = run("9-0", {2, 1, 0}, 8, false, "terragrid");
  // Every scan's: on more threads a worker labels points beside the spiral's outer rings, as far
  // as it gets, so a label from a cell that was not final yet shows in some scans only (a margin
  // of 30 rings too many changed none of scans 0-2's labels).
  EXPECT_EQ(one.every, two.every);
  EXPECT_EQ(one.every, eight.every);
}

TEST(KittiRegression, LabelsAreIdenticalForOneTwoAndEightThreads) {
  TERRAGRID_REQUIRE_KITTI();
  const RunResult one = run("9-0", {2, 1, 0}, 1);
  const RunResult two = run("9-0", {2, 1, 0}, 2);
  const RunResult eight = run("9-0", {2, 1, 0}, 8);
  EXPECT_EQ(one.every, two.every);  // every scan's (see the test above)
  EXPECT_EQ(one.every, eight.every);
}
