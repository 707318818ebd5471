// Long synthetic drives through the segmenter: the map slides over hundreds of metres while
// the simulated truth scores every label and every confident terrain cell. The floors below
// were measured (docs/benchmarks.md, Simulator) and sit a little under the measured values: a
// change that makes the segmenter or the simulator worse fails here.
#include <gtest/gtest.h>

#include <cstdio>
#include <random>
#include <tuple>

#include "terragrid/config.hpp"
#include "terragrid/ground_segmenter.hpp"
#include "terragrid/segmentation_metrics.hpp"
#include "terragrid/sim/ray_caster.hpp"
#include "terragrid/sim/scene.hpp"
#include "terragrid/sim/sequence_writer.hpp"
#include "terragrid/sim/trajectory.hpp"
#include "terragrid/terrain_accuracy.hpp"

namespace {

using namespace terragrid::sim;

struct DriveResult {
  terragrid::ConfusionCounts counts;
  terragrid::TerrainErrorStats terrain;
  terragrid::TerrainErrorStats within;  // the observed cells within 40 m (off_share)
  std::vector<terragrid::TerrainBandStats> bands;
  double driven_m = 0.0;
  double grid_travel_m = 0.0;             // how far the grid's position moved
  terragrid::ConfusionCounts first_scan;  // the cold start alone
};

// Drives `scans` scans of `scene_name` with `sensor_name`, segmenting with the sensor's
// terragrid configuration preset (config/<sensor>.json) in segmentation mode `mode`, scoring
// every scan. The floors of the scenes that came before the terragrid mode are the reference's
// ("groundgrid"), so they keep guarding it.
DriveResult drive(const std::string& scene_name, const std::string& sensor_name, int scans,
                  const std::string& mode = "groundgrid",
                  const std::vector<std::string>& overrides = {}) {
  const std::string root = TERRAGRID_SOURCE_DIR;
  const Scene scene = loadScene(root + "/config/scenes/" + scene_name + ".json");
  const SensorModel sensor = SensorModel::preset(sensor_name);
  std::vector<std::string> settings = {"segmentation.mode=" + mode};
  settings.insert(settings.end(), overrides.begin(), overrides.end());
  const terragrid::Config config =
      terragrid::loadConfig(root + "/config/" + sensor_name + ".json", settings);
  EXPECT_DOUBLE_EQ(config.sensor.height_m, sensor.mount_height_m)
      << "the preset must match the simulated mount";
  const Trajectory tr = Trajectory::drive(scene, sensor.mount_height_m, scans);

  Eigen::Vector2d lo = tr[0].ground.head<2>(), hi = lo;
  for (const auto& p : tr.points()) {
    lo = lo.cwiseMin(p.ground.head<2>());
    hi = hi.cwiseMax(p.ground.head<2>());
  }
  const terragrid::TerrainRaster truth = rasterizeTerrain(
      scene, lo - Eigen::Vector2d::Constant(64.0), hi + Eigen::Vector2d::Constant(64.0), 0.25);

  RayCaster caster(scene);
  terragrid::GroundSegmenter segmenter(config);
  terragrid::SegmentationMetrics metrics;
  terragrid::TerrainAccuracy accuracy;
  std::mt19937_64 rng(scene.seed + 99);
  SimulatedScan scan;
  std::vector<std::uint8_t> labels;
  Eigen::Vector2d first_grid = Eigen::Vector2d::Zero();
  DriveResult result;
  for (std::size_t i = 0; i < tr.size(); ++i) {
    caster.scan(sensor, tr[i].sensor_pose, rng, scan);
    // The KITTI layout carries no rings; neither does this input.
    terragrid::PointCloud cloud;
    cloud.points = scan.cloud.points;
    segmenter.process(cloud, tr[i].sensor_pose, labels);
    metrics.addScan(labels, scan.labels);
    if (i == 0) {
      terragrid::SegmentationMetrics first;
      first.addScan(labels, scan.labels);
      result.first_scan = first.pooled();
    }
    accuracy.addSnapshot(segmenter.snapshot(), tr[i].sensor_pose.translation().head<2>(), truth);
    if (i == 0) first_grid = segmenter.grid().position();
  }
  result.counts = metrics.pooled();
  result.terrain = accuracy.overall();
  result.within = accuracy.within();
  result.bands = accuracy.bands();
  result.driven_m = tr.length();
  result.grid_travel_m = (segmenter.grid().position() - first_grid).norm();
  std::printf(
      "[ measured ] %s/%s/%s %d scans, %.0f m: first scan F1 %.4f, F1 %.4f IoU %.4f precision %.4f "
      "recall %.4f | terrain "
      "RMSE %.3f "
      "MAE %.3f p95 %.3f bias %+.3f coverage(40 m) %.3f\n",
      scene_name.c_str(), sensor_name.c_str(), mode.c_str(), scans, result.driven_m,
      result.first_scan.f1(), result.counts.f1(), result.counts.iouGround(),
      result.counts.precision(), result.counts.recall(), result.terrain.rmse_m,
      result.terrain.mae_m, result.terrain.p95_m, result.terrain.bias_m, result.terrain.coverage);
  for (const auto& b : result.bands)
    std::printf("[ measured ]   %2.0f-%2.0f m: RMSE %.3f p95 %.3f coverage %.3f\n", b.from_m,
                b.to_m, b.stats.rmse_m, b.stats.p95_m, b.stats.coverage);
  return result;
}

struct Floors {
  double f1, iou, rmse, p95, coverage;
};

void expectFloors(const DriveResult& r, const Floors& f) {
  EXPECT_GE(r.counts.f1(), f.f1);
  EXPECT_GE(r.counts.iouGround(), f.iou);
  EXPECT_LE(r.terrain.rmse_m, f.rmse);
  EXPECT_LE(r.terrain.p95_m, f.p95);
  EXPECT_GE(r.terrain.coverage, f.coverage);
}

// The long one: 300 scans of the urban street with the coarser HDL-32E.
TEST(SimDrive, Urban300ScansHdl32e) {
  const DriveResult r = drive("urban", "hdl32e", 300);
  EXPECT_GT(r.driven_m, 200.0);
  EXPECT_GT(r.grid_travel_m, 150.0) << "the grid must have slid with the vehicle";
  // Measured: F1 0.9861, IoU 0.9725, RMSE 0.849 m, p95 0.915 m, coverage 0.268.
  expectFloors(r, {0.98, 0.965, 1.0, 1.1, 0.24});
}

// Shorter drives of the other scenes with the HDL-64E. Measured (60 scans):
// hills F1 0.9878 IoU 0.9758 RMSE 0.078 p95 0.093 coverage 0.779;
// slope25 F1 0.9632 IoU 0.9290 RMSE 0.139 p95 0.241 coverage 0.847;
// offroad F1 0.9641 IoU 0.9307 RMSE 0.440 p95 0.351 coverage 0.537.
TEST(SimDrive, HillsHdl64e) {
  expectFloors(drive("hills", "hdl64e", 60), {0.98, 0.965, 0.10, 0.12, 0.72});
}
TEST(SimDrive, Slope25Hdl64e) {
  expectFloors(drive("slope25", "hdl64e", 60), {0.955, 0.915, 0.17, 0.29, 0.80});
}
TEST(SimDrive, OffroadHdl64e) {
  expectFloors(drive("offroad", "hdl64e", 60), {0.955, 0.915, 0.53, 0.42, 0.49});
}

// Every sensor preset end to end on the street: simulated, segmented with its config preset,
// scored.
TEST(SimDrive, EverySensorPresetEndToEnd) {
  // Measured (25 scans): F1 / terrain RMSE hdl64e 0.9902 / 0.135, hdl32e 0.9883 / 0.564,
  // os1-64 0.9767 / 0.169, os-128 0.9846 / 0.100.
  const std::vector<std::tuple<std::string, double, double>> presets = {{"hdl64e", 0.985, 0.17},
                                                                        {"hdl32e", 0.98, 0.7},
                                                                        {"os1-64", 0.97, 0.21},
                                                                        {"os-128", 0.975, 0.13}};
  for (const auto& [sensor, f1, rmse] : presets) {
    SCOPED_TRACE(sensor);
    const DriveResult r = drive("urban", sensor, 25);
    EXPECT_GT(r.counts.tp, 10000u);
    EXPECT_GE(r.counts.f1(), f1);
    EXPECT_LE(r.terrain.rmse_m, rmse);
  }
}

}  // namespace

