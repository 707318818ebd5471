// The terragrid mode's per-touched-cell step on eight lanes (GroundSegmenter::rasterize chooses
// it on a CPU with AVX-512). This file alone is compiled for AVX-512 (core/CMakeLists.txt). The
// same IEEE operations per cell as the scalar loop and TerrainPatchFit::fitCell (no FMA: built
// with -ffp-contract=off; the square root and the divisions correctly rounded on both), so the
// same floats: the four divisions and the square root of eight cells at once instead of one.
#include "avx512_unit.hpp"
#include "cell_fit_lanes.hpp"

namespace terragrid {

#if TERRAGRID_AVX512_UNIT
namespace {

constexpr int kRecordFloats = 12;  // a PlaneCellStats record
constexpr int kMomentsAt = 4;      // its moments and max_z: 8 floats from here
constexpr int kAhead = 16;         // how many cells ahead the records are fetched

// Eight rows of eight floats to eight columns: out[f] lane j = rows[j] lane f.
inline void transpose8(const __m256* rows, __m256* out) {
  const __m256 t0 = _mm256_unpacklo_ps(rows[0], rows[1]), t1 = _mm256_unpackhi_ps(rows[0], rows[1]);
  const __m256 t2 = _mm256_unpacklo_ps(rows[2], rows[3]), t3 = _mm256_unpackhi_ps(rows[2], rows[3]);
  const __m256 t4 = _mm256_unpacklo_ps(rows[4], rows[5]), t5 = _mm256_unpackhi_ps(rows[4], rows[5]);
  const __m256 t6 = _mm256_unpacklo_ps(rows[6], rows[7]), t7 = _mm256_unpackhi_ps(rows[6], rows[7]);
  const __m256 u0 = _mm256_shuffle_ps(t0, t2, 0x44), u1 = _mm256_shuffle_ps(t0, t2, 0xEE);
  const __m256 u2 = _mm256_shuffle_ps(t1, t3, 0x44), u3 = _mm256_shuffle_ps(t1, t3, 0xEE);
  const __m256 u4 = _mm256_shuffle_ps(t4, t6, 0x44), u5 = _mm256_shuffle_ps(t4, t6, 0xEE);
  const __m256 u6 = _mm256_shuffle_ps(t5, t7, 0x44), u7 = _mm256_shuffle_ps(t5, t7, 0xEE);
  out[0] = _mm256_permute2f128_ps(u0, u4, 0x20);
  out[1] = _mm256_permute2f128_ps(u1, u5, 0x20);
  out[2] = _mm256_permute2f128_ps(u2, u6, 0x20);
  out[3] = _mm256_permute2f128_ps(u3, u7, 0x20);
  out[4] = _mm256_permute2f128_ps(u0, u4, 0x31);
  out[5] = _mm256_permute2f128_ps(u1, u5, 0x31);
  out[6] = _mm256_permute2f128_ps(u2, u6, 0x31);
  out[7] = _mm256_permute2f128_ps(u3, u7, 0x31);
}

// (a < b) ? b : a, std::max's rule (b where a is less, a otherwise, also for NaN).
inline __m256 maxOf(__m256 a, __m256 b) {
  return _mm256_mask_blend_ps(_mm256_cmp_ps_mask(a, b, _CMP_LT_OQ), a, b);
}

}  // namespace
#endif

std::size_t wideFitCells(const CellFitLanes& in, std::size_t lo, std::size_t hi) {
#if TERRAGRID_AVX512_UNIT
  const __m256 zero = _mm256_setzero_ps(), two = _mm256_set1_ps(2.f), three = _mm256_set1_ps(3.f);
  const __m256 one = _mm256_set1_ps(1.f);
  const __m256 oz = _mm256_set1_ps(in.origin_z), overhang = _mm256_set1_ps(in.overhang_layers),
               object_variance = _mm256_set1_ps(in.object_variance),
               float_min = _mm256_set1_ps(in.float_min), ridge = _mm256_set1_ps(in.ridge),
               low_sigmas = _mm256_set1_ps(in.low_sigmas), steep_sq = _mm256_set1_ps(in.steep_sq),
               steep_variance = _mm256_set1_ps(in.steep_variance),
               no_plane = _mm256_set1_ps(-in.planeless);
  float* const records = in.records;
  std::size_t t = lo;
  for (; t + 8 <= hi; t += 8) {
    // The records of the cells two groups ahead, and their outputs' lines.
    if (t + kAhead + 8 <= hi) {
      for (int j = 0; j < 8; ++j) {
        const auto a = static_cast<std::size_t>(in.touched[t + kAhead + j]);
        const float* r = records + a * kRecordFloats;
        __builtin_prefetch(r);
        __builtin_prefetch(r + kRecordFloats - 1);
        __builtin_prefetch(in.count + a, 1);
        __builtin_prefetch(in.variance + a, 1);
        __builtin_prefetch(in.patch_var + a, 1);
        __builtin_prefetch(in.patch_min + a, 1);
        __builtin_prefetch(in.patch_low + a, 1);
      }
    }
    std::size_t cell[8];
    float* r[8];
    for (int j = 0; j < 8; ++j) {
      cell[j] = static_cast<std::size_t>(in.touched[t + static_cast<std::size_t>(j)]);
      r[j] = records + cell[j] * kRecordFloats;
    }
    // The moments and the highest point, one vector a record, turned into one vector a moment.
    __m256 rows[8], m[8];
    for (int j = 0; j < 8; ++j) rows[j] = _mm256_loadu_ps(r[j] + kMomentsAt);
    transpose8(rows, m);
    const __m256 sx = m[0], sy = m[1], sxx = m[2], syy = m[3], sxy = m[4], syz = m[5], sxz = m[6],
                 max_z = m[7];
    // The statistics (count, mean, m2, min_z), cells j and j + 4 in the two halves.
    __m256 p[4];
    for (int j = 0; j < 4; ++j) {
      p[j] = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(r[j])),
                                  _mm_loadu_ps(r[j + 4]), 1);
    }
    const __m256 q0 = _mm256_unpacklo_ps(p[0], p[1]), q1 = _mm256_unpackhi_ps(p[0], p[1]);
    const __m256 q2 = _mm256_unpacklo_ps(p[2], p[3]), q3 = _mm256_unpackhi_ps(p[2], p[3]);
    const __m256 count = _mm256_shuffle_ps(q0, q2, 0x44), mean = _mm256_shuffle_ps(q0, q2, 0xEE);
    const __m256 m2 = _mm256_shuffle_ps(q1, q3, 0x44), min_z = _mm256_shuffle_ps(q1, q3, 0xEE);

