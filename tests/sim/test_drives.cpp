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
  std::vector<terragrid::TerrainBandStats> bands;
  double driven_m = 0.0;
  double grid_travel_m = 0.0;  // how far the grid's position moved
};

// Drives `scans` scans of `scene_name` with `sensor_name`, segmenting with the sensor's
// terragrid configuration preset (config/<sensor>.json), scoring every scan.
DriveResult drive(const std::string& scene_name, const std::string& sensor_name, int scans) {
  const std::string root = TERRAGRID_SOURCE_DIR;
  const Scene scene = loadScene(root + "/config/scenes/" + scene_name + ".json");
  const SensorModel sensor = SensorModel::preset(sensor_name);
  const terragrid::Config config = terragrid::loadConfig(root + "/config/" + sensor_name + ".json");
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
    accuracy.addSnapshot(segmenter.snapshot(), tr[i].sensor_pose.translation().head<2>(), truth);
    if (i == 0) first_grid = segmenter.grid().position();
  }
  result.counts = metrics.pooled();
  result.terrain = accuracy.overall();
  result.bands = accuracy.bands();
  result.driven_m = tr.length();
  result.grid_travel_m = (segmenter.grid().position() - first_grid).norm();
  std::printf(
      "[ measured ] %s/%s %d scans, %.0f m: F1 %.4f IoU %.4f precision %.4f recall %.4f | terrain "
      "RMSE %.3f "
      "MAE %.3f p95 %.3f bias %+.3f coverage(40 m) %.3f\n",
      scene_name.c_str(), sensor_name.c_str(), scans, result.driven_m, result.counts.f1(),
      result.counts.iouGround(), result.counts.precision(), result.counts.recall(),
      result.terrain.rmse_m, result.terrain.mae_m, result.terrain.p95_m, result.terrain.bias_m,
      result.terrain.coverage);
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
