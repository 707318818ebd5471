#include "terrain_patch_fit.hpp"

#include "patch_update.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace terragrid {

namespace {

constexpr float kFloatMax = std::numeric_limits<float>::max();
constexpr double kDeg = 3.14159265358979323846 / 180.0;
// Ridge term of the per-cell plane fit (m²): points of one scan line fix the slope along the
// line only; across it the fitted slope stays near 0 instead of blowing up.
constexpr float kRidge = 1e-4f;
// The low point of a flat cell is at most this many residual deviations below its plane (the
// slope no longer drags the minimum down; on level ground the minimum itself is kept).
constexpr float kLowSigmas = 2.0f;
// The residual variance given to a cell whose plane is steeper than the slope limit (m²): far
// above any τ, so a patch with such a cell among its points is not flat.
constexpr float kSteepVariance = 1.0f;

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
      prior_confidence_(config.segmentation.vehicle_prior_confidence),
      prior_radius_m_(config.segmentation.vehicle_prior_radius_m),
      point_count_cell_variance_threshold_(config.segmentation.point_count_cell_variance_threshold),
      object_variance_(static_cast<float>(config.segmentation.terrain_object_spread_m *
                                          config.segmentation.terrain_object_spread_m)),
      seg_(config.segmentation) {
  const std::size_t total = static_cast<std::size_t>(n_) * n_;
  moments_.assign(total, Moments{});
  const CellVec empty = {0.f, 0.f, 0.f, kFloatMax};
  patch_input_.assign(total, empty);
  cone_.assign(total, kFloatMax);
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

void TerrainPatchFit::accumulate(ThreadPool& pool, const PatchTables& tables,
                                 const SlidingGrid& grid, float origin_z,
                                 const Eigen::Vector3f* points, const std::int32_t* cells,
                                 const std::uint8_t* kinds, std::size_t count,
                                 std::uint8_t statistics_kind) {
  // Offsets from the cell centre (Appendix A.1: r grows towards −x, c towards −y): with
  // u = (X + L/2 − x) / res, r = ⌊u⌋ and x − centre = res · (r + ½ − u); no division by N.
  const float edge_x = static_cast<float>(grid.position().x() + 0.5 * grid.length());
  const float edge_y = static_cast<float>(grid.position().y() + 0.5 * grid.length());
  const float res = static_cast<float>(resolution_);
  const float inv_res = 1.f / res;

  // Moments in input order, each task owning a band of rows (as the reference statistics). The
  // count, mean and variance of z − sensor z come from the reference's statistics; z is taken
  // from the sensor height here too (the cross moments with the small x, y keep their digits).
  const int bands = pool.size();
  const int n = n_;
  pool.run(bands, [&](int part) {
    const auto [row_lo, row_hi] = chunk(static_cast<std::size_t>(n), bands, part);
    const int lo = static_cast<int>(row_lo) * n, hi = static_cast<int>(row_hi) * n;
    Moments* const mom = moments_.data();
    for (std::size_t i = 0; i < count; ++i) {
      const int cell = cells[i];
      if (cell < lo || cell >= hi || kinds[i] != statistics_kind) continue;
      const float u = (edge_x - points[i].x()) * inv_res;
      const float v = (edge_y - points[i].y()) * inv_res;
      const float x = res * (std::floor(u) + 0.5f - u);
      const float y = res * (std::floor(v) + 0.5f - v);
      const float z = points[i].z() - origin_z;
      Moments& m = mom[cell];
      m.sx += x, m.sy += y;
      m.sxx += x * x, m.sxy += x * y, m.syy += y * y;
      m.sxz += x * z, m.syz += y * z;
    }
  });

  // The plane of every touched cell; its moments are cleared for the next scan.
  const float steep_sq = static_cast<float>(max_slope_tan_ * max_slope_tan_);
  const int parts = static_cast<int>(tables.touched->size());
  pool.run(parts, [&](int part) {
    const int* touched = (*tables.touched)[static_cast<std::size_t>(part)].data();
    const std::size_t touched_count = (*tables.touched_count)[static_cast<std::size_t>(part)];
    for (std::size_t t = 0; t < touched_count; ++t) {
      const auto k = static_cast<std::size_t>(touched[t]);
      Moments& m = moments_[k];
      const float points_in_cell = tables.count[k];
      const float inv = 1.f / points_in_cell;
      const float mx = m.sx * inv, my = m.sy * inv;
      const float mz = tables.mean[k * tables.stride];  // mean of z − sensor z
      const float czz = tables.variance[k];
      float var = czz, low = 0.f;
      if (points_in_cell >= 3.f) {
        const float cxx = m.sxx * inv - mx * mx + kRidge;
        const float cyy = m.syy * inv - my * my + kRidge;
        const float cxy = m.sxy * inv - mx * my;
        const float cxz = m.sxz * inv - mx * mz;
        const float cyz = m.syz * inv - my * mz;
        const float det = cxx * cyy - cxy * cxy;
        const float b = (cyy * cxz - cxy * cyz) / det;
        const float g = (cxx * cyz - cxy * cxz) / det;
        // Residual variance of z about the plane (the ridge terms are not data).
        const float fit = b * b * (cxx - kRidge) + 2.f * b * g * cxy + g * g * (cyy - kRidge);
        var = std::max(czz - 2.f * (b * cxz + g * cyz) + fit, 0.f);
        if (b * b + g * g > steep_sq) var = kSteepVariance;
        // The plane at the cell centre, lowered by the noise.
        low = origin_z + mz - b * mx - g * my - kLowSigmas * std::sqrt(var);
      } else {
        low = -kFloatMax;  // no plane: the minimum decides
      }
      m = Moments{};
      // detect() turns lanes 2 and 3 into count · low and low once the minima are known.
      patch_input_[k] = CellVec{points_in_cell, points_in_cell * var, low, 0.f};
    }
  });
}

void TerrainPatchFit::detect(ThreadPool& pool, int tasks, const PatchTables& tables,
                             const SlidingGrid& grid, float* height, float* confidence) {
  const int n = n_;
  const int* row_offset = grid.rowOffsets();
  const int* col_index = grid.colIndices();
  const auto& s = seg_;

  // The low point of every touched cell: its minimum, raised to the plane's noise band (so a
  // slope does not drag it down), and the patch input lanes that depend on it.
  const int touched_parts = static_cast<int>(tables.touched->size());
  pool.run(touched_parts, [&](int part) {
    const int* touched = (*tables.touched)[static_cast<std::size_t>(part)].data();
    const std::size_t touched_count = (*tables.touched_count)[static_cast<std::size_t>(part)];
    for (std::size_t t = 0; t < touched_count; ++t) {
      const auto k = static_cast<std::size_t>(touched[t]);
      CellVec& v = patch_input_[k];
      const float low = std::max(tables.min_z[k * tables.stride], v[2]);
      v[2] = v[0] * low;
      v[3] = low;
    }
  });

  // The cone: the lowest ground reachable from any cell's low point (or confident old
  // terrain) rising at the slope limit, over L1 distance (four separable sweeps).
  const float rise = static_cast<float>(max_slope_tan_ * resolution_);
  const float confident = static_cast<float>(s.upward_block_confidence);
  pool.run(tasks, [&](int part) {
    const auto [lo, hi] = chunk(static_cast<std::size_t>(n), tasks, part);
    for (std::size_t r = lo; r < hi; ++r) {
      float* row = cone_.data() + r * n;
      const CellVec* in = patch_input_.data() + r * n;
      const int ro = row_offset[r];
      for (int c = 0; c < n; ++c) {
        const std::size_t o = static_cast<std::size_t>(ro + col_index[c]);
        const float old = confidence[o] > confident ? height[o] : kFloatMax;
        row[c] = std::min(in[c][3], old);
      }
      for (int c = 1; c < n; ++c) row[c] = std::min(row[c], row[c - 1] + rise);
      for (int c = n - 2; c >= 0; --c) row[c] = std::min(row[c], row[c + 1] + rise);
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

  // Patch point counts (as the reference: row sums, then column sums).
  pool.run(tasks, [&](int part) {
    const auto [lo, hi] = chunk(static_cast<std::size_t>(n), tasks, part);
    for (std::size_t r = lo; r < hi; ++r) {
      const float* cnt = tables.count + r * n;
      float* s3 = tables.row_sum3 + r * n;
      float* s5 = tables.row_sum5 + r * n;
      for (int c = 2; c < n - 2; ++c) {
        s3[c] = cnt[c - 1] + cnt[c] + cnt[c + 1];
        s5[c] = s3[c] + cnt[c - 2] + cnt[c + 2];
      }
    }
  });

  const int first = 2, last = n - 3;
  const float point_threshold = static_cast<float>(point_count_cell_variance_threshold_);
  const float step = static_cast<float>(max_step_m_);
  pool.run(tasks, [&](int part) {
    const auto [lo, hi] = chunk(static_cast<std::size_t>(last - first + 1), tasks, part);
    for (int r = first + static_cast<int>(lo); r < first + static_cast<int>(hi); ++r) {
      const std::size_t row = static_cast<std::size_t>(r) * n;
      const float* s3 = tables.row_sum3 + row;
      const float* s5 = tables.row_sum5 + row;
      for (int c = first; c <= last; ++c) {
        const std::size_t i = row + c;
        const float block_points =
            tables.patch5[i] ? s5[c - 2 * n] + s5[c - n] + s5[c] + s5[c + n] + s5[c + 2 * n]
                             : s3[c - n] + s3[c] + s3[c + n];
        if (block_points < tables.min_patch_points[i]) continue;
        const int half = tables.patch5[i] ? 2 : 1;
        const int size = 2 * half + 1;
        const std::size_t o = static_cast<std::size_t>(row_offset[r] + col_index[c]);
        float& old_height = height[o];
        float& old_confidence = confidence[o];
        CellVec sum = {0.f, 0.f, 0.f, 0.f};
        for (int dr = -half; dr <= half; ++dr) {
          const CellVec* cells = patch_input_.data() + i + dr * n;
          for (int dc = -half; dc <= half; ++dc) sum += cells[dc];
        }
        const CellVec& centre = patch_input_[i];
        const float patch_var =
            tables.count[i] >= point_threshold ? centre[1] / centre[0] : sum[1] / block_points;
        const float ground_level = sum[2] / block_points;
        // Step 8's target: the centre's own low point, unless the centre holds an object's side
        // (its z spread over terrain_object_spread_m): its lowest point is then the object's
        // lowest visible point, and the block's lowest point (the reference's target) is the
        // ground beside it. (Measured: the block minimum everywhere is the downhill neighbour
        // on a slope, wavyslope F1 0.998 → 0.976; only under spread cells it keeps the slopes
        // and gains KITTI b 0.9912 → 0.9928, d 0.9907 → 0.9922. The cone, where lower, costs
        // KITTI scans 1 and 2 alone 0.015.)
        float local_min = centre[3];
        if (tables.variance[i] > object_variance_) {
          for (int dr = -half; dr <= half; ++dr) {
            const CellVec* cells = patch_input_.data() + i + dr * n;
            for (int dc = -half; dc <= half; ++dc) local_min = std::min(local_min, cells[dc][3]);
          }
        }
        const float ground_diff =
            std::max((ground_level - old_height) * (2.0f * old_confidence), 1.0f);
        if (old_confidence > s.upward_block_confidence &&
            ground_level >= old_height + s.outlier_tolerance) {
          continue;
        }
        // Flat: small plane residuals (steep cells fail them) and not standing above the cone.
        const bool flat = tables.var_threshold_sq[i] > patch_var * patch_var && patch_var > 0 &&
                          ground_level <= cone_[i] + step;
        if (flat && block_points > (ground_diff * tables.expected[i] * size) *
                                       s.ground_patch_detection_minimum_point_count_threshold) {
          fuseFlatPatch(s, block_points, ground_level, old_height, old_confidence);
        } else if (local_min < old_height) {
          lowerGround(s, local_min, old_height, old_confidence);
        }
      }
    }
  });

  // Empty again for the next scan.
  const CellVec empty = {0.f, 0.f, 0.f, kFloatMax};
  for (int part = 0; part < touched_parts; ++part) {
    const int* touched = (*tables.touched)[static_cast<std::size_t>(part)].data();
    const std::size_t touched_count = (*tables.touched_count)[static_cast<std::size_t>(part)];
    for (std::size_t t = 0; t < touched_count; ++t)
      patch_input_[static_cast<std::size_t>(touched[t])] = empty;
  }
}

std::size_t TerrainPatchFit::memoryBytes() const {
  auto bytes = [](const auto& v) { return v.capacity() * sizeof(v[0]); };
  return bytes(moments_) + bytes(patch_input_) + bytes(cone_);
}

}  // namespace terragrid
