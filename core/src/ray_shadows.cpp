#include "ray_shadows.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "terragrid/sliding_grid.hpp"

namespace terragrid {

namespace {
constexpr float kFloatMax = std::numeric_limits<float>::max();
// Points or cells per block of the lanes' stack buffers.
constexpr int kBlock = 64;
static_assert(sizeof(Eigen::Vector3f) == 3 * sizeof(float), "points are packed xyz floats");

// A block's per-point (or per-cell) results: the azimuth bin (−1: left out), the range bin, and
// the slope and far ground code (points) or the distance (cells).
struct Lanes {
  int azimuth[kBlock];
  int range[kBlock];
  float value[kBlock];
  int code[kBlock];
};

// One point, one at a time (the block's tail, and the whole block without SSE2).
inline void pointLane(float x, float y, float z, const RayShadowsFrame& f, Lanes& out, int i) {
  const float dx = x - f.ox, dy = y - f.oy;
  const float r_sq = dx * dx + dy * dy;
  out.azimuth[i] = -1;
  // Left out: inside the self-hit radius, and a point that is not finite (an infinite r² or
  // height has no azimuth, bin or code: 0 / 0 and ∞ / ∞ are NaN, and a NaN cannot become an int).
  if (!(r_sq >= f.min_sq) || !(r_sq > 0.f) || !(r_sq <= kFloatMax) || !(z - z == 0.f)) return;
  const float r = std::sqrt(r_sq);
  out.azimuth[i] = RayShadows::azimuthOf(dx, dy);
  out.range[i] = static_cast<int>(std::min(r * (1.f / f.range_bin), f.last));
  out.value[i] = (z - f.oz) / r;
  const float steps = std::ceil((z - f.base) * (1.f / RayShadows::kStep));
  out.code[i] = static_cast<int>(std::clamp(steps, 0.f, 255.f));
}

inline void cellLane(float dx, float dy, const RayShadowsFrame& f, Lanes& out, int i) {
  const float d = std::sqrt(dx * dx + dy * dy);
  out.value[i] = d;
  out.azimuth[i] = -1;
  if (!(d > 0.f)) return;
  out.azimuth[i] = RayShadows::azimuthOf(dx, dy);
  out.range[i] = static_cast<int>(std::min(d * (1.f / f.range_bin) + 1.f, f.last));
}

#if defined(__SSE2__)
// The same IEEE operations as pointLane / cellLane, four lanes at a time (SSE2 is the baseline
// x86-64's: no dispatch, no FMA), so the same bits. Left-out lanes compute on (1, 0) and are
// marked −1 before any of their values is used.
inline __m128 select(__m128 mask, __m128 a, __m128 b) {
  return _mm_or_ps(_mm_and_ps(mask, a), _mm_andnot_ps(mask, b));
}

// RayShadows::azimuthOf on lanes: p, 4 − p, 2 − p or 2 + p by the quadrant as an offset plus ± p
// (0 + p = p, x + (−p) = x − p), the bin clamped below kAzimuths before the truncation (the
// same integer: the angle is never negative).
inline __m128i azimuthLanes(__m128 dx, __m128 dy) {
  const __m128 sign = _mm_set1_ps(-0.f), zero = _mm_setzero_ps();
  const __m128 ax = _mm_andnot_ps(sign, dx), ay = _mm_andnot_ps(sign, dy);
  const __m128 p = _mm_div_ps(ay, _mm_add_ps(ax, ay));
  const __m128 east = _mm_cmpge_ps(dx, zero), north = _mm_cmpge_ps(dy, zero);
  const __m128 offset = _mm_add_ps(_mm_andnot_ps(east, _mm_set1_ps(2.f)),
                                   _mm_and_ps(_mm_andnot_ps(north, east), _mm_set1_ps(4.f)));
  const __m128 signed_p = _mm_xor_ps(p, _mm_and_ps(_mm_xor_ps(east, north), sign));
  const __m128 a = _mm_mul_ps(_mm_add_ps(offset, signed_p),
                              _mm_set1_ps(static_cast<float>(RayShadows::kAzimuths / 4)));
  return _mm_cvttps_epi32(
      _mm_min_ps(a, _mm_set1_ps(static_cast<float>(RayShadows::kAzimuths - 1))));
}

inline void pointBlock(const float* xyz, int count, const RayShadowsFrame& f, Lanes& out) {
  const __m128 ox = _mm_set1_ps(f.ox), oy = _mm_set1_ps(f.oy), oz = _mm_set1_ps(f.oz),
               min_sq = _mm_set1_ps(f.min_sq), last = _mm_set1_ps(f.last),
               base = _mm_set1_ps(f.base), zero = _mm_setzero_ps(), one = _mm_set1_ps(1.f),
               range_scale = _mm_set1_ps(1.f / f.range_bin),
               step_scale = _mm_set1_ps(1.f / RayShadows::kStep), top = _mm_set1_ps(255.f),
               float_max = _mm_set1_ps(kFloatMax);
  int i = 0;
  for (; i + 4 <= count; i += 4) {
    const float* q = xyz + 3 * i;
    const __m128 x = _mm_setr_ps(q[0], q[3], q[6], q[9]);
    const __m128 y = _mm_setr_ps(q[1], q[4], q[7], q[10]);
    const __m128 z = _mm_setr_ps(q[2], q[5], q[8], q[11]);
    const __m128 dx = _mm_sub_ps(x, ox), dy = _mm_sub_ps(y, oy);
    const __m128 r_sq = _mm_add_ps(_mm_mul_ps(dx, dx), _mm_mul_ps(dy, dy));
    // pointLane's tests: r² in [min_sq, FLT_MAX] and above 0, the height finite (z − z is 0).
    const __m128 ok =
        _mm_and_ps(_mm_and_ps(_mm_cmpge_ps(r_sq, min_sq), _mm_cmpgt_ps(r_sq, zero)),
                   _mm_and_ps(_mm_cmple_ps(r_sq, float_max), _mm_cmpeq_ps(_mm_sub_ps(z, z), zero)));
    const __m128 r = _mm_sqrt_ps(r_sq);
    const __m128i az = azimuthLanes(select(ok, dx, one), _mm_and_ps(ok, dy));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(out.azimuth + i),
                     _mm_or_si128(az, _mm_xor_si128(_mm_castps_si128(ok), _mm_set1_epi32(-1))));
    const __m128 range = _mm_and_ps(ok, _mm_min_ps(_mm_mul_ps(r, range_scale), last));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(out.range + i), _mm_cvttps_epi32(range));
    _mm_storeu_ps(out.value + i, _mm_div_ps(_mm_sub_ps(z, oz), r));
    // ceil then clamp to 0 … 255 as clamp then ceil through the integer (the same code; a NaN
    // height, whose slope is NaN and never stored, becomes 0).
    const __m128 steps =
        _mm_min_ps(_mm_max_ps(_mm_mul_ps(_mm_sub_ps(z, base), step_scale), zero), top);
    const __m128i whole = _mm_cvttps_epi32(steps);
    const __m128i up = _mm_castps_si128(_mm_cmplt_ps(_mm_cvtepi32_ps(whole), steps));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(out.code + i), _mm_sub_epi32(whole, up));
  }
  for (; i < count; ++i) pointLane(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2], f, out, i);
}

