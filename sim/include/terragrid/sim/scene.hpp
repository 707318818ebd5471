#pragma once
// Scene: one simulated world — the true terrain, the objects standing on it and the drive
// through it — generated from a JSON scene description and a seed (same description and seed,
// same world, bit for bit).
//
// The description (config/scenes/*.json, comments allowed; every key is checked, an unknown
// key or a bad value is a SceneError naming it) has these sections:
//   "name", "description", "seed"
//   "path":    the road centre line: "start" [x, y], "heading_deg", "segments":
//              [{"straight": m} | {"arc_radius": m, "angle_deg": deg (positive left)}],
//              "closed" (a circuit: the segments must end where they start; the drive then
//              goes round it as many laps as its scans take)
//              (a radius at least 15 m and 1 m more than the road's band: half the width,
//              sidewalk, verge, and the ditches' and ramps' reach)
//   "terrain": "base" {"type": "flat"|"slope"|"hills", ...}, "roughness", "label"
//   "road":    the road profile along the path (width, crown, curb, sidewalk, verge, labels)
//   "ditches", "ramps": terrain features in road coordinates (arclength s, offset n)
//   "objects": generators placing cars, buildings, fences/walls, poles, trees, bushes, rocks
//              along the road or scattered, and one overhang (bridge or canopy)
//   "drive":   where and how fast the vehicle drives (start_s, lane_offset_m, speed_mps, ...)
// See config/scenes/urban.json for every key with its meaning.
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "terragrid/sim/primitives.hpp"
#include "terragrid/sim/terrain_function.hpp"

namespace terragrid::sim {

class SceneError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct DriveSpec {
  double start_s = 5.0;          // arclength of the first scan
  double lane_offset_m = -1.75;  // lateral offset of the vehicle from the centre line (right: −)
  double speed_mps = 8.0;
  double speed_variation = 0.0;  // relative amplitude of a slow speed change (0: constant)
  double rate_hz = 10.0;         // scans per second
  int scans = 300;               // default length of the drive
};

struct Scene {
  std::string name;
  std::string description;
  std::uint64_t seed = 0;
  TerrainFunction terrain;
  std::vector<Primitive> primitives;
  DriveSpec drive;
  // Horizontal extent the world is defined for (the path's bounds grown by `margin_m`).
  Eigen::Vector2d bounds_min = Eigen::Vector2d::Zero();
  Eigen::Vector2d bounds_max = Eigen::Vector2d::Zero();
};

// Builds a scene from a description text; `seed` overrides the description's own seed when
// `has_seed`. `origin` names the text in errors. Throws SceneError.
Scene sceneFromJson(const std::string& text, const std::string& origin, bool has_seed = false,
                    std::uint64_t seed = 0);
// Reads a description file. Throws SceneError.
Scene loadScene(const std::string& path, bool has_seed = false, std::uint64_t seed = 0);

}  // namespace terragrid::sim
