#include "terrain_patch_fit.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace terragrid {

namespace {

constexpr float kFloatMax = std::numeric_limits<float>::max();
constexpr double kDeg = 3.14159265358979323846 / 180.0;

std::pair<std::size_t, std::size_t> chunk(std::size_t n, int parts, int k) {
  const std::size_t lo = n * static_cast<std::size_t>(k) / static_cast<std::size_t>(parts);
  const std::size_t hi = n * static_cast<std::size_t>(k + 1) / static_cast<std::size_t>(parts);
  return {lo, hi};
}

// The height of the vehicle base plane (through the base, normal to the vehicle's up axis) at
// a map (x, y). (The grid move's −z of (x, y, 0) in the base frame is this times cos(tilt): on a
// 25° slope 10 % of the absolute height off.)
float basePlaneHeight(const Pose& base_pose, const Eigen::Vector2d& xy) {
  const Eigen::Vector3d up = base_pose.linear().col(2);
  const Eigen::Vector3d b = base_pose.translation();
  const double nz = std::max(up.z(), 0.1);  // the vehicle is never on its side
  return static_cast<float>(b.z() - (up.x() * (xy.x() - b.x()) + up.y() * (xy.y() - b.y())) / nz);
}

}  // namespace

TerrainPatchFit::TerrainPatchFit(const Config& config, int cells)
    : n_(cells),
      resolution_(static_cast<float>(config.grid.resolution_m)),
      max_slope_tan_(std::tan(config.segmentation.terrain_max_slope_deg * kDeg)),
      max_step_m_(config.segmentation.terrain_max_step_m),
      steep_sq_(static_cast<float>(max_slope_tan_ * max_slope_tan_)),
      prior_confidence_(config.segmentation.vehicle_prior_confidence),
      prior_radius_m_(config.segmentation.vehicle_prior_radius_m),
      object_variance_(static_cast<float>(config.segmentation.terrain_object_spread_m *
                                          config.segmentation.terrain_object_spread_m)),
      known_ground_confidence_(
          static_cast<float>(config.segmentation.terrain_known_ground_confidence)),
      seg_(config.segmentation) {
  const std::size_t total = static_cast<std::size_t>(n_) * n_;
  moments_.assign(total, PlaneMoments{});
  cone_.assign(total, kFloatMax);
  reach_.assign(total, kFloatMax);
}

float TerrainPatchFit::prior(double d) const {
  if (prior_radius_m_ <= 0.0) return 0.f;
  const double x = d / prior_radius_m_;
  return static_cast<float>(prior_confidence_ * std::exp(-x * x));
}

void TerrainPatchFit::seedGrid(SlidingGrid& grid, int height_layer, int confidence_layer,
                               const Pose& base_pose) const {
  const Eigen::Vector2d vehicle = base_pose.translation().head<2>();
  float* height = grid.layer(height_layer);
  float* confidence = grid.layer(confidence_layer);
  const float floor = static_cast<float>(seg_.initial_confidence);
  for (int r = 0; r < n_; ++r) {
    for (int c = 0; c < n_; ++c) {
      const Eigen::Vector2d centre = grid.cellCentre(r, c);
      const std::size_t o = grid.offset(r, c);
      const float p = prior((centre - vehicle).norm());
      height[o] = basePlaneHeight(base_pose, centre);
      confidence[o] = std::max(p, floor);
    }
  }
}

PlaneFrame TerrainPatchFit::frame(const SlidingGrid& grid, float origin_z) const {
  PlaneFrame f;
  f.edge_x = static_cast<float>(grid.position().x() + 0.5 * grid.length());
  f.edge_y = static_cast<float>(grid.position().y() + 0.5 * grid.length());
  f.res = static_cast<float>(resolution_);
  f.inv_res = 1.f / f.res;
  f.origin_z = origin_z;
  return f;
}

