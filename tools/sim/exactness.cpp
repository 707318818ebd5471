// terragrid-sim-exactness: how exact the ray caster's terrain hits are on the shipped drives.
//
// For each scene: 20 poses of its 300-scan drive, every 5th column of the HDL-64E beams, cast
// noiseless with RayCaster::cast. Per terrain hit: |z − h(x, y)|; where that exceeds 0.1 mm,
// the distance along the ray to the first crossing found by sampling every 0.01 mm within 1 cm
// of the hit, and whether the height function has a step there (a rise of more than 1 cm within
// 2 cm); for every 13th ray, the deepest the ray goes under the ground before its hit, sampled
// every 1 cm.
//
//   terragrid-sim-exactness [scene ...]      (names in config/scenes/ or paths; default all four)
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <exception>
#include <string>
#include <vector>

#include "terragrid/sim/ray_caster.hpp"
#include "terragrid/sim/scene.hpp"
#include "terragrid/sim/sensor_model.hpp"
#include "terragrid/sim/trajectory.hpp"

namespace {

using namespace terragrid::sim;

// The rise of the ground within `reach` (sampled every cm) around p.
double localRise(const TerrainFunction& terrain, const Eigen::Vector3d& p, int reach_cm) {
  double lo = 1e300, hi = -1e300;
  for (int i = -reach_cm; i <= reach_cm; ++i)
    for (int j = -reach_cm; j <= reach_cm; ++j) {
      const double h = terrain.height(p.x() + 0.01 * i, p.y() + 0.01 * j);
      lo = std::min(lo, h), hi = std::max(hi, h);
    }
  return hi - lo;
}

void measure(const std::string& name) {
  const std::string path =
      name.find('/') == std::string::npos && name.find(".json") == std::string::npos
          ? std::string(TERRAGRID_SOURCE_DIR) + "/config/scenes/" + name + ".json"
          : name;
  const Scene scene = loadScene(path);
  const SensorModel sensor = SensorModel::preset("hdl64e");
  const Trajectory tr = Trajectory::drive(scene, sensor.mount_height_m, scene.drive.scans);
  RayCaster caster(scene);
  long hits = 0, off = 0, off_at_step = 0, off_without_crossing = 0, sampled = 0;
  double worst = 0.0, off_along = 0.0, deepest = 0.0, deepest_rise = 0.0;
  const std::size_t pose_step = std::max<std::size_t>(1, tr.size() / 20);
  for (std::size_t k = 0; k < tr.size(); k += pose_step) {
    const auto& pose = tr[k].sensor_pose;
    const Eigen::Vector3d o = pose.translation();
    for (int a = 0; a < sensor.azimuth_steps; a += 5)
      for (int r = 0; r < sensor.rings(); ++r) {
        const Eigen::Vector3d d = pose.linear() * sensor.beamDirection(a, r);
        RayHit hit;
        if (!caster.cast(o, d, sensor.max_range_m, hit) || hit.primitive != -1) continue;
        ++hits;
        const Eigen::Vector3d p = o + hit.range * d;
        const double err = std::abs(p.z() - scene.terrain.height(p.x(), p.y()));
        worst = std::max(worst, err);
        if (err > 1e-4) {
          ++off;
          if (localRise(scene.terrain, p, 2) > 0.01) ++off_at_step;
          double prev = 0.0, crossing = -1.0;
          for (int i = 0; i <= 2000; ++i) {
            const double t = hit.range - 0.01 + 1e-5 * i;
            const Eigen::Vector3d q = o + t * d;
            const double g = q.z() - scene.terrain.height(q.x(), q.y());
            if (i > 0 && prev > 0.0 && g <= 0.0) {
              crossing = t;
              break;
            }
            prev = g;
          }
          if (crossing < 0.0)
            ++off_without_crossing;
          else
            off_along = std::max(off_along, std::abs(crossing - hit.range));
        }
        if ((a + r) % 13 == 0) {
          ++sampled;
          for (double t = 0.01; t < hit.range - 0.01; t += 0.01) {
            const Eigen::Vector3d q = o + t * d;
            const double under = scene.terrain.height(q.x(), q.y()) - q.z();
            if (under > deepest) deepest = under, deepest_rise = localRise(scene.terrain, q, 3);
          }
        }
      }
  }
  std::printf(
      "%s: %ld terrain hits, %.3f %% within 0.1 mm of h(x, y), worst %.2e m; %ld off (%ld at a "
      "step), off hits within %.2e m along the ray of the sampled crossing, %ld without one "
      "within 1 cm; %ld rays sampled every 1 cm: at most %.2e m under the ground (the ground "
      "rises %.3f m within 3 cm there)\n",
      scene.name.c_str(), hits, hits ? 100.0 * (hits - off) / hits : 0.0, worst, off, off_at_step,
      off_along, off_without_crossing, sampled, deepest, deepest_rise);
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> scenes(argv + 1, argv + argc);
  if (scenes.empty()) scenes = {"urban", "hills", "slope25", "offroad"};
  try {
    for (const std::string& s : scenes) measure(s);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "terragrid-sim-exactness: %s\n", e.what());
    return 2;
  }
  return 0;
}
