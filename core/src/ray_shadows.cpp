#include "ray_shadows.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "terragrid/sliding_grid.hpp"
#include "thread_pool.hpp"
#include "wide_lanes.hpp"

namespace terragrid {

namespace {
constexpr float kFloatMax = std::numeric_limits<float>::max();
// Cells per block of the lanes' stack buffers.
constexpr int kBlock = 64;
// Cells per run of a row that the look-up skips when none of them can be a shadow (cast; measured
// on KITTI, the look-up's shortest time: runs of 8 / 16 / 32 / 64 cells 0.33 / 0.19 / 0.16 /
// 0.15 ms against 0.27 ms without runs).
constexpr std::size_t kRunCells = 64;
constexpr int kRun = static_cast<int>(kRunCells);

// A block's per-cell results: the azimuth bin (−1: the sensor's own cell centre), the cell's own
// range bin (cellLane alone: the table's cells), the range bin its look-up reads (the one beyond
// its own) and the distance; then the look-up's slope and far ground code, and the cell's codes.
struct Lanes {
  int azimuth[kBlock];
  int own[kBlock];
  int beyond[kBlock];
  float distance[kBlock];
  float slope[kBlock];
  int far_code[kBlock];
  int codes[kBlock];
};

// What a cast's look-ups compare with.
struct ShadowTest {
  float oz, base, ray_slope, depth;
};

// An unseen cell's codes from the lowest ray beyond it (its slope t and far ground code f) at its
// distance d (RayShadows::cast).
inline int shadowOf(float d, float t, int f, const ShadowTest& s) {
  if (!(t < kFloatMax) || !(t > -s.ray_slope)) return RayShadows::kNoShadow;
  const float over = s.oz + d * t;
  const float far = s.base + static_cast<float>(f) * RayShadows::kStep;
  if (f == 255 || !(over - far > s.depth)) return RayShadows::kNoShadow;
  // The ray's code rounded down and the far ground's up: the decoded shadow is never wider than
  // the measured one (a lower ray, higher ground). Out of range the cell is no shadow (its ray
  // below code 0, its ground at 255 or above) or the ray clamped the same safe way.
  const float over_steps = std::floor((over - s.base) * (1.f / RayShadows::kStep));
  if (over_steps < 0.f) return RayShadows::kNoShadow;
  return static_cast<int>(std::min(over_steps, 255.f)) << 8 | f;
}

// One cell, one at a time (the block's tail, and the whole block without SSE2).
inline void cellLane(float dx, float dy, const RayShadowsFrame& f, Lanes& out, int i) {
  const float d = std::sqrt(dx * dx + dy * dy);
  out.distance[i] = d;
  out.azimuth[i] = -1;
  if (!(d > 0.f)) return;
  out.azimuth[i] = RayShadows::azimuthOf(dx, dy);
  out.own[i] = static_cast<int>(std::min(d * (1.f / f.range_bin), f.last));
  out.beyond[i] = static_cast<int>(std::min(d * (1.f / f.range_bin) + 1.f, f.last));
}

#if defined(__SSE2__)
// The same IEEE operations as cellLane, four lanes at a time (SSE2 is the baseline x86-64's: no
// dispatch, no FMA), so the same bits. The sensor's own cell centre (d = 0) computes on (1, 0)
// and is marked −1 before any of its values is used.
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
    _mm_storeu_ps(out.distance + i, d);
    const __m128i az = azimuthLanes(select(ok, dx, one), _mm_and_ps(ok, dy));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(out.azimuth + i),
                     _mm_or_si128(az, _mm_xor_si128(_mm_castps_si128(ok), _mm_set1_epi32(-1))));
    const __m128 range =
        _mm_and_ps(ok, _mm_min_ps(_mm_add_ps(_mm_mul_ps(d, range_scale), one), last));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(out.beyond + i), _mm_cvttps_epi32(range));
  }
  for (; i < count; ++i) cellLane(dx_row, column_dy[i], f, out, i);
}

