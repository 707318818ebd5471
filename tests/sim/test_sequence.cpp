// The written sequence reads back with terragrid::KittiSequence (poses through calib.txt's
// non-identity Tr), and the terrain truth and its comparison with a grid are exact.
#include <gtest/gtest.h>

#include <unistd.h>
#include <filesystem>
#include <fstream>
#include <random>

#include "terragrid/kitti_sequence.hpp"
#include "terragrid/sim/ray_caster.hpp"
#include "terragrid/sim/scene.hpp"
#include "terragrid/sim/sequence_writer.hpp"
#include "terragrid/sim/trajectory.hpp"
#include "terragrid/sliding_grid.hpp"
#include "terragrid/terrain_accuracy.hpp"

namespace {

using namespace terragrid::sim;
namespace fs = std::filesystem;

fs::path freshDir(const std::string& name) {
  const fs::path p =
      fs::temp_directory_path() / ("terragrid_sim_test_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  return p;
}

TEST(SimSequence, WrittenSequenceReadsBackWithItsPoses) {
  const Scene scene = loadScene(std::string(TERRAGRID_SOURCE_DIR) + "/config/scenes/urban.json");
  const SensorModel sensor = SensorModel::preset("hdl32e");
  const Trajectory tr = Trajectory::drive(scene, sensor.mount_height_m, 4);
  const fs::path dir = freshDir("roundtrip");
  std::vector<SimulatedScan> scans(tr.size());
  {
    SequenceWriter writer(dir.string());
    RayCaster caster(scene);
    std::mt19937_64 rng(5);
    for (std::size_t i = 0; i < tr.size(); ++i) {
      caster.scan(sensor, tr[i].sensor_pose, rng, scans[i]);
      writer.writeScan(scans[i], tr[i].sensor_pose, tr[i].time);
    }
    writer.finish();
  }
  // Tr in calib.txt is KITTI seq 00's, not the identity: poses.txt differs from the LiDAR poses.
  const terragrid::Pose tr_calib = terragrid::readKittiCalibration((dir / "calib.txt").string());
  EXPECT_GT((tr_calib.matrix() - Eigen::Matrix4d::Identity()).norm(), 1.0);
  const std::vector<terragrid::Pose> camera =
      terragrid::readKittiPoses((dir / "poses.txt").string());
  ASSERT_EQ(camera.size(), tr.size());
  EXPECT_GT((camera[3].translation() - tr[3].sensor_pose.translation()).norm(), 1.0);

  const terragrid::KittiSequence seq(dir.string());
  ASSERT_EQ(seq.scans().size(), tr.size());
  for (std::size_t i = 0; i < tr.size(); ++i) {
    const int n = static_cast<int>(i);
    EXPECT_LT((seq.pose(n).matrix() - tr[i].sensor_pose.matrix()).cwiseAbs().maxCoeff(), 1e-6)
        << "scan " << i;
    EXPECT_NEAR(seq.time(n), tr[i].time, 1e-6);
    const terragrid::PointCloud cloud = seq.readScan(n);
    ASSERT_EQ(cloud.size(), scans[i].cloud.size());
    EXPECT_EQ(cloud.points[100].x, scans[i].cloud.points[100].x);
    EXPECT_EQ(cloud.points[100].intensity, scans[i].cloud.points[100].intensity);
    ASSERT_TRUE(seq.hasLabels(n));
    const auto labels = seq.readLabels(n, cloud.size());
    for (std::size_t k = 0; k < labels.size(); k += 101) ASSERT_EQ(labels[k], scans[i].labels[k]);
  }
  // The sensor-frame points land on the truth once moved with the read-back pose.
  const terragrid::PointCloud cloud = seq.readScan(2);
  const auto labels = seq.readLabels(2, cloud.size());
  int checked = 0;
  for (std::size_t k = 0; k < cloud.size(); k += 53) {
    if (labels[k] != semantic::kRoad) continue;
    const Eigen::Vector3d p =
        seq.pose(2) * Eigen::Vector3d(cloud.points[k].x, cloud.points[k].y, cloud.points[k].z);
    // Within the range noise (σ = 2 cm along a ray; vertical share smaller).
    EXPECT_NEAR(p.z(), scene.terrain.height(p.x(), p.y()), 0.1);
    ++checked;
  }
  EXPECT_GT(checked, 100);
  fs::remove_all(dir);
}

TEST(SimSequence, TerrainRasterRoundTripsAndInterpolatesAPlaneExactly) {
  const Scene scene = sceneFromJson(
      R"({"path": {"segments": [{"straight": 100}]}, "terrain": {"base": {"type": "slope", "angle_deg": 10, "azimuth_deg": 30}}})",
      "plane");
  const terragrid::TerrainRaster r = rasterizeTerrain(scene, {-10.0, -20.0}, {30.0, 5.0}, 0.25);
  const fs::path dir = freshDir("raster");
  fs::create_directories(dir);
  const std::string file = (dir / "terrain_gt.bin").string();
  terragrid::writeTerrainRaster(file, r);
  const terragrid::TerrainRaster back = terragrid::readTerrainRaster(file);
  EXPECT_EQ(back.cols, r.cols);
  EXPECT_EQ(back.rows, r.rows);
  EXPECT_EQ(back.height, r.height);
  for (const auto& [x, y] : std::vector<std::pair<double, double>>{
           {0.1, 0.2}, {-9.93, -19.9}, {29.9, 4.9}, {12.345, -7.77}})
    EXPECT_NEAR(back.heightAt(x, y), scene.terrain.height(x, y), 1e-4) << x << "," << y;
  EXPECT_TRUE(std::isnan(back.heightAt(31.0, 0.0)));
  // A damaged file is an error naming it.
  {
    std::ofstream out(file, std::ios::binary | std::ios::trunc);
    out << R"({"format": "terragrid-terrain-gt", "version": 1, "origin": [0, 0], "resolution": 0.5, "cols": 4, "rows": 4, "dtype": "float32-le"})"
        << "\n";
    out << "short";
  }
  try {
    terragrid::readTerrainRaster(file);
    FAIL() << "a truncated raster was accepted";
  } catch (const terragrid::TerrainRasterError& e) {
    EXPECT_NE(std::string(e.what()).find("truncated"), std::string::npos) << e.what();
  }
  fs::remove_all(dir);
}

TEST(SimSequence, TerrainAccuracyMeasuresKnownErrorsByBand) {
  // Truth: flat at z = 0. Grid: 0.1 m too high within 10 m, 0.3 m too high beyond; confident
  // only within 20 m.
  terragrid::TerrainRaster truth;
  truth.origin_x = -100.0, truth.origin_y = -100.0, truth.resolution = 1.0, truth.cols = 201,
  truth.rows = 201;
  truth.height.assign(201u * 201u, 0.f);
  terragrid::SlidingGrid grid(364, 0.33);
  const int h = grid.addLayer("height", 0.f), c = grid.addLayer("confidence", 0.f),
            o = grid.addLayer("obstacles", 0.f);
  grid.place(0.0, 0.0);
  for (int r = 0; r < grid.cells(); ++r)
    for (int k = 0; k < grid.cells(); ++k) {
      const Eigen::Vector2d p = grid.cellCentre(r, k);
      const double d = p.norm();
      grid.at(h, r, k) = d < 10.0 ? 0.1f : 0.3f;
      grid.at(c, r, k) = d < 20.0 ? 0.9f : 0.05f;
    }
  (void)o;
  const terragrid::GridSnapshot snap = grid.snapshot("height", "confidence", "obstacles");
  terragrid::TerrainAccuracy acc;
  acc.addSnapshot(snap, {0.0, 0.0}, truth);
  acc.addSnapshot(snap, {0.0, 0.0}, truth);
  const auto bands = acc.bands();
  ASSERT_EQ(bands.size(), 4u);
  EXPECT_NEAR(bands[0].stats.rmse_m, 0.1, 1e-6);
  EXPECT_NEAR(bands[0].stats.p95_m, 0.1, 0.0015);
  EXPECT_NEAR(bands[0].stats.coverage, 1.0, 1e-12);
  EXPECT_NEAR(bands[1].stats.mae_m, 0.3, 1e-6);
  EXPECT_NEAR(bands[1].stats.coverage, 1.0, 1e-12);
  EXPECT_EQ(bands[2].stats.observed, 0u);
  EXPECT_EQ(bands[2].stats.coverage, 0.0);
  const auto all = acc.overall();
  // Observed cells: a disc of 20 m; 10 m of it at 0.1, the ring at 0.3 (area ratio 1 : 3).
  EXPECT_NEAR(all.mae_m, 0.25, 0.01);
  EXPECT_NEAR(all.rmse_m, std::sqrt(0.25 * 0.01 + 0.75 * 0.09), 0.01);
  EXPECT_NEAR(all.p95_m, 0.3, 0.0015);
  EXPECT_NEAR(all.coverage, 0.25, 0.01);  // (20 / 40)² of the coverage disc
  EXPECT_EQ(acc.snapshots(), 2u);
}

}  // namespace
