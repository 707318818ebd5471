#pragma once
// TerrainFunction: the true ground of a simulated world, z = height(x, y), with the
// SemanticKITTI class of the surface at every (x, y).
//
// It is the sum of
// - a base: flat, a constant slope (any angle, e.g. 25°), or rolling hills (sum of plane waves),
//   plus optional small-scale roughness (more waves, short wavelengths);
// - a road along a RoadPath: its height follows the base along the centre line and is level
//   across it, with a parabolic crown, a curb (a 5 cm wide face) up to a sidewalk with a 2 %
//   cross slope, then a verge that blends back to the base (an embankment or cutting on hills);
// - ditches (a cosine trough beside the road) and ramps (wedge up, flat top, wedge down),
//   placed by arclength and lateral offset along the road.
// Heights are continuous everywhere (the curb face is steep, not vertical), which keeps the ray
// caster's bisection exact.
#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "terragrid/sim/road_path.hpp"

namespace terragrid::sim {

// SemanticKITTI class ids used by the simulator.
namespace semantic {
constexpr std::uint16_t kUnlabeled = 0;
constexpr std::uint16_t kCar = 10;
constexpr std::uint16_t kRoad = 40;
constexpr std::uint16_t kParking = 44;
constexpr std::uint16_t kSidewalk = 48;
constexpr std::uint16_t kOtherGround = 49;
constexpr std::uint16_t kBuilding = 50;
constexpr std::uint16_t kFence = 51;
constexpr std::uint16_t kOtherStructure = 52;
constexpr std::uint16_t kVegetation = 70;
constexpr std::uint16_t kTrunk = 71;
constexpr std::uint16_t kTerrain = 72;
constexpr std::uint16_t kPole = 80;
constexpr std::uint16_t kTrafficSign = 81;
constexpr std::uint16_t kOtherObject = 99;
}  // namespace semantic

struct PlaneWave {
  double amplitude = 0.0;                       // m
  Eigen::Vector2d k = Eigen::Vector2d::Zero();  // wave vector, rad/m
  double phase = 0.0;
};

struct RoadProfile {
  bool enabled = false;
  double width_m = 7.0;           // carriageway, curb to curb
  double cross_slope = 0.02;      // crown: the centre is cross_slope · width/2 above the edges
  double curb_height_m = 0.15;    // 0: no curb (the sidewalk starts level with the road edge)
  double curb_face_m = 0.05;      // horizontal width of the curb face
  double sidewalk_width_m = 3.0;  // 0: no sidewalk
  double sidewalk_slope = 0.02;   // rises away from the road
  double verge_m = 5.0;           // blend from the sidewalk edge back to the base terrain
  std::uint16_t road_label = semantic::kRoad;
  std::uint16_t sidewalk_label = semantic::kSidewalk;
  double halfWidth() const { return 0.5 * width_m; }
  double outerEdge() const { return halfWidth() + sidewalk_width_m; }  // sidewalk's outer edge
  double band() const { return outerEdge() + verge_m; }
};

struct Ditch {
  double from_s = 0.0, to_s = 0.0;  // along the road
  double offset_m = 0.0;            // centre of the trough, lateral (left positive)
  double width_m = 2.0;
  double depth_m = 0.5;
};

struct Ramp {
  double s = 0.0, offset_m = 0.0;  // centre, in road coordinates; it runs along the road
  double length_m = 4.0;           // each wedge
  double top_m = 3.0;              // flat top between the wedges
  double width_m = 3.0;
  double height_m = 0.3;
  std::uint16_t label = semantic::kRoad;
};

class TerrainFunction {
 public:
  enum class BaseKind { kFlat, kSlope, kHills };

  BaseKind base_kind = BaseKind::kFlat;
  double base_z = 0.0;
  double slope_deg = 0.0;            // kSlope: the angle of the plane
  double slope_azimuth_deg = 0.0;    // kSlope: direction of steepest ascent (0 = +x)
  std::vector<PlaneWave> hills;      // kHills
  std::vector<PlaneWave> roughness;  // added to any base
  std::uint16_t base_label = semantic::kTerrain;

  RoadPath path;  // the road's centre line (also the drive), may be empty
  RoadProfile road;
  std::vector<Ditch> ditches;
  std::vector<Ramp> ramps;

  // Call after setting the members above (precomputes the slope gradient and the road's
  // centre-line heights).
  void finalize();

  // `cursor` (optional) carries the road projection from one call to the next nearby one.
  double height(double x, double y, RoadPath::Cursor* cursor = nullptr) const;
  std::uint16_t label(double x, double y, RoadPath::Cursor* cursor = nullptr) const;
  // The base (no road, no ditches, no ramps).
  double baseHeight(double x, double y) const;
  // Whether the base alone is the ground everywhere in the box [lo, hi] (no road, ditch or ramp
  // reaches into it): there height() is baseHeight() and label() is base_label. Conservative.
  bool baseOnly(const Eigen::Vector2d& lo, const Eigen::Vector2d& hi) const;
  // Lateral band around the path the features reach into.
  double featureBand() const;
  // An upper bound on |∇h| wherever h is continuous (the ramps' sides and the ditches' ends are
  // steps): the waves' Σ amplitude·|k|, the slope, and the road's, verge's, ditches' and ramps'
  // steepest parts added up.
  double slopeBound() const { return slope_bound_; }

  // baseHeight() sums the waves in this many lanes (see there).
  static constexpr std::size_t kWaveLanes = 4;

 private:
  double featureHeight(double x, double y, double s, double n) const;
  double slopeBoundOfParts() const;
  Eigen::Vector2d slope_gradient_ = Eigen::Vector2d::Zero();
  double band_ = 0.0;
  double slope_bound_ = 0.0;
  // Every wave of the base (hills, then roughness) as flat arrays, so the sum vectorizes, in
  // turns (wave vector in cycles per metre, phase in cycles), padded with silent waves to a
  // multiple of kWaveLanes.
  std::vector<double> wave_amp_, wave_kx_, wave_ky_, wave_phase_;
  std::vector<double> centre_z_;  // road reference height at every path vertex
};

}  // namespace terragrid::sim
