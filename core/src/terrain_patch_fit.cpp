#include "terrain_patch_fit.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "cone_sweeps.hpp"

namespace terragrid {

namespace {

constexpr float kFloatMax = std::numeric_limits<float>::max();
constexpr double kDeg = 3.14159265358979323846 / 180.0;

std::pair<std::size_t, std::size_t> chunk(std::size_t n, int parts, int k) {
  const std::size_t lo = n * static_cast<std::size_t>(k) / static_cast<std::size_t>(parts);
  const std::size_t hi = n * static_cast<std::size_t>(k + 1) / static_cast<std::size_t>(parts);
  return {lo, hi};
}

}  // namespace

TerrainPatchFit::TerrainPatchFit(const Config& config, int cells, int tasks, PlaneArena* arena)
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
      overhang_layers_(static_cast<float>(config.segmentation.terrain_overhang_layers)),
      gap_rise_m_(config.segmentation.terrain_gap_rise_m),
      gap_cells_(
          static_cast<float>(config.segmentation.terrain_gap_length_m / config.grid.resolution_m)),
      seg_(config.segmentation),
      shadows_(cells, cells * config.grid.resolution_m, config.segmentation) {
  cone_ = planeIn<float>(arena);
  reach_ = planeIn<float>(arena);
  trend_ = planeIn<float>(arena);
  gap_ = planeIn<float>(arena);
  const std::size_t total = static_cast<std::size_t>(n_) * n_;
  // The row sweeps keep their transposed blocks in these arrays' rows (coneArrayFloats).
  const std::size_t swept = std::max(total, coneArrayFloats(n_));
  cone_.assign(swept, kFloatMax);
  reach_.assign(swept, kFloatMax);
  trend_.assign(swept, 0.f);
  gap_.assign(swept, 0.f);
  // One task's row sweeps take blocks of six groups of rows (three chains side by side on sixteen
  // lanes), more tasks four each: one task's scratch stays below two tasks' (cone_sweeps.hpp).
  row_block_groups_ = tasks <= 1 ? kConeMaxBlockGroups : kConeBlockGroups;
  row_scratch_.assign(static_cast<std::size_t>(std::max(tasks, 1)),
                      std::vector<float>(coneRowScratch(n_, row_block_groups_), 0.f));
  column_scratch_.assign(static_cast<std::size_t>(n_), 0.f);
  active_.assign(static_cast<std::size_t>(n_) * coneActiveWords(n_), 0);
  first_seen_.assign(row_scratch_.size() * coneChunks(n_), 0);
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
  // Beyond `beyond` metres the prior is below the floor by a factor e² or more (its exp is at most
  // e^−(ln(pc / floor) + 2)), so its float is below the floor and the cell takes the floor: the
  // square root and the exp are left out there (the prior's disc is a few thousand of the 132 k
  // cells). Without a positive floor and prior every cell takes them as before.
  double beyond_sq = std::numeric_limits<double>::infinity();
  if (floor > 0.f && prior_confidence_ > 0.0 && prior_radius_m_ > 0.0) {
    const double bound = std::max(std::log(prior_confidence_ / floor) + 2.0, 0.0);
    beyond_sq = prior_radius_m_ * prior_radius_m_ * bound;
  }
  // The per-cell doubles of cellCentre, (centre − vehicle).norm() and the base plane's height, with
  // the terms that depend only on the row or only on the column computed once: the same operations
  // in the same order, so the same bits (a first scan of a new process paid about 1 ms here
  // for 132 k cell centres, norms, exps and divisions one call at a time). Once per grid
  // placement: the two column tables are allocated here, not per scan.
  // The height of the vehicle base plane (through the base, normal to the vehicle's up axis) at
  // the cell centre's (x, y). (The grid move's −z of (x, y, 0) in the base frame is this times
  // cos(tilt): on a 25° slope 10 % of the absolute height off.)
  const Eigen::Vector3d up = base_pose.linear().col(2);
  const Eigen::Vector3d b = base_pose.translation();
  const double nz = std::max(up.z(), 0.1);  // the vehicle is never on its side
  const std::size_t n = static_cast<std::size_t>(n_);
  std::vector<double> dy(n), rise_y(n);
  for (std::size_t c = 0; c < n; ++c) {
    const double y = grid.cellCentre(0, static_cast<int>(c)).y();
    dy[c] = y - vehicle.y();
    rise_y[c] = up.y() * (y - b.y());
  }
  // A row's cells are two contiguous runs in the ring buffer (logical c at c + col0 up to the
  // wrap, then at c − split), so the heights' divisions and the floor's fill run on vector lanes.
  const std::size_t col0 = static_cast<std::size_t>(grid.colIndices()[0]);
  const std::size_t split = n - col0;
  for (int r = 0; r < n_; ++r) {
    const double x = grid.cellCentre(r, 0).x();
    const double dx = x - vehicle.x();
    const double dx_sq = dx * dx;
    const double rise_x = up.x() * (x - b.x());
    float* const height_row = height + grid.rowOffsets()[r];
    float* const confidence_row = confidence + grid.rowOffsets()[r];
    for (std::size_t c = 0; c < split; ++c) {
      height_row[c + col0] = static_cast<float>(b.z() - (rise_x + rise_y[c]) / nz);
    }
    for (std::size_t c = split; c < n; ++c) {
      height_row[c - split] = static_cast<float>(b.z() - (rise_x + rise_y[c]) / nz);
    }
    std::fill(confidence_row, confidence_row + n, floor);
    // Only rows that reach into the prior's disc (dx² + dy² ≥ dx² in floats too).
    if (dx_sq > beyond_sq) continue;
    for (std::size_t c = 0; c < n; ++c) {
      const double d_sq = dx_sq + dy[c] * dy[c];
      if (d_sq > beyond_sq) continue;
      confidence_row[c < split ? c + col0 : c - split] = std::max(prior(std::sqrt(d_sq)), floor);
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

// The cone: from every cell's low point (or confident old terrain) the lowest ground reachable
// rising at the slope limit, over L1 distance (four separable sweeps: rows both ways, then
// columns both ways).
//
// It takes every cell's low point as ground to rise from, so a flat elevated surface wider than
// its step / slope (a 1.2 m dock top 2 m from its edge) is within its own cone. So it is bounded
// by the reach: the ground one can walk to from the seeds (confident old terrain, the cell under
// the vehicle), a cell at a time: into a cell whose low point is at most `accept` above the
// neighbour's reach, the reach follows the cone's rule (the low point or a rise at the slope
// limit); into a cell without points (unseen ground) it follows the trend of the ground seen
// before the gap (its anchor), at most segmentation.terrain_gap_rise_m above that line and never
// steeper than the slope limit — a gap longer than terrain_gap_length_m rises at the slope limit;
// into a cell whose low point stands higher (an elevated surface, seen over its wall) it stays
// level — the ground under the surface is not seen, and the surface cannot lift it. (Rising at
// the slope limit through every gap made a dock top 1.2 m above flat ground reachable across the
// unseen near field; a cap without the trend made uphill ground behind a gap an elevated
// surface: slope25 F1 0.69-0.84.) The same four sweeps,
// run beside the cone's (cone_sweeps.cpp); the cone is then the lower of the two. Each row or
// column is one task's, in order, so the floats do not depend on the thread count.
void TerrainPatchFit::buildCone(ThreadPool& pool, int tasks, const PatchTables& tables,
                                const SlidingGrid& grid, const float* height,
                                const float* confidence, float base_z) {
  ConeSweepInput in;
  in.n = n_;
  in.low = tables.low;
  in.height = height;
  in.confidence = confidence;
  in.row_offset = grid.rowOffsets();
  in.col0 = grid.colIndices()[0];
  in.rise = static_cast<float>(max_slope_tan_ * resolution_);
  in.accept = in.rise + static_cast<float>(max_step_m_);
  in.confident = static_cast<float>(seg_.upward_block_confidence);
  in.base_z = base_z;
  in.gap_rise = static_cast<float>(gap_rise_m_);
  in.gap_cells = gap_cells_;
  in.trend_noise = kTrendNoise;
  in.wall = tables.wall;
  in.shadow = shadows_.cells();
  in.shadow_base = shadows_.base();
  in.shadow_step = RayShadows::kStep;
  in.shadow_over = shadows_.overM();
  const std::size_t n = static_cast<std::size_t>(n_);
  tasks = std::min(tasks, static_cast<int>(row_scratch_.size()));
  // A task's rows and columns start at a multiple of the eight lanes: a row sweep's partial block
  // transposes one float at a time and a column sweep's last columns run one at a time, so with
  // N / tasks rows and columns each task had its own partial block and scalar columns (on two
  // threads the column sweeps took 1.8x the samples of one thread). Rows and columns are
  // independent in their sweeps: the split does not change a float.
  const std::size_t lane_blocks = (n + kConeLaneRows - 1) / kConeLaneRows;
  auto laneChunk = [&](int part) {
    const auto [lo, hi] = chunk(lane_blocks, tasks, part);
    return std::pair<std::size_t, std::size_t>{std::min(lo * kConeLaneRows, n),
                                               std::min(hi * kConeLaneRows, n)};
  };
  pool.run(tasks, [&](int part) {
    const auto [lo, hi] = laneChunk(part);
    coneRowSweeps(in, lo, hi, cone_.data(), reach_.data(), trend_.data(), gap_.data(),
                  row_scratch_[static_cast<std::size_t>(part)].data(), active_.data(),
                  first_seen_.data() + static_cast<std::size_t>(part) * coneChunks(n_),
                  row_block_groups_);
  });
  // The patch step reads the cone only where its patch holds a point (step 1: at least
  // min_patch_points, at least segmentation.minimum_patch_points), so the column sweeps leave out
  // what no such cell reads (coneColumnSweeps), unless a patch may hold none.
  const std::int32_t* const first_seen =
      seg_.minimum_patch_points >= 1 ? first_seen_.data() : nullptr;
  pool.run(tasks, [&](int part) {
    const auto [lo, hi] = laneChunk(part);
    coneColumnSweeps(in, lo, hi, cone_.data(), reach_.data(), trend_.data(), gap_.data(),
                     column_scratch_.data(), active_.data(), first_seen,
                     static_cast<std::size_t>(tasks));
  });
}

std::size_t TerrainPatchFit::memoryBytes() const {
  // Planes in an arena are its owner's to count.
  auto bytes = [](const auto& v) { return heapBytes(v); };
  std::size_t total = bytes(cone_) + bytes(reach_) + bytes(trend_) + bytes(gap_) +
                      bytes(column_scratch_) + bytes(active_) + bytes(first_seen_);
  for (const auto& part : row_scratch_) total += bytes(part);
  return total + shadows_.memoryBytes();
}

}  // namespace terragrid