inline void cellBlock(const float* column_dy, int count, float dx_row, const RayShadowsFrame& f,
                      Lanes& out) {
  const __m128 dx = _mm_set1_ps(dx_row), zero = _mm_setzero_ps(), one = _mm_set1_ps(1.f),
               last = _mm_set1_ps(f.last), range_scale = _mm_set1_ps(1.f / f.range_bin);
  const __m128 dx_sq = _mm_mul_ps(dx, dx);
  int i = 0;
  for (; i + 4 <= count; i += 4) {
    const __m128 dy = _mm_loadu_ps(column_dy + i);
    const __m128 d = _mm_sqrt_ps(_mm_add_ps(dx_sq, _mm_mul_ps(dy, dy)));
    const __m128 ok = _mm_cmpgt_ps(d, zero);
    _mm_storeu_ps(out.value + i, d);
    const __m128i az = azimuthLanes(select(ok, dx, one), _mm_and_ps(ok, dy));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(out.azimuth + i),
                     _mm_or_si128(az, _mm_xor_si128(_mm_castps_si128(ok), _mm_set1_epi32(-1))));
    const __m128 range =
        _mm_and_ps(ok, _mm_min_ps(_mm_add_ps(_mm_mul_ps(d, range_scale), one), last));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(out.range + i), _mm_cvttps_epi32(range));
  }
  for (; i < count; ++i) cellLane(dx_row, column_dy[i], f, out, i);
}
#else
inline void pointBlock(const float* xyz, int count, const RayShadowsFrame& f, Lanes& out) {
  for (int i = 0; i < count; ++i) pointLane(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2], f, out, i);
}

