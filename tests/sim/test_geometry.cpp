// The simulator's geometry: rays hit analytic surfaces at the analytic distance, solids
// occlude, and every simulated point carries the class of the surface it lies on.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>

#include "terragrid/sim/primitives.hpp"
#include "terragrid/sim/ray_caster.hpp"
#include "terragrid/sim/scene.hpp"
#include "terragrid/sim/sensor_model.hpp"
#include "terragrid/sim/trajectory.hpp"

namespace {

using namespace terragrid::sim;
constexpr double kDeg = std::numbers::pi / 180.0;

Eigen::Vector3d direction(double azimuth_deg, double elevation_deg) {
  const double a = azimuth_deg * kDeg, e = elevation_deg * kDeg;
  return {std::cos(e) * std::cos(a), std::cos(e) * std::sin(a), std::sin(e)};
}

// A bare world: the base terrain only, a straight path for the extent.
Scene bareScene(const std::string& terrain_json) {
  return sceneFromJson(
      R"({"path": {"segments": [{"straight": 200}]}, "terrain": )" + terrain_json + "}", "test");
}

TEST(SimGeometry, RayHitsFlatGroundAtTheAnalyticDistance) {
  Scene scene = bareScene(R"({"base": {"type": "flat", "z_m": 0.0}})");
  RayCaster caster(scene);
  const Eigen::Vector3d o(20.0, 0.0, 1.73);
  for (double e : {-24.8, -10.0, -3.0, -1.0, -0.5}) {
    RayHit hit;
    ASSERT_TRUE(caster.cast(o, direction(30.0, e), 200.0, hit)) << e;
    EXPECT_NEAR(hit.range, 1.73 / std::sin(-e * kDeg), 1e-3) << "elevation " << e;
    EXPECT_EQ(hit.label, semantic::kTerrain);
    EXPECT_EQ(hit.primitive, -1);
  }
  RayHit hit;
  EXPECT_FALSE(caster.cast(o, direction(0.0, 2.0), 120.0, hit))
      << "a rising ray over flat ground hits nothing";
}

TEST(SimGeometry, RayHitsA25DegreeSlopeAtTheAnalyticDistance) {
  Scene scene = bareScene(R"({"base": {"type": "slope", "angle_deg": 25, "azimuth_deg": 0}})");
  RayCaster caster(scene);
  const double g = std::tan(25.0 * kDeg);
  const Eigen::Vector3d o(10.0, 0.0, g * 10.0 + 1.8);
  for (double az : {0.0, 45.0, 90.0, 180.0, 250.0}) {
    for (double e : {-20.0, -5.0, 0.0, 5.0}) {
      const Eigen::Vector3d d = direction(az, e);
      // Plane z = g·x: o.z + t·d.z = g·(o.x + t·d.x).
      const double denom = d.z() - g * d.x();
      if (denom >= -1e-9) continue;  // runs away from the plane
      const double expected = (g * o.x() - o.z()) / denom;
      if (expected > 150.0) continue;
      RayHit hit;
      ASSERT_TRUE(caster.cast(o, d, 200.0, hit)) << az << " " << e;
      EXPECT_NEAR(hit.range, expected, 2e-3) << "azimuth " << az << " elevation " << e;
    }
  }
}

TEST(SimGeometry, HitsLieOnRollingHillsAndRoughGround) {
  Scene scene = bareScene(
      R"({"base": {"type": "hills", "amplitude_m": 3, "wavelength_m": [30, 80], "waves": 5},
          "roughness": {"amplitude_m": 0.05, "wavelength_m": [0.8, 3], "waves": 8}})");
  RayCaster caster(scene);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> az(0.0, 360.0), el(-25.0, -0.5);
  int hits = 0;
  double deepest = 0.0;
  for (int i = 0; i < 2000; ++i) {
    const Eigen::Vector3d o(100.0, 0.0, scene.terrain.height(100.0, 0.0) + 1.8);
    const Eigen::Vector3d d = direction(az(rng), el(rng));
    RayHit hit;
    if (!caster.cast(o, d, 120.0, hit)) continue;
    ++hits;
    const Eigen::Vector3d p = o + hit.range * d;
    ASSERT_NEAR(p.z(), scene.terrain.height(p.x(), p.y()), 1e-4) << "ray " << i;
    // Nothing of the ray before the hit is under the ground (sampled at 2 cm): the march may
    // skim past a crest by less than a beam's width, never more than 5 mm.
    for (double t = 0.02; t < hit.range - 0.02; t += 0.02) {
      const Eigen::Vector3d q = o + t * d;
      deepest = std::max(deepest, scene.terrain.height(q.x(), q.y()) - q.z());
    }
  }
  EXPECT_LT(deepest, 0.005);
  EXPECT_GT(hits, 1500);
}