// shadowOf on lanes for the block's cells whose low point is float max (the others: kNoShadow),
// out.slope and out.far_code gathered: the same IEEE operations, the floor of a non-negative
// value as its truncation (a negative one is no shadow).
inline void shadowBlock(const float* low, int count, const ShadowTest& s, Lanes& out) {
  const __m128 float_max = _mm_set1_ps(kFloatMax), ray_slope = _mm_set1_ps(-s.ray_slope),
               oz = _mm_set1_ps(s.oz), base = _mm_set1_ps(s.base),
               step = _mm_set1_ps(RayShadows::kStep), depth = _mm_set1_ps(s.depth),
               step_scale = _mm_set1_ps(1.f / RayShadows::kStep), zero = _mm_setzero_ps(),
               top = _mm_set1_ps(255.f);
  const __m128i none = _mm_set1_epi32(RayShadows::kNoShadow), top_code = _mm_set1_epi32(255);
  int i = 0;
  for (; i + 4 <= count; i += 4) {
    const __m128 d = _mm_loadu_ps(out.distance + i), t = _mm_loadu_ps(out.slope + i);
    const __m128i f = _mm_loadu_si128(reinterpret_cast<const __m128i*>(out.far_code + i));
    const __m128 over = _mm_add_ps(oz, _mm_mul_ps(d, t));
    const __m128 far = _mm_add_ps(base, _mm_mul_ps(_mm_cvtepi32_ps(f), step));
    const __m128 steps = _mm_mul_ps(_mm_sub_ps(over, base), step_scale);
    const __m128 ok = _mm_and_ps(
        _mm_and_ps(_mm_cmpeq_ps(_mm_loadu_ps(low + i), float_max),
                   _mm_and_ps(_mm_cmplt_ps(t, float_max), _mm_cmpgt_ps(t, ray_slope))),
        _mm_and_ps(_mm_cmpgt_ps(_mm_sub_ps(over, far), depth), _mm_cmpge_ps(steps, zero)));
    const __m128i keep = _mm_andnot_si128(_mm_cmpeq_epi32(f, top_code), _mm_castps_si128(ok));
    const __m128i codes =
        _mm_or_si128(_mm_slli_epi32(_mm_cvttps_epi32(_mm_min_ps(steps, top)), 8), f);
    _mm_storeu_si128(reinterpret_cast<__m128i*>(out.codes + i),
                     _mm_or_si128(_mm_and_si128(keep, codes), _mm_andnot_si128(keep, none)));
  }
  for (; i < count; ++i)
    out.codes[i] = low[i] == kFloatMax ? shadowOf(out.distance[i], out.slope[i], out.far_code[i], s)
                                       : RayShadows::kNoShadow;
}
#else
inline void cellBlock(const float* column_dy, int count, float dx_row, const RayShadowsFrame& f,
                      Lanes& out) {
  for (int i = 0; i < count; ++i) cellLane(dx_row, column_dy[i], f, out, i);
}

inline void shadowBlock(const float* low, int count, const ShadowTest& s, Lanes& out) {
  for (int i = 0; i < count; ++i)
    out.codes[i] = low[i] == kFloatMax ? shadowOf(out.distance[i], out.slope[i], out.far_code[i], s)
                                       : RayShadows::kNoShadow;
}
#endif

// Per range bin one bit per group of kGroupAzimuths azimuths: the group holds a bin whose ray may
// shadow a cell that reads it (RayShadows::cast; the look-up skips a run of cells that reads none).
constexpr int kGroupAzimuths = RayShadows::kAzimuths / 32;

// What a bin's candidate test compares with (candidateBits): `depth` is terrain_shadow_depth_m
// less the margin.
struct CandidateTest {
  float oz, base, ray_slope, depth;
};

// One azimuth of candidateBits: grazing, ending on a code below 255, and more than `depth` below
// the ray at some distance in [d_lo, d_hi] (over = oz + d · t is linear in d, so its largest
// value is at an end). A cell reading a bin that is none is no shadow (shadowOf).
inline bool candidateAt(float t, int f, float d_lo, float d_hi, const CandidateTest& c) {
  const float over = c.oz + std::max(d_lo * t, d_hi * t);
  const float far = c.base + static_cast<float>(f) * RayShadows::kStep;
  return t < kFloatMax && t > -c.ray_slope && f != 255 && over - far > c.depth;
}

// suffixBin one azimuth at a time: the lower of the bin's and the beyond's slope, and the far code
// that comes with it.
inline void suffixBinScalar(float* slope, std::uint8_t* far_code, int a_lo, int a_hi) {
  const float* const beyond = slope + RayShadows::kAzimuths;
  const std::uint8_t* const far_beyond = far_code + RayShadows::kAzimuths;
  for (int a = a_lo; a < a_hi; ++a) {
    const bool lower = beyond[a] < slope[a];
    far_code[a] = lower ? far_beyond[a] : far_code[a];
    slope[a] = lower ? beyond[a] : slope[a];
  }
}