inline void cellBlock(const float* column_dy, int count, float dx_row, const RayShadowsFrame& f,
                      Lanes& out) {
  for (int i = 0; i < count; ++i) cellLane(dx_row, column_dy[i], f, out, i);
}
#endif
}  // namespace

RayShadows::RayShadows(int cells, double grid_length, const SegmentationConfig& seg)
    : n_(cells),
      // The grid's farthest cell centre is half its diagonal away; its look-up bin is the one
      // beyond its own, and the last bin gathers every point farther out.
      bins_(static_cast<int>(std::ceil(0.5 * std::sqrt(2.0) * grid_length / kRangeBin)) + 2),
      ray_slope_(static_cast<float>(seg.terrain_shadow_ray_slope)),
      depth_m_(static_cast<float>(seg.terrain_shadow_depth_m)),
      over_m_(static_cast<float>(seg.terrain_shadow_over_m)) {
  const std::size_t bins = static_cast<std::size_t>(kAzimuths) * static_cast<std::size_t>(bins_);
  if (enabled()) {
    slope_.assign(bins, kFloatMax);
    far_code_.assign(bins, 0);
  }
  cells_.assign(static_cast<std::size_t>(n_) * static_cast<std::size_t>(n_), kNoShadow);
  column_dy_.assign(static_cast<std::size_t>(n_), 0.f);
}

// The pseudo-angle of (dx, dy) in [0, 4) (a quarter per quadrant, dy / (|dx| + |dy|) in it),
// as one of kAzimuths bins. Monotonic in the angle: each bin is a wedge, narrower along the axes.
int RayShadows::azimuthOf(float dx, float dy) {
  const float ax = std::fabs(dx), ay = std::fabs(dy);
  const float p = ay / (ax + ay);
  float a;
  if (dx >= 0.f) {
    a = dy >= 0.f ? p : 4.f - p;
  } else {
    a = dy >= 0.f ? 2.f - p : 2.f + p;
  }
  const int bin = static_cast<int>(a * (kAzimuths / 4));
  return std::min(bin, kAzimuths - 1);
}