// The scenes that isolate GroundGrid's weaknesses (issue 13), 40 scans each with the HDL-64E:
// the default mode "terragrid" must beat the reference on each, with floors just under what it
// measured (docs/simulator.md; measured terragrid / groundgrid F1 in the comments).
struct ModeFloors {
  const char* scene;
  double f1;             // terragrid pooled F1 floor
  double first_scan_f1;  // terragrid first-scan F1 floor
  double rmse;           // terragrid terrain RMSE ceiling
};

TEST(SimDrive, TerragridModeBeatsTheReferenceOnTheWeaknessScenes) {
  const std::vector<ModeFloors> scenes = {
      // measured terragrid / groundgrid: F1 0.9919 / 0.9622, first scan 0.9976 / 0.7875,
      // terrain RMSE 0.031 / 0.068 m
      {"parked", 0.99, 0.99, 0.05},
      // F1 0.9763 / 0.9411, first scan 0.9889 / 0.9143, RMSE 0.109 / 0.205 (session 3, the reach
      // rising at the slope limit through every unseen cell: F1 0.9668, RMSE 0.162)
      {"platform", 0.97, 0.98, 0.14},
      // F1 0.9978 / 0.9465, first scan 0.9958 / 0.9676, RMSE 0.130 / 0.156
      {"wavyslope", 0.995, 0.99, 0.15},
      // F1 0.9990 / 0.9992, first scan 0.9993 / 0.9994, RMSE 0.008 / 0.141: here the gain is
      // the terrain (crowns no longer become terrain), the labels are equal
      {"treeroad", 0.998, 0.998, 0.03},
  };
  for (const ModeFloors& f : scenes) {
    SCOPED_TRACE(f.scene);
    const DriveResult ours = drive(f.scene, "hdl64e", 40, "terragrid");
    const DriveResult ref = drive(f.scene, "hdl64e", 40, "groundgrid");
    EXPECT_GE(ours.counts.f1(), f.f1);
    EXPECT_GE(ours.first_scan.f1(), f.first_scan_f1);
    EXPECT_LE(ours.terrain.rmse_m, f.rmse);
    EXPECT_GE(ours.counts.f1(), ref.counts.f1() - 0.0005) << "the default mode must not be worse";
    EXPECT_LE(ours.terrain.rmse_m, ref.terrain.rmse_m);
  }
}