    // The touched loop: the variance and the wall flag.
    const __m256 variance = _mm256_div_ps(m2, _mm256_add_ps(count, float_min));
    const __m256 below = _mm256_sub_ps(mean, _mm256_sub_ps(min_z, oz));
    const __m256 above = _mm256_sub_ps(_mm256_sub_ps(max_z, oz), mean);
    const __mmask8 layered = _mm256_cmp_ps_mask(_mm256_mul_ps(below, above),
                                                _mm256_mul_ps(overhang, variance), _CMP_LT_OQ);
    const __mmask8 wall =
        static_cast<__mmask8>(~layered & _mm256_cmp_ps_mask(variance, object_variance, _CMP_GT_OQ));

    // TerrainPatchFit::fitCell.
    const __m256 inv = _mm256_div_ps(one, count);
    const __m256 mx = _mm256_mul_ps(sx, inv), my = _mm256_mul_ps(sy, inv), mz = mean;
    const __m256 czz = variance;
    const __m256 cxx =
        _mm256_add_ps(_mm256_sub_ps(_mm256_mul_ps(sxx, inv), _mm256_mul_ps(mx, mx)), ridge);
    const __m256 cyy =
        _mm256_add_ps(_mm256_sub_ps(_mm256_mul_ps(syy, inv), _mm256_mul_ps(my, my)), ridge);
    const __m256 cxy = _mm256_sub_ps(_mm256_mul_ps(sxy, inv), _mm256_mul_ps(mx, my));
    const __m256 cxz = _mm256_sub_ps(_mm256_mul_ps(sxz, inv), _mm256_mul_ps(mx, mz));
    const __m256 cyz = _mm256_sub_ps(_mm256_mul_ps(syz, inv), _mm256_mul_ps(my, mz));
    const __m256 det = _mm256_sub_ps(_mm256_mul_ps(cxx, cyy), _mm256_mul_ps(cxy, cxy));
    const __m256 b =
        _mm256_div_ps(_mm256_sub_ps(_mm256_mul_ps(cyy, cxz), _mm256_mul_ps(cxy, cyz)), det);
    const __m256 g =
        _mm256_div_ps(_mm256_sub_ps(_mm256_mul_ps(cxx, cyz), _mm256_mul_ps(cxy, cxz)), det);
    const __m256 fit =
        _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(_mm256_mul_ps(b, b), _mm256_sub_ps(cxx, ridge)),
                                    _mm256_mul_ps(_mm256_mul_ps(_mm256_mul_ps(two, b), g), cxy)),
                      _mm256_mul_ps(_mm256_mul_ps(g, g), _mm256_sub_ps(cyy, ridge)));
    const __m256 residual = _mm256_add_ps(
        _mm256_sub_ps(
            czz, _mm256_mul_ps(two, _mm256_add_ps(_mm256_mul_ps(b, cxz), _mm256_mul_ps(g, cyz)))),
        fit);
    __m256 var = maxOf(residual, zero);
    const __mmask8 steep = _mm256_cmp_ps_mask(
        _mm256_add_ps(_mm256_mul_ps(b, b), _mm256_mul_ps(g, g)), steep_sq, _CMP_GT_OQ);
    var = _mm256_mask_blend_ps(steep, var, steep_variance);
    const __m256 plane =
        _mm256_sub_ps(_mm256_sub_ps(_mm256_sub_ps(_mm256_add_ps(oz, mz), _mm256_mul_ps(b, mx)),
                                    _mm256_mul_ps(g, my)),
                      _mm256_mul_ps(low_sigmas, _mm256_sqrt_ps(var)));
    const __mmask8 fitted = _mm256_cmp_ps_mask(count, three, _CMP_GE_OQ);
    var = _mm256_mask_blend_ps(fitted, czz, var);
    const __m256 plane_low = _mm256_mask_blend_ps(fitted, no_plane, plane);
    const __m256 low = maxOf(min_z, plane_low);

    alignas(32) float out[5][8];
    _mm256_store_ps(out[0], count);
    _mm256_store_ps(out[1], variance);
    _mm256_store_ps(out[2], _mm256_mul_ps(count, var));
    _mm256_store_ps(out[3], _mm256_mul_ps(count, low));
    _mm256_store_ps(out[4], low);
    for (int j = 0; j < 8; ++j) {
      const std::size_t k = cell[j];
      in.count[k] = out[0][j];
      in.variance[k] = out[1][j];
      in.wall[k] = static_cast<std::uint8_t>((wall >> j) & 1);
      in.patch_var[k] = out[2][j];
      in.patch_min[k] = out[3][j];
      in.patch_low[k] = out[4][j];
      _mm256_mask_storeu_ps(r[j] + kMomentsAt, 0x7F, zero);  // the moments, not max_z
    }
  }
  return t;
#else
  (void)in, (void)hi;
  return lo;
#endif
}

}  // namespace terragrid
