#pragma once
// RayCaster: exact ray casting against a Scene — the analytic primitives in closed form and
// the terrain height function by marching and false-position refinement — and whole sensor
// revolutions with noise, dropouts and intensities.
//
// Terrain: the ray is walked through 8 m blocks and 1 m cells whose height bounds (sampled on
// first use, with a margin) let it skip everything it passes above; inside a cell that it may
// cross it advances by safe steps (vertical gap / local slope bound, at least 5 cm) and, at
// the first sign change of z_ray − h, refines the crossing with the Illinois false-position
// method to 0.1 mm: the hit lies on the true surface to well under a millimetre. In cells no
// road feature reaches the exact height is the base's alone (no road projection); elsewhere
// the projections of one ray's samples share a cursor.
// Columns: the beams of one azimuth column are cast lowest first, each starting where the beams
// below it were known to be clear of the ground (a higher beam is above a lower one at the same
// distance along the column, as long as the sensor's up axis is steeper than the ground can be
// steep — TerrainFunction::slopeBound; otherwise every beam starts at the sensor). A step in
// the ground that this skips over shows as the start lying under the ground, and the crossing
// is then searched from the sensor.
// Primitives: per revolution the primitives within range are binned by their azimuth extent
// as seen from the sensor and sorted by distance, so a ray tests only the few in its column
// and stops at the first that is farther than its best hit.
//
// The 1 m cells are a cache (they follow from the scene alone): on a long drive the blocks far
// behind the sensor give their cells back once more than kCachedBlocks hold some, so memory
// stays flat over any distance (a 10 km lap would otherwise keep ~1 GB of cells).
//
// Not thread-safe (terrain bounds are filled lazily): one RayCaster per thread.
#include <Eigen/Core>
#include <cstdint>
#include <random>
#include <vector>

#include "terragrid/point_cloud.hpp"
#include "terragrid/pose.hpp"
#include "terragrid/sim/scene.hpp"
#include "terragrid/sim/sensor_model.hpp"

namespace terragrid::sim {

struct RayHit {
  double range = 0.0;
  std::uint16_t label = 0;
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  int primitive = -1;  // index into scene.primitives, −1 for the terrain
};

// One simulated revolution: points in the sensor frame with rings, and the true class per point.
struct SimulatedScan {
  PointCloud cloud;
  std::vector<std::uint16_t> labels;
};

class RayCaster {
 public:
  explicit RayCaster(const Scene& scene);

  // Nearest surface along origin + t·dir (dir unit) with t in (0, t_max]; tests every primitive.
  bool cast(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_max, RayHit& hit);
  // The terrain only.
  bool castTerrain(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_max,
                   double& t);

  // One revolution of `sensor` at `sensor_pose` (sensor→world).
  void scan(const SensorModel& sensor, const Pose& sensor_pose, std::mt19937_64& rng,
            SimulatedScan& out);

  // Rays cast and terrain height evaluations so far (for benchmarks).
  std::uint64_t raysCast() const { return rays_; }
  std::uint64_t heightEvaluations() const { return evaluations_; }