void TerrainPatchFit::buildCone(ThreadPool& pool, int tasks, const PatchTables& tables,
                                const SlidingGrid& grid, const float* height,
                                const float* confidence, float base_z) {
  const int n = n_;
  const int* row_offset = grid.rowOffsets();
  const int col0 = grid.colIndices()[0];
  const int split = n - col0;
  // From every cell's low point (or confident old terrain) the lowest ground reachable rising
  // at the slope limit, over L1 distance (four separable sweeps).
  const float rise = static_cast<float>(max_slope_tan_ * resolution_);
  const float confident = static_cast<float>(seg_.upward_block_confidence);
  // Along a row each cell waits for its neighbour's minimum: the row sweeps run eight rows side
  // by side, so eight independent chains fill the pipeline (the same floats per row).
  constexpr std::size_t kRows = 8;
  pool.run(tasks, [&](int part) {
    const auto [lo, hi] = chunk(static_cast<std::size_t>(n), tasks, part);
    for (std::size_t r0 = lo; r0 < hi; r0 += kRows) {
      const std::size_t rows = std::min(kRows, hi - r0);
      float* const first = cone_.data() + r0 * n;
      for (std::size_t k = 0; k < rows; ++k) {
        float* row = first + k * n;
        const float* low = tables.low + (r0 + k) * n;
        const std::size_t ro = static_cast<std::size_t>(row_offset[r0 + k]);
        // The ring buffer's columns are two contiguous runs: c → c + col0 up to the wrap, then
        // c → c − split (so both loops vectorize).
        const float* h = height + ro;
        const float* conf = confidence + ro;
        for (int c = 0; c < split; ++c) {
          const float old = conf[c + col0] > confident ? h[c + col0] : kFloatMax;
          row[c] = std::min(low[c], old);
        }
        for (int c = split; c < n; ++c) {
          const float old = conf[c - split] > confident ? h[c - split] : kFloatMax;
          row[c] = std::min(low[c], old);
        }
      }
      for (int c = 1; c < n; ++c) {
        for (std::size_t k = 0; k < rows; ++k) {
          float* row = first + k * n;
          row[c] = std::min(row[c], row[c - 1] + rise);
        }
      }
      for (int c = n - 2; c >= 0; --c) {
        for (std::size_t k = 0; k < rows; ++k) {
          float* row = first + k * n;
          row[c] = std::min(row[c], row[c + 1] + rise);
        }
      }
    }
  });
  pool.run(tasks, [&](int part) {
    const auto [lo, hi] = chunk(static_cast<std::size_t>(n), tasks, part);
    float* cone = cone_.data();
    for (int r = 1; r < n; ++r) {
      float* row = cone + static_cast<std::size_t>(r) * n;
      const float* prev = row - n;
      for (std::size_t c = lo; c < hi; ++c) row[c] = std::min(row[c], prev[c] + rise);
    }
    for (int r = n - 2; r >= 0; --r) {
      float* row = cone + static_cast<std::size_t>(r) * n;
      const float* next = row + n;
      for (std::size_t c = lo; c < hi; ++c) row[c] = std::min(row[c], next[c] + rise);
    }
  });
  boundByReach(pool, tasks, tables, grid, height, confidence, base_z);
}