TEST(SimGeometry, BoxOccludesWhatIsBehindIt) {
  Scene scene = bareScene(R"({"base": {"type": "flat"}})");
  // A car-sized box 10 m ahead, rotated 30°, and a pole right behind it.
  scene.primitives.push_back(
      Primitive::box({30.0, 0.0, 0.75}, {2.0, 1.0, 0.75}, 30.0 * kDeg, semantic::kCar));
  scene.primitives.push_back(Primitive::cylinder({34.0, 0.0}, 0.0, 5.0, 0.2, semantic::kPole));
  RayCaster caster(scene);
  const Eigen::Vector3d o(20.0, 0.0, 1.0);
  RayHit hit;
  ASSERT_TRUE(caster.cast(o, Eigen::Vector3d::UnitX(), 100.0, hit));
  EXPECT_EQ(hit.label, semantic::kCar);
  // Along +x through the rotated box: the front face of the box is reached where the ray
  // crosses the local x = −2 plane or the y = ±1 planes; compute it in the box frame.
  const double c = std::cos(30.0 * kDeg), s = std::sin(30.0 * kDeg);
  // Local coordinates of o + t·x̂: (c·(t−10), −s·(t−10)); entering where |x| ≤ 2 and |y| ≤ 1 first.
  const double t_y = 10.0 - 1.0 / s;  // |−s·(t−10)| = 1
  const double t_x = 10.0 - 2.0 / c;  // |c·(t−10)| = 2
  EXPECT_NEAR(hit.range, std::max(t_x, t_y), 1e-9);
  // Above the box the pole behind it is seen.
  ASSERT_TRUE(caster.cast({20.0, 0.0, 2.0}, Eigen::Vector3d::UnitX(), 100.0, hit));
  EXPECT_EQ(hit.label, semantic::kPole);
  EXPECT_NEAR(hit.range, 14.0 - 0.2, 1e-9);
}

TEST(SimGeometry, CylinderAndEllipsoidAtAnalyticDistances) {
  const Primitive pole = Primitive::cylinder({5.0, 0.0}, 0.0, 4.0, 0.25, semantic::kPole);
  double t = 0.0;
  Eigen::Vector3d n;
  ASSERT_TRUE(pole.intersect({0.0, 0.0, 1.0}, Eigen::Vector3d::UnitX(), 0.0, 100.0, t, n));
  EXPECT_NEAR(t, 4.75, 1e-12);
  EXPECT_NEAR(n.x(), -1.0, 1e-12);
  // From above: the top cap.
  ASSERT_TRUE(pole.intersect({5.1, 0.0, 10.0}, -Eigen::Vector3d::UnitZ(), 0.0, 100.0, t, n));
  EXPECT_NEAR(t, 6.0, 1e-12);
  // Past its top: a miss.
  EXPECT_FALSE(pole.intersect({0.0, 0.0, 4.5}, Eigen::Vector3d::UnitX(), 0.0, 100.0, t, n));

  const Primitive crown =
      Primitive::ellipsoid({10.0, 0.0, 4.0}, {3.0, 2.0, 1.5}, 90.0 * kDeg, semantic::kVegetation);
  // Rotated by 90°: its 2 m semi-axis lies along world x.
  ASSERT_TRUE(crown.intersect({0.0, 0.0, 4.0}, Eigen::Vector3d::UnitX(), 0.0, 100.0, t, n));
  EXPECT_NEAR(t, 8.0, 1e-9);
  ASSERT_TRUE(crown.intersect({10.0, 0.0, 0.0}, Eigen::Vector3d::UnitZ(), 0.0, 100.0, t, n));
  EXPECT_NEAR(t, 2.5, 1e-9);
  EXPECT_TRUE(crown.contains({10.0, 2.9, 4.0}));
  EXPECT_FALSE(crown.contains({12.5, 0.0, 4.0}));
}