// The cold start beside parked vehicles: the reference takes their roofs and bonnets for
// terrain on the first scan; the vehicle prior and the elevated-surface bound do not.
TEST(SimDrive, ParkedCarsFirstScanIsRight) {
  const DriveResult ours = drive("parked", "hdl64e", 1, "terragrid");
  const DriveResult ref = drive("parked", "hdl64e", 1, "groundgrid");
  // Measured: 0.9976 / 0.7875.
  EXPECT_GE(ours.first_scan.f1(), 0.97);
  EXPECT_GT(ours.first_scan.f1(), ref.first_scan.f1() + 0.05);
}

// Far flat 5 × 5 patches whose ground level stands more than terrain_far_level_step_m above the
// cone (a far bush top one HDL-32E line grazes) earn no confidence: fewer confident cells within
// 40 m are more than 0.3 m off than with the rule off (5 m), the labels as good.
TEST(SimDrive, AFarPatchAboveTheConeEarnsNoConfidence) {
  const DriveResult ours = drive("offroad", "hdl32e", 20, "terragrid");
  const DriveResult off =
      drive("offroad", "hdl32e", 20, "terragrid", {"segmentation.terrain_far_level_step_m=5"});
  std::printf("[ measured ] > 0.3 m off within 40 m: %.4f with the rule, %.4f without\n",
              ours.within.off_share, off.within.off_share);
  EXPECT_LT(ours.within.off_share, off.within.off_share - 0.001);
  EXPECT_GE(ours.counts.f1(), off.counts.f1() - 0.0005);
}

// A far cell's height stands at most at the lowest point any scan saw in it or in its 5 × 5
// block, rising at the slope limit (SeenLowBound): the earlier scans' points below a far bush
// top that one HDL-32E line grazes bound it. Fewer confident cells within 40 m are more than
// 0.3 m off than with the rule off (5 m), the labels as good.
TEST(SimDrive, AFarHeightStaysBelowThePointsSeenOnIt) {
  const DriveResult ours = drive("offroad", "hdl32e", 20, "terragrid");
  const DriveResult off =
      drive("offroad", "hdl32e", 20, "terragrid", {"segmentation.terrain_seen_low_margin_m=5"});
  std::printf("[ measured ] > 0.3 m off within 40 m: %.4f with the rule, %.4f without\n",
              ours.within.off_share, off.within.off_share);
  EXPECT_LT(ours.within.off_share, off.within.off_share - 0.002);
  EXPECT_GE(ours.counts.f1(), off.counts.f1() - 0.0005);
}

// The loading dock seen from just above its top (platform, OS1-64, scans 15-25): the path onto the
// top ran through the shadow behind its far edge at the long-gap rise. With the shadow rule the
// gap there takes no long-gap rise, and the top's points stay obstacles: F1 higher than with the
// rule off (terrain_shadow_over_m 0; measured 0.9884 against 0.9823), recall kept.
TEST(SimDrive, ADockTopsShadowTakesNoLongGapRise) {
  const DriveResult ours = drive("platform", "os1-64", 30, "terragrid");
  const DriveResult off =
      drive("platform", "os1-64", 30, "terragrid", {"segmentation.terrain_shadow_over_m=0"});
  std::printf("[ measured ] F1 %.4f with the rule, %.4f without; recall %.4f / %.4f\n",
              ours.counts.f1(), off.counts.f1(), ours.counts.recall(), off.counts.recall());
  EXPECT_GT(ours.counts.f1(), off.counts.f1() + 0.004);  // measured +0.0061
  EXPECT_GE(ours.counts.recall(), off.counts.recall() - 0.0005);
}