void RayShadows::cast(const std::vector<Eigen::Vector3f>& points, const Eigen::Vector3d& origin,
                      const SlidingGrid& grid, const float* low, double min_distance) {
  if (!enabled()) return;
  // In floats relative to the sensor (a map coordinate's float already rounds so).
  const float ox = static_cast<float>(origin.x()), oy = static_cast<float>(origin.y()),
              oz = static_cast<float>(origin.z());
  const float min_sq = static_cast<float>(min_distance * min_distance);
  const float last = static_cast<float>(bins_ - 1);
  std::fill(slope_.begin(), slope_.end(), kFloatMax);
  float* const slopes = slope_.data();
  std::uint8_t* const far_codes = far_code_.data();
  base_ = oz - kBelow;
  const float base = base_;
  const RayShadowsFrame frame{ox, oy, oz, min_sq, last, base, kRangeBin, bins_};
  // The least slope per bin, the first point of the scan's order on a tie (selects, not a
  // branch: which point is lower in its bin is a coin toss for the branch predictor). Each block's
  // arithmetic on lanes, its scatter one point at a time in the scan's order.
  const float* const xyz = points.empty() ? nullptr : points.data()->data();
  const int count = static_cast<int>(points.size());
  Lanes lanes;
  for (int i0 = 0; i0 < count; i0 += kBlock) {
    const int m = std::min(kBlock, count - i0);
    pointBlock(xyz + 3 * static_cast<std::size_t>(i0), m, frame, lanes);
    for (int i = 0; i < m; ++i) {
      if (lanes.azimuth[i] < 0) continue;
      const std::size_t at =
          static_cast<std::size_t>(lanes.azimuth[i]) * static_cast<std::size_t>(bins_) +
          static_cast<std::size_t>(lanes.range[i]);
      const float t = lanes.value[i];
      const float was = slopes[at];
      const bool lower = t < was;
      slopes[at] = lower ? t : was;
      far_codes[at] = lower ? static_cast<std::uint8_t>(lanes.code[i]) : far_codes[at];
    }
  }
  for (int a = 0; a < kAzimuths; ++a) {
    float* slope = slope_.data() + static_cast<std::size_t>(a) * static_cast<std::size_t>(bins_);
    std::uint8_t* far_code =
        far_code_.data() + static_cast<std::size_t>(a) * static_cast<std::size_t>(bins_);
    for (int b = bins_ - 2; b >= 0; --b) {
      if (slope[b + 1] < slope[b]) slope[b] = slope[b + 1], far_code[b] = far_code[b + 1];
    }
  }
  // Cell centres relative to the sensor: x by the row, y by the column (SlidingGrid::cellCentre).
  const Eigen::Vector2d corner = grid.cellCentre(0, 0);
  const double res = grid.resolution();
  for (int c = 0; c < n_; ++c)
    column_dy_[static_cast<std::size_t>(c)] = static_cast<float>(corner.y() - c * res - origin.y());
  for (int r = 0; r < n_; ++r) {
    std::uint16_t* row = cells_.data() + static_cast<std::size_t>(r) * static_cast<std::size_t>(n_);
    const float* low_row = low + static_cast<std::size_t>(r) * static_cast<std::size_t>(n_);
    const float dx = static_cast<float>(corner.x() - r * res - origin.x());
    for (int c0 = 0; c0 < n_; c0 += kBlock) {
      const int m = std::min(kBlock, n_ - c0);
      cellBlock(column_dy_.data() + c0, m, dx, frame, lanes);
      for (int i = 0; i < m; ++i) {
        const int c = c0 + i;
        row[c] = kNoShadow;
        // The reach reads shadows in unseen cells only.
        if (low_row[c] != kFloatMax || lanes.azimuth[i] < 0) continue;
        const std::size_t at =
            static_cast<std::size_t>(lanes.azimuth[i]) * static_cast<std::size_t>(bins_) +
            static_cast<std::size_t>(lanes.range[i]);
        const float d = lanes.value[i];
        const float t = slope_[at];
        if (!(t < kFloatMax) || !(t > -ray_slope_)) continue;
        const float over = oz + d * t;
        const std::uint8_t far_code = far_code_[at];
        const float far = base + static_cast<float>(far_code) * kStep;
        if (far_code == 255 || !(over - far > depth_m_)) continue;
        // The ray's code rounded down and the far ground's up: the decoded shadow is never wider
        // than the measured one (a lower ray, higher ground). Out of range the cell is no shadow
        // (its ray below code 0, its ground at 255 or above) or the ray clamped the same safe way.
        const float over_steps = std::floor((over - base) * (1.f / kStep));
        if (over_steps < 0.f) continue;
        const auto over_code = static_cast<std::uint16_t>(std::min(over_steps, 255.f));
        row[c] = static_cast<std::uint16_t>((over_code << 8) | far_code);
      }
    }
  }
}

std::size_t RayShadows::memoryBytes() const {
  return slope_.capacity() * sizeof(float) + far_code_.capacity() * sizeof(std::uint8_t) +
         cells_.capacity() * sizeof(std::uint16_t) + column_dy_.capacity() * sizeof(float);
}

}  // namespace terragrid