// The cone above takes every cell's low point as ground to rise from, so a flat elevated surface
// wider than its step / slope (a 1.2 m dock top 2 m from its edge) is within its own cone. The
// reach is the ground one can walk to from the seeds (confident old terrain, the cell under the
// vehicle), a cell at a time: into a cell whose low point is at most `accept` above the
// neighbour's reach, the reach follows the cone's rule (the low point or a rise at the slope
// limit); into a cell without points it rises at the slope limit (unseen ground); into a cell
// whose low point stands higher (an elevated surface, seen over its wall) it stays level — the
// ground under the surface is not seen, and the surface cannot lift it. Four sweeps (rows both
// ways, then columns both ways): each row or column is one task's, in order, so the floats do not
// depend on the thread count. The cone is then the lower of the two.
void TerrainPatchFit::boundByReach(ThreadPool& pool, int tasks, const PatchTables& tables,
                                   const SlidingGrid& grid, const float* height,
                                   const float* confidence, float base_z) {
  const int n = n_;
  const int* row_offset = grid.rowOffsets();
  const int col0 = grid.colIndices()[0];
  const float rise = static_cast<float>(max_slope_tan_ * resolution_);
  const float accept = rise + static_cast<float>(max_step_m_);
  const float confident = static_cast<float>(seg_.upward_block_confidence);
  float* const reach = reach_.data();
  const int split = n - col0;
  // From a neighbour whose reach is r into a cell whose low point is l (selects, no branches, so
  // the column sweeps vectorize; r + accept of an unreached r stays float max).
  auto step = [rise, accept](float r, float l) {
    const float walked = l <= r + accept ? std::min(l, r + rise) : (l == kFloatMax ? r + rise : r);
    return r == kFloatMax ? kFloatMax : walked;
  };
  // Along a row each cell waits for its neighbour: eight rows side by side (as the cone).
  constexpr std::size_t kRows = 8;
  pool.run(tasks, [&](int part) {
    const auto [lo, hi] = chunk(static_cast<std::size_t>(n), tasks, part);
    for (std::size_t r0 = lo; r0 < hi; r0 += kRows) {
      const std::size_t rows = std::min(kRows, hi - r0);
      float* const first = reach + r0 * n;
      const float* const first_low = tables.low + r0 * n;
      for (std::size_t k = 0; k < rows; ++k) {
        float* row = first + k * n;
        // The ring buffer's columns are two contiguous runs (as in the cone's first sweep).
        const std::size_t ro = static_cast<std::size_t>(row_offset[r0 + k]);
        const float* h = height + ro;
        const float* conf = confidence + ro;
        for (int c = 0; c < split; ++c) row[c] = conf[c + col0] > confident ? h[c + col0] : kFloatMax;
        for (int c = split; c < n; ++c) row[c] = conf[c - split] > confident ? h[c - split] : kFloatMax;
      }
      const std::size_t under_row = static_cast<std::size_t>(n / 2 - 1);
      if (under_row >= r0 && under_row < r0 + rows) {
        float& under = reach[under_row * n + (n / 2 - 1)];
        under = std::min(under, base_z);
      }
      for (int c = 1; c < n; ++c) {
        for (std::size_t k = 0; k < rows; ++k) {
          float* row = first + k * n;
          row[c] = std::min(row[c], step(row[c - 1], first_low[k * n + c]));
        }
      }
      for (int c = n - 2; c >= 0; --c) {
        for (std::size_t k = 0; k < rows; ++k) {
          float* row = first + k * n;
          row[c] = std::min(row[c], step(row[c + 1], first_low[k * n + c]));
        }
      }
    }
  });
  pool.run(tasks, [&](int part) {
    const auto [lo, hi] = chunk(static_cast<std::size_t>(n), tasks, part);
    for (int r = 1; r < n; ++r) {
      float* row = reach + static_cast<std::size_t>(r) * n;
      const float* prev = row - n;
      const float* low = tables.low + static_cast<std::size_t>(r) * n;
      for (std::size_t c = lo; c < hi; ++c) row[c] = std::min(row[c], step(prev[c], low[c]));
    }
    float* const cone = cone_.data();
    for (int r = n - 2; r >= 0; --r) {
      float* row = reach + static_cast<std::size_t>(r) * n;
      const float* next = row + n;
      const float* low = tables.low + static_cast<std::size_t>(r) * n;
      float* cone_row = cone + static_cast<std::size_t>(r) * n;
      for (std::size_t c = lo; c < hi; ++c) {
        row[c] = std::min(row[c], step(next[c], low[c]));
        cone_row[c] = std::min(cone_row[c], row[c]);
      }
    }
    // The last row has no row below it: its reach is final after the forward sweep.
    const std::size_t last = static_cast<std::size_t>(n - 1) * n;
    for (std::size_t c = lo; c < hi; ++c) cone[last + c] = std::min(cone[last + c], reach[last + c]);
  });
}

std::size_t TerrainPatchFit::memoryBytes() const {
  auto bytes = [](const auto& v) { return v.capacity() * sizeof(v[0]); };
  return bytes(moments_) + bytes(cone_) + bytes(reach_);
}

}  // namespace terragrid