// Grazing rays meeting the curb face of the urban drive where it falls between the lattice's
// samples: the lattice's error bound is too tight there, and the refinement must notice that
// its start was not above the ground after all (a hit used to land 26 cm early, 15 cm above
// the road: pose 270, column 115, ring 14).
TEST(SimGeometry, GrazingRaysMeetACurbFaceOnTheFace) {
  const Scene scene = loadScene(std::string(TERRAGRID_SOURCE_DIR) + "/config/scenes/urban.json");
  const SensorModel sensor = SensorModel::preset("hdl64e");
  const Trajectory tr = Trajectory::drive(scene, sensor.mount_height_m, 300);
  RayCaster caster(scene);
  const auto& pose = tr[270].sensor_pose;
  const Eigen::Vector3d o = pose.translation();
  auto gap = [&](const Eigen::Vector3d& d, double t) {
    const Eigen::Vector3d q = o + t * d;
    return q.z() - scene.terrain.height(q.x(), q.y());
  };
  int checked = 0;
  for (int a = 105; a <= 125; ++a)
    for (int r = 8; r <= 20; ++r) {
      const Eigen::Vector3d d = pose.linear() * sensor.beamDirection(a, r);
      RayHit hit;
      if (!caster.cast(o, d, sensor.max_range_m, hit) || hit.primitive != -1) continue;
      ++checked;
      // Above the ground a millimetre before the hit, under it a millimetre after.
      EXPECT_GT(gap(d, hit.range - 1e-3), 0.0) << "column " << a << " ring " << r;
      EXPECT_LE(gap(d, hit.range + 1e-3), 0.0) << "column " << a << " ring " << r;
    }
  EXPECT_GT(checked, 150);
}

TEST(SimGeometry, BridgeDeckIsSeenFromBelowAndGroundUnderIt) {
  Scene scene = sceneFromJson(R"({
    "path": {"segments": [{"straight": 200}]},
    "road": {"width_m": 8},
    "objects": {"overhang": {"type": "bridge", "s": 60, "clearance_m": 5.0, "thickness_m": 1.0}}
  })",
                              "bridge");
  RayCaster caster(scene);
  const Eigen::Vector3d o(30.0, -2.0, scene.terrain.height(30.0, -2.0) + 1.73);
  RayHit hit;
  // Looking up at the deck 30 m ahead.
  ASSERT_TRUE(caster.cast(o, direction(0.0, 8.0), 120.0, hit));
  EXPECT_EQ(hit.label, semantic::kOtherStructure);
  // Looking down, the ray passes under the deck and reaches the road beyond it.
  ASSERT_TRUE(caster.cast(o, direction(0.0, -1.5), 120.0, hit));
  EXPECT_EQ(hit.label, semantic::kRoad);
  const Eigen::Vector3d p = o + hit.range * direction(0.0, -1.5);
  EXPECT_GT(p.x(), 60.0 - 6.0 - 1.0);  // under or near the deck (length 12 m)
}

TEST(SimGeometry, RoadProfileHasCrownCurbAndSidewalkWithTheirClasses) {
  Scene scene = sceneFromJson(R"({
    "path": {"segments": [{"straight": 200}]},
    "road": {"width_m": 10, "cross_slope": 0.02, "curb_height_m": 0.15, "sidewalk_width_m": 3}
  })",
                              "road");
  const TerrainFunction& t = scene.terrain;
  // Straight path along +x from the origin: lateral offset = y.
  EXPECT_NEAR(t.height(50.0, 0.0), 0.02 * 5.0, 1e-9);  // the crown
  EXPECT_NEAR(t.height(50.0, -4.99), 0.02 * 5.0 * (1.0 - 0.998 * 0.998), 1e-9);
  EXPECT_NEAR(t.height(50.0, -5.2) - t.height(50.0, -5.0), 0.15 + 0.02 * 0.2, 1e-6);
  EXPECT_EQ(t.label(50.0, 0.0), semantic::kRoad);
  EXPECT_EQ(t.label(50.0, -4.9), semantic::kRoad);
  EXPECT_EQ(t.label(50.0, -5.5), semantic::kSidewalk);
  EXPECT_EQ(t.label(50.0, 7.9), semantic::kSidewalk);
  EXPECT_EQ(t.label(50.0, 9.0), semantic::kTerrain);
  // A ray down the curb face sees the sidewalk edge 15 cm above the road.
  RayCaster caster(scene);
  RayHit hit;
  ASSERT_TRUE(caster.cast({50.0, -5.03, 1.0}, -Eigen::Vector3d::UnitZ(), 10.0, hit));
  EXPECT_NEAR(hit.range, 1.0 - t.height(50.0, -5.03), 1e-9);
  EXPECT_NEAR(t.height(50.0, -5.03), 0.09, 1e-6);  // 3/5 of the way up a 5 cm face
}