#if defined(__SSE2__)
// A range bin's azimuths [a_lo, a_hi) after the bin beyond it (kAzimuths further in the table):
// the lower slope, and the far code that comes with it (the beyond's where it is lower), sixteen
// azimuths at a time: min(beyond, slope) is `beyond < slope ? beyond : slope`, the same float.
inline void suffixBin(float* slope, std::uint8_t* far_code, int a_lo, int a_hi) {
  const float* const beyond = slope + RayShadows::kAzimuths;
  const std::uint8_t* const far_beyond = far_code + RayShadows::kAzimuths;
  int a = a_lo;
  for (; a + 16 <= a_hi; a += 16) {
    __m128i lower[4];
    for (int i = 0; i < 4; ++i) {
      const __m128 s = _mm_loadu_ps(slope + a + 4 * i), b = _mm_loadu_ps(beyond + a + 4 * i);
      lower[i] = _mm_castps_si128(_mm_cmplt_ps(b, s));
      _mm_storeu_ps(slope + a + 4 * i, _mm_min_ps(b, s));
    }
    // The lanes' masks (0 or −1) as sixteen bytes, by signed saturation.
    const __m128i mask =
        _mm_packs_epi16(_mm_packs_epi32(lower[0], lower[1]), _mm_packs_epi32(lower[2], lower[3]));
    const __m128i own = _mm_loadu_si128(reinterpret_cast<const __m128i*>(far_code + a));
    const __m128i far = _mm_loadu_si128(reinterpret_cast<const __m128i*>(far_beyond + a));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(far_code + a),
                     _mm_or_si128(_mm_and_si128(mask, far), _mm_andnot_si128(mask, own)));
  }
  suffixBinScalar(slope, far_code, a, a_hi);
}

// The candidate bits of a range bin's azimuths [a_lo, a_hi) (whole groups), candidateAt on four
// lanes with the same IEEE operations: std::max(x, y) is `x < y ? y : x`, _mm_max_ps(y, x).
inline std::uint32_t candidateBits(const float* slope, const std::uint8_t* far_code, int a_lo,
                                   int a_hi, float d_lo, float d_hi, const CandidateTest& c) {
  const __m128 lo = _mm_set1_ps(d_lo), hi = _mm_set1_ps(d_hi), oz = _mm_set1_ps(c.oz),
               base = _mm_set1_ps(c.base), step = _mm_set1_ps(RayShadows::kStep),
               float_max = _mm_set1_ps(kFloatMax), grazing = _mm_set1_ps(-c.ray_slope),
               depth = _mm_set1_ps(c.depth);
  const __m128i zero = _mm_setzero_si128(), top = _mm_set1_epi32(255);
  std::uint32_t bits = 0;
  static_assert(kGroupAzimuths == 8, "a group is two vectors of four azimuths");
  for (int a = a_lo; a < a_hi; a += kGroupAzimuths) {
    const __m128i bytes =
        _mm_unpacklo_epi8(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(far_code + a)), zero);
    const __m128i codes[2] = {_mm_unpacklo_epi16(bytes, zero), _mm_unpackhi_epi16(bytes, zero)};
    __m128 may = _mm_setzero_ps();
    for (int h = 0; h < 2; ++h) {
      const __m128 t = _mm_loadu_ps(slope + a + 4 * h);
      const __m128 over = _mm_add_ps(oz, _mm_max_ps(_mm_mul_ps(hi, t), _mm_mul_ps(lo, t)));
      const __m128 far = _mm_add_ps(base, _mm_mul_ps(_mm_cvtepi32_ps(codes[h]), step));
      const __m128 ok = _mm_and_ps(_mm_and_ps(_mm_cmplt_ps(t, float_max), _mm_cmpgt_ps(t, grazing)),
                                   _mm_cmpgt_ps(_mm_sub_ps(over, far), depth));
      may = _mm_or_ps(may, _mm_andnot_ps(_mm_castsi128_ps(_mm_cmpeq_epi32(codes[h], top)), ok));
    }
    bits |= static_cast<std::uint32_t>(_mm_movemask_ps(may) != 0) << (a / kGroupAzimuths);
  }
  return bits;
}
#else
inline void suffixBin(float* slope, std::uint8_t* far_code, int a_lo, int a_hi) {
  suffixBinScalar(slope, far_code, a_lo, a_hi);
}

