// No heap allocation per scan in steady state, in both segmentation modes: a counting global
// operator new (in its own test program, so it counts nothing else) around process() calls of a
// warm segmenter on a moving synthetic drive.
#include <gtest/gtest.h>

#include "allocation_counter.hpp"
#include "synthetic_scene.hpp"
#include "terragrid/ground_segmenter.hpp"

namespace {

using namespace terragrid;

class SteadyState : public ::testing::TestWithParam<const char*> {};

TEST_P(SteadyState, ProcessAllocatesNothing) {
  test::SyntheticScene scene;
  scene.boxes.push_back(test::Box{{8.f, 3.f, 0.f}, {10.f, 5.f, 1.5f}});
  scene.slope_deg = 4.f;
  std::vector<PointCloud> clouds;
  std::vector<Pose> poses;
  for (int k = 0; k < 6; ++k) {
    clouds.push_back(scene.scan(0.7f * k, 0.1f * k));
    Pose p = Pose::Identity();
    p.translation() = Eigen::Vector3d(0.7 * k, 0.1 * k, scene.sensorZ(0.7f * k));
    poses.push_back(p);
  }
  for (int threads : {1, 2}) {
    Config config;
    config.segmentation.mode = GetParam();
    config.segmentation.thread_count = threads;
    GroundSegmenter seg(config);
    std::vector<std::uint8_t> labels;
    for (int k = 0; k < 3; ++k) seg.process(clouds[k], poses[k], labels);  // warm-up
    const long before = g_allocations.load();
    for (int k = 3; k < 6; ++k) seg.process(clouds[k], poses[k], labels);
    EXPECT_EQ(g_allocations.load() - before, 0) << GetParam() << ", " << threads << " threads";
  }
}

INSTANTIATE_TEST_SUITE_P(BothModes, SteadyState, ::testing::Values("terragrid", "groundgrid"));

}  // namespace