 private:
  // A 1 m cell: height bounds, a slope bound, and the 6 × 6 lattice of exact heights (0.2 m)
  // whose bilinear interpolant is within `eps` of the true ground (checked at the lattice
  // squares' centres, with a safety factor): rays march on the cheap interpolant and switch
  // to the exact height function only within eps of the ground.
  struct CellBounds {
    float min = 0.f, max = 0.f, slope = 0.f;
    float lattice_slope = 0.f;  // bound on the interpolant's gradient
    // Ranges of the interpolant's ∂h/∂x and ∂h/∂y (exact: they are mixes of lattice differences).
    float gx_lo = 0.f, gx_hi = 0.f, gy_lo = 0.f, gy_hi = 0.f;
    float eps = 0.f;
    bool base_only = false;  // no road feature reaches the cell: the base height is exact
    // A tilted slab: the ground is below plane_z + plane_gx·u + plane_gy·v + above (u, v from
    // the corner; the least-squares plane of the lattice), which on slopes is far tighter than
    // max.
    double plane_z = 0.0;
    float plane_gx = 0.f, plane_gy = 0.f, above = 0.f;
    float h[36] = {};
    double bilinear(double x, double y) const;  // in lattice units (0.2 m) from the corner
  };
  // An 8 m block: height bounds, and a tilted slab (plane through the block's mean height with
  // its mean gradient, ± `above`) that bounds sloping ground much more tightly.
  struct Block {
    float min = 0.f, max = 0.f;
    double plane_z = 0.0, plane_gx = 0.0, plane_gy = 0.0;  // at the block's corner
    float above = 0.f;                                     // the ground is below plane + above
    bool done = false;
    int cells = -1;  // first of its 64 cells in cells_, −1 until needed
  };
  const Block& block(int bi, int bj);
  const CellBounds* sampledCell(int ai, int aj) const;  // nullptr until filled
  const CellBounds& cell(int ai, int aj);
  const CellBounds& fillCell(int ai, int aj);  // samples the cell on first use
  // z of the ray at t over the ground; base_only: the point is known to lie where the base alone
  // is the ground (TerrainFunction::baseOnly), which spares the road projection.
  double gap(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t, bool base_only = false);
  double terrainHeight(double x, double y, bool base_only) {
    return base_only ? scene_.terrain.baseHeight(x, y) : scene_.terrain.height(x, y, &cursor_);
  }
  // The class of the ground at p (the sampled cells spare the road projection where they can).
  std::uint16_t terrainLabel(const Eigen::Vector3d& p);
  // Illinois false position on [a, b] with gap(a) > 0 >= gap(b); `clear` is the last point
  // found above the ground. fa may be an estimate (fa_exact false) of a gap believed > 0; if the
  // true gap at a turns out not to be, the result is −1 and `clear` = a (a point under it).
  double refine(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double a, double fa, double b,
                double fb, double& clear, bool fa_exact = true, bool base_only = false);
  // castTerrain from t_start, where the ray is known to be above the ground (and before it);
  // t_clear is how far it is known to stay above (t_max when it hits nothing before t_max).
  bool marchTerrain(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t_start,
                    double t_max, double& t_hit, double& t_clear);
  // Whether a beam may start where the beam below it in its column was known to be clear of
  // the ground, for the sensor orientation R (see scan()).
  bool columnCoherent(const Eigen::Matrix3d& R, const std::vector<double>& cos_elevation) const;
  // A primitive a ray may hit: the nearest distance its bounding sphere allows, and the cone of
  // directions (from the sensor, in its frame) the sphere fills.
  struct Candidate {
    float near = 0.f;
    int id = 0;
    float axis_x = 0.f, axis_y = 0.f, axis_z = 0.f;  // unit, towards the sphere's centre
    float cos_half = -2.f;                           // −2: the sensor is inside the sphere
    bool operator<(const Candidate& o) const {
      return near < o.near || (near == o.near && id < o.id);
    }
  };
  // The nearest primitive of `list` (sorted by near) hit by o + t·d, t in (0, t_max); `ds` is d
  // in the sensor frame of the cones.
  bool castPrimitives(const Eigen::Vector3d& o, const Eigen::Vector3d& d, const Eigen::Vector3d& ds,
                      const std::vector<Candidate>& list, double t_max, RayHit& hit) const;

  const Scene& scene_;
  Eigen::Vector2d origin_;  // corner of block (0, 0)
  int blocks_x_ = 0, blocks_y_ = 0;
  std::vector<Block> blocks_;
  std::vector<CellBounds> cells_;
  // Blocks holding cells, and the slots of cells_ given back (each kCellsPerBlock² cells).
  static constexpr std::size_t kCachedBlocks = 4096;  // ~55 MB of cells
  std::vector<int> cached_blocks_;
  std::vector<int> free_slots_;
  // Gives back the cells of blocks farther than `radius` from `centre` (when over the limit).
  void evictCells(const Eigen::Vector2d& centre, double radius);
  std::vector<Candidate> all_primitives_;
  // Per-revolution azimuth bins of candidates, nearest first.
  std::vector<std::vector<Candidate>> bins_;
  // One column's results, by ring, before the noise is drawn in ring order.
  struct ColumnHit {
    RayHit hit;
    bool found = false;
  };
  std::vector<ColumnHit> column_;
  RoadPath::Cursor cursor_;  // the last road projection, where the next one starts
  std::uint64_t rays_ = 0;
  std::uint64_t evaluations_ = 0;
};

// Surface reflectivity by SemanticKITTI class, the base of the simulated intensity.
double reflectivity(std::uint16_t semantic_class);

}  // namespace terragrid::sim