inline std::uint32_t candidateBits(const float* slope, const std::uint8_t* far_code, int a_lo,
                                   int a_hi, float d_lo, float d_hi, const CandidateTest& c) {
  std::uint32_t bits = 0;
  for (int a = a_lo; a < a_hi; ++a) {
    const bool may = candidateAt(slope[a], far_code[a], d_lo, d_hi, c);
    bits |= static_cast<std::uint32_t>(may) << (a / kGroupAzimuths);
  }
  return bits;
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
    candidates_.assign(2 * static_cast<std::size_t>(bins_), 0);
  }
  cells_.assign(static_cast<std::size_t>(n_) * static_cast<std::size_t>(n_), kNoShadow);
  column_dy_.assign(static_cast<std::size_t>(n_), 0.f);
  run_ends_.assign(2 * ((static_cast<std::size_t>(n_) + kRunCells - 1) / kRunCells), 0.f);
  if (enabled()) deferred_.assign(2 * static_cast<std::size_t>(n_), 0);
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

void RayShadows::cast(ThreadPool& pool, int tasks, const Eigen::Vector3d& origin,
                      const SlidingGrid& grid, const float* low,
                      const std::vector<std::vector<int>>& touched,
                      const std::vector<std::size_t>& touched_count, double min_distance) {
  if (!enabled()) return;
  // Heights in floats relative to the sensor's.
  const float oz = static_cast<float>(origin.z());
  const float min_d = static_cast<float>(min_distance);
  const float last = static_cast<float>(bins_ - 1);
  std::fill(slope_.begin(), slope_.end(), kFloatMax);
  float* const slopes = slope_.data();
  std::uint8_t* const far_codes = far_code_.data();
  base_ = oz - kBelow;
  const float base = base_;
  const RayShadowsFrame frame{last, kRangeBin};
  // Cell centres relative to the sensor: x by the row, y by the column (SlidingGrid::cellCentre).
  const Eigen::Vector2d corner = grid.cellCentre(0, 0);
  const double res = grid.resolution();
  for (int c = 0; c < n_; ++c)
    column_dy_[static_cast<std::size_t>(c)] = static_cast<float>(corner.y() - c * res - origin.y());
  // Each run's first and last cell's dy (the look-up's runs, below).
  for (std::size_t j = 0; 2 * j < run_ends_.size(); ++j) {
    run_ends_[2 * j] = column_dy_[j * kRunCells];
    run_ends_[2 * j + 1] = column_dy_[std::min((j + 1) * kRunCells, column_dy_.size()) - 1];
  }
  const std::size_t n = static_cast<std::size_t>(n_);
  auto rowDx = [&](int r) { return static_cast<float>(corner.x() - r * res - origin.x()); };
  // The table: per bin the least slope of a seen cell's low point from the sensor, at the cell's
  // centre, the lower far ground on a tie (so the order of the touched cells, which depends on
  // the thread count, does not matter); cells nearer than `min_distance` (no point is taken
  // there) and a low point that is not finite left out. A seen cell is a touched one: every other
  // cell's low point is float max.
  const bool wide = cpuHasWideLanes();
  // Cells into the table: those of bins [own_lo, own_hi) where `inside`, else those of the bins
  // outside it (own_lo == own_hi, !inside: every cell); a cell of another bin is deferred
  // (appended to `deferred` while it has room, counted in `deferred_count` in any case).
  struct Own {
    int lo = 0, hi = 0;
    bool inside = false;
    int* deferred = nullptr;
    std::size_t capacity = 0;
    std::size_t* count = nullptr;
  };
  auto addCells = [&](const int* cells, std::size_t count, const Own& own) {
    // Sixteen cells at a time where the CPU has AVX-512 (ray_shadows_wide.cpp: the same table).
    RayShadowTable part{
        low,      cells,           count, n_,   corner.x(), res,   origin.x(), column_dy_.data(),
        last,     1.f / kRangeBin, oz,    base, min_d,      kStep, kAzimuths,  slopes,
        far_codes};
    part.own_lo = own.lo, part.own_hi = own.hi, part.inside = own.inside;
    part.deferred = own.deferred, part.deferred_capacity = own.capacity;
    part.deferred_count = own.count;
    if (wide && wideShadowTable(part)) return;
    Lanes lanes;
    for (std::size_t j = 0; j < count; ++j) {
      const std::size_t k = static_cast<std::size_t>(cells[j]);
      const float z = low[k];
      if (z == kFloatMax || !(z - z == 0.f)) continue;
      const int r = static_cast<int>(k / n), c = static_cast<int>(k % n);
      cellLane(rowDx(r), column_dy_[static_cast<std::size_t>(c)], frame, lanes, 0);
      const float d = lanes.distance[0];
      if (lanes.azimuth[0] < 0 || !(d >= min_d)) continue;
      if ((lanes.azimuth[0] >= own.lo && lanes.azimuth[0] < own.hi) != own.inside) {
        const std::size_t at = (*own.count)++;
        if (at < own.capacity) own.deferred[at] = cells[j];
        continue;
      }
      const std::size_t at =
          static_cast<std::size_t>(lanes.own[0]) * static_cast<std::size_t>(kAzimuths) +
          static_cast<std::size_t>(lanes.azimuth[0]);
      const float t = (z - oz) / d;
      const float steps = std::ceil((z - base) * (1.f / kStep));
      const auto code = static_cast<std::uint8_t>(std::clamp(steps, 0.f, 255.f));
      if (t < slopes[at] || (t == slopes[at] && code < far_codes[at])) {
        slopes[at] = t;
        far_codes[at] = code;
      }
    }
  };
  const bool two_halves = tasks == 2 && touched_count.size() == 2 && deferred_.size() >= 2 * n;
  if (two_halves) {
    // Two threads: the bands' cells (rows above and below the grid's middle: the sensor's x
    // lies in the last row of the first) fall almost all into the east or the west half of the
    // azimuths (pseudo-angles [3, 1) and [1, 3)): each half's bins are written by one task, the
    // few cells of the other half's bins (the sensor's row, a bin on the boundary) afterwards.
    // Each entry is the least of its cells' (slope, code), a minimum whatever the order and
    // with a cell counted twice, so the table is the one-thread pass's.
    const int quarter = kAzimuths / 4;
    std::size_t deferred_count[2] = {0, 0};
    const Own halves[2] = {
        {quarter, 3 * quarter, false, deferred_.data(), n, &deferred_count[0]},
        {quarter, 3 * quarter, true, deferred_.data() + n, n, &deferred_count[1]}};
    pool.run(2, [&](int half) {
      addCells(touched[static_cast<std::size_t>(half)].data(),
               touched_count[static_cast<std::size_t>(half)], halves[half]);
    });
    for (int half = 0; half < 2; ++half) {
      if (deferred_count[half] <= n) {
        addCells(halves[half].deferred, deferred_count[half], Own{});
      } else {  // more than fit: the band's cells again (those it wrote are counted twice)
        addCells(touched[static_cast<std::size_t>(half)].data(),
                 touched_count[static_cast<std::size_t>(half)], Own{});
      }
    }
  } else {
    for (std::size_t part = 0; part < touched_count.size(); ++part)
      addCells(touched[part].data(), touched_count[part], Own{});
  }
  // The suffix minimum from far to near, a range bin's azimuths [a_lo, a_hi) at a time
  // (range-major: they are contiguous; suffixBin, on lanes); each azimuth's column of bins is its
  // own. The bins whose ray may shadow a cell that reads them (candidateBits) are marked as each
  // range bin's minimum is final (the last bin's is its own): one pass over the table, not two.
  constexpr float kMargin = 0.01f;
  const CandidateTest candidate{oz, base, ray_slope_, depth_m_ - kMargin};
  auto settleBins = [&](int a_lo, int a_hi, std::uint32_t* words) {
    for (int b = bins_ - 1; b >= 0; --b) {
      float* const slope = slopes + static_cast<std::size_t>(b) * kAzimuths;
      std::uint8_t* const far_code = far_codes + static_cast<std::size_t>(b) * kAzimuths;
      if (b + 1 < bins_) suffixBin(slope, far_code, a_lo, a_hi);
      // The distances of the cells that read bin b (its range bin is the one beyond theirs: d in
      // [b − 1, b), the last bin every cell beyond), a margin wider each way.
      const float d_lo = std::max(static_cast<float>(b) - 1.f - kMargin, 0.f);
      const float d_hi =
          b + 1 < bins_ ? static_cast<float>(b) + kMargin : static_cast<float>(bins_ + 1);
      words[b] |= candidateBits(slope, far_code, a_lo, a_hi, d_lo, d_hi, candidate);
    }
  };
  // The candidates in two halves of words (the look-up ors them): on two threads the east and
  // the west azimuths each by one task, as their table above.
  std::uint32_t* const east = candidates_.data();
  std::uint32_t* const west = east + bins_;
  std::fill(candidates_.begin(), candidates_.end(), 0u);
  if (two_halves) {
    const int quarter = kAzimuths / 4;
    pool.run(2, [&](int half) {
      if (half == 1) {
        settleBins(quarter, 3 * quarter, west);
        return;
      }
      settleBins(0, quarter, east);
      settleBins(3 * quarter, kAzimuths, east);
    });
  } else {
    settleBins(0, kAzimuths, east);
  }
  // The two halves' bits in one word per range bin (the look-up reads `east` alone).
  for (int b = 0; b < bins_; ++b) east[b] |= west[b];
  // Whether range bins [b_lo, b_hi] hold a candidate at an azimuth in [a_lo, a_hi].
  auto anyCandidate = [&](int b_lo, int b_hi, int a_lo, int a_hi) {
    std::uint32_t bits = 0;
    for (int b = b_lo; b <= b_hi; ++b) bits |= east[b];
    const int g_lo = a_lo / kGroupAzimuths, g_hi = a_hi / kGroupAzimuths;
    return (bits & (~std::uint32_t{0} << g_lo) & (~std::uint32_t{0} >> (31 - g_hi))) != 0;
  };
  // A run of kRun cells of a row none of whose cells can read a candidate bin is no shadow. Along
  // the row dx is fixed and dy falls: the distance grows with |dy| and, while dy keeps its sign,
  // the azimuth moves one way, so the bins of a run's cells lie between those of its two end cells
  // (one bin wider each way: a correctly rounded operation is monotonic, but the azimuth's quotient
  // of two rounded values may step back by an ulp at a bin's edge); where dy changes sign within
  // the run, at any azimuth from the distance |dx| on. The ends' bins are the cells' own (cellBlock
  // on lanes, a block of runs at a time); `across` is the bin at the distance |dx|.
  const int runs = (n_ + kRun - 1) / kRun;
  const int last_bin = bins_ - 1;
  auto runMayShadow = [&](float dx, const Lanes& ends, int j, int run, int across) {
    const float dy_first = run_ends_[static_cast<std::size_t>(2 * run)];
    const float dy_last = run_ends_[static_cast<std::size_t>(2 * run + 1)];
    const int a_first = ends.azimuth[2 * j], a_last = ends.azimuth[2 * j + 1];
    const int b_first = a_first < 0 ? 0 : ends.beyond[2 * j];
    const int b_last = a_last < 0 ? 0 : ends.beyond[2 * j + 1];
    const bool one_side =
        (dy_first >= 0.f) == (dy_last >= 0.f) && dx != 0.f && a_first >= 0 && a_last >= 0;
    const int b_lo = std::max((one_side ? std::min(b_first, b_last) : across) - 1, 0);
    const int b_hi = std::min(std::max(b_first, b_last) + 1, last_bin);
    if (!one_side) return anyCandidate(b_lo, b_hi, 0, kAzimuths - 1);
    return anyCandidate(b_lo, b_hi, std::max(std::min(a_first, a_last) - 1, 0),
                        std::min(std::max(a_first, a_last) + 1, kAzimuths - 1));
  };
  // The look-up of the cells of the runs that may shadow, a block of a row at a time: the bins on
  // lanes, the table's slope and far ground gathered one cell at a time (the sensor's own cell
  // centre reads a slope of float max: no ray), the test on lanes. The reach reads shadows in
  // unseen cells only. Rows are independent: split over the pool's tasks, the same bytes.
  const ShadowTest test{oz, base, ray_slope_, depth_m_};
  // Cells [c_lo, c_hi) of row r (dx its cells' x − the sensor's) by the rule.
  auto shadeCells = [&](int r, float dx, int c_lo, int c_hi, Lanes& block) {
    const float* const low_row = low + static_cast<std::size_t>(r) * n;
    std::uint16_t* const row = cells_.data() + static_cast<std::size_t>(r) * n;
    // Sixteen cells at a time where the CPU has AVX-512 (ray_shadows_wide.cpp: the same codes).
    if (wide &&
        wideShadowRow(RayShadowRow{c_hi - c_lo, dx, column_dy_.data() + c_lo, low_row + c_lo,
                                   slopes, far_codes, east, frame.last, 1.f / frame.range_bin, oz,
                                   base, ray_slope_, depth_m_, kStep, kAzimuths, kNoShadow},
                      row + c_lo)) {
      return;
    }
    for (int c0 = c_lo; c0 < c_hi; c0 += kBlock) {
      const int m = std::min(kBlock, c_hi - c0);
      cellBlock(column_dy_.data() + c0, m, dx, frame, block);
      // The table is read for an unseen cell whose bin is a candidate (wideShadowRow's rule: any
      // other cell is no shadow whatever the table holds); the others read slope float max.
      for (int i = 0; i < m; ++i) {
        const int a = block.azimuth[i];
        const bool ray = a >= 0 && low_row[c0 + i] == kFloatMax &&
                         ((east[block.beyond[i]] >> (a / kGroupAzimuths)) & 1u) != 0;
        const std::size_t at =
            ray ? static_cast<std::size_t>(block.beyond[i]) * static_cast<std::size_t>(kAzimuths) +
                      static_cast<std::size_t>(block.azimuth[i])
                : 0;
        block.slope[i] = ray ? slopes[at] : kFloatMax;
        block.far_code[i] = far_codes[at];
      }
      shadowBlock(low_row + c0, m, test, block);
      for (int i = 0; i < m; ++i) row[c0 + i] = static_cast<std::uint16_t>(block.codes[i]);
    }
  };
  // Each row in runs of kRun cells: a run none of whose cells can read a candidate bin is no
  // shadow (its codes kNoShadow, no look-up); the others by the rule, consecutive runs together.
  auto shadeRows = [&](int r_lo, int r_hi) {
    Lanes block, ends;
    constexpr int kRunsPerBlock = kBlock / 2;  // two ends per run
    for (int r = r_lo; r < r_hi; ++r) {
      const float dx = rowDx(r);
      std::uint16_t* const row = cells_.data() + static_cast<std::size_t>(r) * n;
      // The low points of the row after the next are asked for now: the look-up's first test
      // reads them, cold since the statistics (0.5 MB of them, evicted by the cells' records).
      if (r + 2 < r_hi) {
        const float* const ahead = low + static_cast<std::size_t>(r + 2) * n;
        for (std::size_t c = 0; c < n; c += 16) __builtin_prefetch(ahead + c);
      }
      cellLane(dx, 0.f, frame, ends, 0);
      const int across = ends.azimuth[0] < 0 ? 0 : ends.beyond[0];
      int pending = -1;  // the first column of the runs to shade, or −1
      for (int j0 = 0; j0 < runs; j0 += kRunsPerBlock) {
        const int count = std::min(kRunsPerBlock, runs - j0);
        cellBlock(run_ends_.data() + 2 * j0, 2 * count, dx, frame, ends);
        for (int j = 0; j < count; ++j) {
          const int c0 = (j0 + j) * kRun, c1 = std::min(c0 + kRun, n_);
          if (runMayShadow(dx, ends, j, j0 + j, across)) {
            if (pending < 0) pending = c0;
            continue;
          }
          if (pending >= 0) shadeCells(r, dx, pending, c0, block), pending = -1;
          std::fill(row + c0, row + c1, kNoShadow);
        }
      }
      if (pending >= 0) shadeCells(r, dx, pending, n_, block);
    }
  };
  if (tasks <= 1) {
    shadeRows(0, n_);
  } else {
    // Four parts a thread, claimed as the threads come: the rows' work is uneven (the look-ups
    // only where a run may shadow), and with one half of the rows a thread the larger half took
    // 0.15 against 0.08 ms (KITTI, two threads).
    const int parts = 4 * tasks;
    pool.run(parts, [&](int part) {
      shadeRows(static_cast<int>(static_cast<long long>(n_) * part / parts),
                static_cast<int>(static_cast<long long>(n_) * (part + 1) / parts));
    });
  }
}

std::size_t RayShadows::memoryBytes() const {
  return slope_.capacity() * sizeof(float) + far_code_.capacity() * sizeof(std::uint8_t) +
         candidates_.capacity() * sizeof(std::uint32_t) +
         cells_.capacity() * sizeof(std::uint16_t) + column_dy_.capacity() * sizeof(float) +
         run_ends_.capacity() * sizeof(float) + deferred_.capacity() * sizeof(int);
}

}  // namespace terragrid
