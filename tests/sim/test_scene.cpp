// Scene descriptions: every shipped scene loads, generation is deterministic per seed, and a
// bad description is an error naming the key.
#include <gtest/gtest.h>

#include <filesystem>

#include "terragrid/sim/scene.hpp"
#include "terragrid/sim/sensor_model.hpp"
#include "terragrid/sim/trajectory.hpp"

namespace {

using namespace terragrid::sim;

std::string scenePath(const std::string& name) {
  return std::string(TERRAGRID_SOURCE_DIR) + "/config/scenes/" + name + ".json";
}

void expectError(const std::string& json, const std::string& needle) {
  try {
    sceneFromJson(json, "t");
    FAIL() << "accepted: " << json;
  } catch (const SceneError& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(SimScene, ShippedScenesLoadAndTheirDrivesFitTheirPaths) {
  for (const std::string name : {"urban", "hills", "slope25", "offroad"}) {
    const Scene scene = loadScene(scenePath(name));
    EXPECT_EQ(scene.name, name);
    EXPECT_FALSE(scene.description.empty()) << name;
    EXPECT_GT(scene.primitives.size(), 50u) << name;
    const Trajectory tr = Trajectory::drive(scene, 1.73, scene.drive.scans);
    EXPECT_EQ(tr.size(), 300u) << name;
    EXPECT_GT(tr.length(), 200.0) << name << ": the map must slide over hundreds of metres";
    // No object stands in the vehicle's way: the sensor origin is never inside a solid.
    for (const auto& p : tr.points())
      for (const Primitive& prim : scene.primitives)
        ASSERT_FALSE(prim.contains(p.sensor_pose.translation())) << name << " at s=" << p.s;
  }
}

// The long-drive scene: a 10.5 km closed circuit, built in well under a second (the object
// placement is indexed), driven round more than once; laps counted, the second lap retraces the
// first.
TEST(SimScene, TheLongLoopIsAClosedCircuitDrivenTwice) {
  const Scene scene = loadScene(scenePath("long_loop"));
  ASSERT_TRUE(scene.terrain.path.closed());
  EXPECT_GT(scene.terrain.path.length(), 10000.0);
  EXPECT_GT(scene.primitives.size(), 3000u);
  EXPECT_GE(scene.drive.scans, 20000);
  // Two laps' worth at the drive's speed, sampled: every 97th scan of the whole drive.
  const Trajectory tr = Trajectory::drive(scene, 1.8, scene.drive.scans);
  EXPECT_GT(tr.length(), 20000.0);
  EXPECT_EQ(tr[0].lap, 0);
  EXPECT_EQ(tr[tr.size() - 1].lap, 1);
  for (std::size_t i = 0; i < tr.size(); i += 97) {
    for (const Primitive& prim : scene.primitives) {
      if ((prim.centre.head<2>() - tr[i].ground.head<2>()).norm() < 30.0) {
        ASSERT_FALSE(prim.contains(tr[i].sensor_pose.translation())) << "scan " << i;
      }
    }
  }
  // The same place on both laps: the same ground under the vehicle.
  const double lap = scene.terrain.path.length();
  const TrajectoryPoint a = vehicleAt(scene, 1234.5, -1.6, 1.8);
  const TrajectoryPoint b = vehicleAt(scene, 1234.5 + lap, -1.6, 1.8);
  EXPECT_NEAR((a.ground - b.ground).norm(), 0.0, 1e-6);
  expectError(R"({"path": {"closed": true, "segments": [{"straight": 100}]}})",
              "must end where it starts");
}

TEST(SimScene, SameSeedSameWorldOtherSeedOtherWorld) {
  const Scene a = loadScene(scenePath("urban"));
  const Scene b = loadScene(scenePath("urban"));
  const Scene c = loadScene(scenePath("urban"), true, 12345);
  ASSERT_EQ(a.primitives.size(), b.primitives.size());
  for (std::size_t i = 0; i < a.primitives.size(); ++i)
    ASSERT_EQ(a.primitives[i].centre, b.primitives[i].centre);
  EXPECT_EQ(a.terrain.height(37.0, 12.0), b.terrain.height(37.0, 12.0));
  bool differs = a.primitives.size() != c.primitives.size();
  for (std::size_t i = 0; !differs && i < a.primitives.size(); ++i)
    differs = a.primitives[i].centre != c.primitives[i].centre;
  EXPECT_TRUE(differs);
}

TEST(SimScene, VehicleStandsOnTheSlopeWithItsPitch) {
  const Scene scene = loadScene(scenePath("slope25"));
  const Trajectory tr = Trajectory::drive(scene, 1.8, 20);
  // Driving straight up the 25° slope: the sensor's forward axis points 25° up.
  const Eigen::Vector3d f = tr[10].sensor_pose.linear().col(0);
  EXPECT_NEAR(std::asin(f.z()) * 180.0 / 3.14159265358979, 25.0, 0.5);
  // And the sensor is 1.8 m above the ground along the vehicle's up axis.
  const Eigen::Vector3d base = tr[10].sensor_pose * Eigen::Vector3d(0, 0, -1.8);
  EXPECT_NEAR(base.z(), scene.terrain.height(base.x(), base.y()), 0.02);
}

TEST(SimScene, BadDescriptionsNameTheKey) {
  const std::string path = R"("path": {"segments": [{"straight": 100}]})";
  expectError("{" + path + R"(, "roads": {}})", "t.roads: unknown key");
  expectError("{" + path + R"(, "road": {"width_m": -3}})", "t.road.width_m");
  expectError("{" + path + R"(, "terrain": {"base": {"type": "cliff"}}})", "t.terrain.base.type");
  expectError("{" + path + R"(, "terrain": {"base": {"type": "slope", "angle_deg": 80}}})",
              "angle_deg");
  expectError(R"({"path": {"segments": []}})", "t.path.segments");
  expectError(R"({"path": {"segments": [{"arc_radius": 5, "angle_deg": 90}]}})", "arc_radius");
  // A bend tighter than the road is wide (the projection onto the centre line needs it wider).
  expectError(R"({"path": {"segments": [{"arc_radius": 20, "angle_deg": 90}]},
                  "road": {"width_m": 10, "sidewalk_width_m": 3, "verge_m": 15}})",
              "t.path.segments[0].arc_radius: must be at least the road's band");
  expectError("{" + path + R"(, "objects": {"parked_cars": {"per_100m": "many"}}})",
              "per_100m: must be a number");
  expectError("{" + path + R"(, "objects": {"buildings": {"height_m": [20, 5]}}})",
              "min is larger than max");
  expectError("{" + path + R"(, "objects": {"overhang": {"type": "bridge", "s": 500}}})",
              "beyond the end");
  expectError("{" + path + ", ", "not valid JSON");
  EXPECT_THROW(loadScene("/nonexistent/scene.json"), SceneError);
}

TEST(SimScene, SensorPresetsAndFilesAreValidated) {
  for (const auto& name : SensorModel::presetNames()) {
    const SensorModel m = SensorModel::preset(name);
    EXPECT_NO_THROW(m.validate());
    // A preset survives its own JSON.
    const SensorModel back = SensorModel::fromJson(m.toJson(), "round trip");
    EXPECT_EQ(back.elevation_deg, m.elevation_deg);
    EXPECT_EQ(back.azimuth_steps, m.azimuth_steps);
  }
  const SensorModel hdl64 = SensorModel::preset("hdl64e");
  EXPECT_EQ(hdl64.rings(), 64);
  EXPECT_NEAR(hdl64.elevation_deg.front(), 2.0, 1e-9);
  EXPECT_NEAR(hdl64.elevation_deg.back(), -24.8, 1e-9);
  EXPECT_EQ(SensorModel::preset("os-128").rings(), 128);
  EXPECT_NEAR(SensorModel::preset("hdl32e").elevation_deg.back(), -30.67, 1e-9);
  EXPECT_THROW(SensorModel::preset("hdl16"), SensorError);
  EXPECT_THROW(SensorModel::fromJson(R"({"elevation_deg": [1, 2], "beams": 3})", "x"), SensorError);
  EXPECT_THROW(SensorModel::fromJson(R"({"elevation_deg": [1, 2], "dropout": 1.5})", "x"),
               SensorError);
  EXPECT_THROW(SensorModel::fromJson(R"({"azimuth_steps": 1024})", "x"), SensorError);  // no beams
}

}  // namespace