// Every point of a noiseless scan lies on a surface of its class.
TEST(SimGeometry, LabelsMatchTheSurfaceHit) {
  const Scene scene = loadScene(std::string(TERRAGRID_SOURCE_DIR) + "/config/scenes/urban.json");
  SensorModel sensor = SensorModel::preset("hdl32e");
  sensor.range_noise_m = 0.0;
  sensor.dropout = 0.0;
  RayCaster caster(scene);
  std::mt19937_64 rng(1);
  SimulatedScan scan;
  // A pose a little way into the drive, on the road.
  const Eigen::Vector2d g = scene.terrain.path.at(60.0, -1.6);
  terragrid::Pose pose = terragrid::Pose::Identity();
  pose.linear() = Eigen::AngleAxisd(scene.terrain.path.heading(60.0), Eigen::Vector3d::UnitZ())
                      .toRotationMatrix();
  pose.translation() = Eigen::Vector3d(g.x(), g.y(), scene.terrain.height(g.x(), g.y()) + 1.9);
  caster.scan(sensor, pose, rng, scan);
  ASSERT_GT(scan.cloud.size(), sensor.raysPerScan() / 2);
  ASSERT_EQ(scan.labels.size(), scan.cloud.size());
  ASSERT_EQ(scan.cloud.rings.size(), scan.cloud.size());
  std::size_t terrain_points = 0, object_points = 0, off_surface = 0;
  for (std::size_t i = 0; i < scan.cloud.size(); i += 7) {
    const auto& q = scan.cloud.points[i];
    const Eigen::Vector3d ps(q.x, q.y, q.z);
    const Eigen::Vector3d p = pose * ps;
    const Eigen::Vector3d d = pose.linear() * ps.normalized();
    const std::uint16_t label = scan.labels[i];
    ASSERT_LT(scan.cloud.rings[i], sensor.rings());
    if (label == semantic::kRoad || label == semantic::kSidewalk || label == semantic::kTerrain) {
      ++terrain_points;
      ASSERT_NEAR(p.z(), scene.terrain.height(p.x(), p.y()), 2e-3)
          << "point " << i;  // float storage
      ASSERT_EQ(scene.terrain.label(p.x(), p.y()), label);
    } else {
      ++object_points;
      // On the surface: a little further along the ray is inside a solid of that class, a
      // little before is not. Two steps: 2 mm for hits near an edge, 2 cm for grazing hits
      // (the points are float; a grazing ray enters the solid slowly).
      bool on_surface = false;
      for (const Primitive& prim : scene.primitives) {
        if (prim.label != label) continue;
        for (double eps : {0.002, 0.02}) {
          if (prim.contains(p + eps * d) && !prim.contains(p - eps * d)) on_surface = true;
        }
        if (on_surface) break;
      }
      if (!on_surface) {
        ++off_surface;
        std::printf("off its surface: class %u at range %.3f\n", label, ps.norm());
      }
    }
  }
  EXPECT_EQ(off_surface, 0u);
  EXPECT_GT(terrain_points, 1000u);
  EXPECT_GT(object_points, 1000u);
}

// Each preset: the beams it claims, points within its range limits, rings in order.
TEST(SimGeometry, EverySensorPresetScansTheWorld) {
  const Scene scene = loadScene(std::string(TERRAGRID_SOURCE_DIR) + "/config/scenes/urban.json");
  for (const std::string& name : SensorModel::presetNames()) {
    const SensorModel sensor = SensorModel::preset(name);
    RayCaster caster(scene);
    std::mt19937_64 rng(2);
    SimulatedScan scan;
    const Eigen::Vector2d g = scene.terrain.path.at(30.0, -1.6);
    terragrid::Pose pose = terragrid::Pose::Identity();
    pose.translation() =
        Eigen::Vector3d(g.x(), g.y(), scene.terrain.height(g.x(), g.y()) + sensor.mount_height_m);
    caster.scan(sensor, pose, rng, scan);
    std::vector<int> per_ring(static_cast<std::size_t>(sensor.rings()), 0);
    for (std::size_t i = 0; i < scan.cloud.size(); ++i) {
      const auto& q = scan.cloud.points[i];
      const double r = std::sqrt(q.x * q.x + q.y * q.y + q.z * q.z);
      ASSERT_LE(r, sensor.max_range_m + 0.2) << name;
      ASSERT_GE(r, sensor.min_range_m - 0.2) << name;
      ASSERT_GE(q.intensity, 0.f);
      ASSERT_LE(q.intensity, 1.f);
      // The point's elevation is its ring's beam.
      const double e = std::asin(q.z / r) / kDeg;
      ASSERT_NEAR(e, sensor.elevation_deg[scan.cloud.rings[i]], 5e-3) << name;
      ++per_ring[scan.cloud.rings[i]];
    }
    // Every downward beam returns most of its rays (the ground is everywhere below).
    for (int ring = 0; ring < sensor.rings(); ++ring) {
      if (sensor.elevation_deg[static_cast<std::size_t>(ring)] < -3.0) {
        EXPECT_GT(per_ring[static_cast<std::size_t>(ring)], 0.8 * sensor.azimuth_steps)
            << name << " ring " << ring;
      }
    }
  }
}

}  // namespace
