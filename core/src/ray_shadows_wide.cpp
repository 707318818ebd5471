// RayShadows::cast's look-up of a row of cells on sixteen lanes (RayShadows::cast chooses it on a
// CPU with AVX-512). This file alone is compiled for AVX-512 (core/CMakeLists.txt). The same IEEE
// operations per cell as the SSE2 lanes and the scalar rule of ray_shadows.cpp (no FMA: built
// with -ffp-contract=off), so the same codes; the table's slope and far ground gathered sixteen
// cells at a time instead of one.
#include "avx512_unit.hpp"
#include "ray_shadow_row.hpp"

namespace terragrid {

#if TERRAGRID_AVX512_UNIT
namespace {

// A cell's distance from the sensor, whether it is off the sensor's own point, and its azimuth bin
// (RayShadows::azimuthOf: the diamond angle of (dx, dy) scaled to `azimuths` bins), sixteen cells
// at a time; the same IEEE operations as the scalar rule.
struct CellLanes {
  __m512 d;
  __mmask16 ok;
  __m512i azimuth;
};

inline CellLanes cellLanes(__m512 dx, __m512 dy, int azimuths) {
  const __m512 one = _mm512_set1_ps(1.f), zero = _mm512_setzero_ps(), sign = _mm512_set1_ps(-0.f),
               two = _mm512_set1_ps(2.f), four = _mm512_set1_ps(4.f),
               quarter = _mm512_set1_ps(static_cast<float>(azimuths / 4)),
               top_bin = _mm512_set1_ps(static_cast<float>(azimuths - 1));
  const __m512 d = _mm512_sqrt_ps(_mm512_add_ps(_mm512_mul_ps(dx, dx), _mm512_mul_ps(dy, dy)));
  const __mmask16 ok = _mm512_cmp_ps_mask(d, zero, _CMP_GT_OQ);
  const __m512 ex = _mm512_mask_blend_ps(ok, one, dx), ey = _mm512_maskz_mov_ps(ok, dy);
  const __m512 ax = _mm512_andnot_ps(sign, ex), ay = _mm512_andnot_ps(sign, ey);
  const __m512 p = _mm512_div_ps(ay, _mm512_add_ps(ax, ay));
  const __mmask16 east = _mm512_cmp_ps_mask(ex, zero, _CMP_GE_OQ),
                  north = _mm512_cmp_ps_mask(ey, zero, _CMP_GE_OQ);
  const __m512 offset = _mm512_add_ps(_mm512_mask_blend_ps(east, two, zero),
                                      _mm512_maskz_mov_ps(_kandn_mask16(north, east), four));
  const __m512 signed_p =
      _mm512_mask_xor_ps(p, _kxor_mask16(east, north), p, sign);  // −p where they differ
  const __m512i azimuth = _mm512_cvttps_epi32(
      _mm512_min_ps(_mm512_mul_ps(_mm512_add_ps(offset, signed_p), quarter), top_bin));
  return {d, ok, azimuth};
}

}  // namespace
#endif

bool wideShadowRow(const RayShadowRow& in, std::uint16_t* codes) {
#if TERRAGRID_AVX512_UNIT
  const __m512 dx = _mm512_set1_ps(in.dx), one = _mm512_set1_ps(1.f), zero = _mm512_setzero_ps(),
               last = _mm512_set1_ps(in.last), range_scale = _mm512_set1_ps(in.range_scale);
  const __m512 float_max = _mm512_set1_ps(__FLT_MAX__), ray_slope = _mm512_set1_ps(-in.ray_slope),
               oz = _mm512_set1_ps(in.oz), base = _mm512_set1_ps(in.base),
               step = _mm512_set1_ps(in.step), depth = _mm512_set1_ps(in.depth),
               step_scale = _mm512_set1_ps(1.f / in.step), top = _mm512_set1_ps(255.f);
  const __m512i none = _mm512_set1_epi32(in.no_shadow), top_code = _mm512_set1_epi32(255),
                azimuths = _mm512_set1_epi32(in.azimuths);
  const __m512i one_bit = _mm512_set1_epi32(1);
  const int group_shift = __builtin_ctz(static_cast<unsigned>(in.azimuths / 32));
  // The candidate words of up to 96 range bins (the default 120 m grid has 87) in six registers,
  // a cell's word by three two-register permutes: the gather's latency was the look-up's longest
  // wait (its shift the hottest instruction). More bins: gathered.
  const int bins = static_cast<int>(in.last) + 1;
  const bool in_registers = bins <= 96;
  __m512i words_of[6];
  for (int k = 0; k < 6; ++k) {
    const int left = bins - 16 * k;
    const auto mask = static_cast<__mmask16>(left >= 16 ? 0xffffu
                                             : left > 0 ? (1u << left) - 1u
                                                        : 0u);
    words_of[k] = in_registers ? _mm512_maskz_loadu_epi32(mask, in.candidates + 16 * k)
                               : _mm512_setzero_si512();
  }
  const __m512i from32 = _mm512_set1_epi32(32), from64 = _mm512_set1_epi32(64);
  for (int c0 = 0; c0 < in.n; c0 += 16) {
    const int m = in.n - c0 < 16 ? in.n - c0 : 16;
    const __mmask16 lanes = static_cast<__mmask16>((1u << m) - 1u);
    // Only an unseen cell can be a shadow (shadowBlock's first test): a block of seen cells is
    // none without its distances.
    const __m512 low = _mm512_mask_loadu_ps(float_max, lanes, in.low_row + c0);
    const __mmask16 unseen = _mm512_mask_cmp_ps_mask(lanes, low, float_max, _CMP_EQ_OQ);
    if (unseen == 0) {
      _mm512_mask_cvtepi32_storeu_epi16(codes + c0, lanes, none);
      continue;
    }
    // The cell's distance, azimuth bin and the range bin beyond its own (cellBlock).
    const __m512 dy = _mm512_maskz_loadu_ps(lanes, in.column_dy + c0);
    const auto [d, ok, azimuth] = cellLanes(dx, dy, in.azimuths);
    const __m512i beyond = _mm512_cvttps_epi32(_mm512_maskz_mov_ps(
        ok, _mm512_min_ps(_mm512_add_ps(_mm512_mul_ps(d, range_scale), one), last)));
    // Whether the bin it reads is a candidate (its group's bit in the range bin's word): a bin
    // that is none makes no shadow (candidateAt's test is wider than shadowOf's), so its slope
    // and far ground are not read. The sensor's own cell centre (not `ok`) reads no ray.
    const __mmask16 ray = ok & unseen;
    __m512i words;
    if (in_registers) {
      const __m512i low32 = _mm512_permutex2var_epi32(words_of[0], beyond, words_of[1]);
      const __m512i mid32 = _mm512_permutex2var_epi32(words_of[2], beyond, words_of[3]);
      const __m512i high32 = _mm512_permutex2var_epi32(words_of[4], beyond, words_of[5]);
      words = _mm512_mask_blend_epi32(_mm512_cmpge_epi32_mask(beyond, from32), low32, mid32);
      words = _mm512_mask_blend_epi32(_mm512_cmpge_epi32_mask(beyond, from64), words, high32);
    } else {
      words = _mm512_mask_i32gather_epi32(_mm512_setzero_si512(), ray, beyond, in.candidates, 4);
    }
    const __mmask16 look = _mm512_mask_test_epi32_mask(
        ray, _mm512_srlv_epi32(words, _mm512_srli_epi32(azimuth, group_shift)), one_bit);
    if (look == 0) {
      _mm512_mask_cvtepi32_storeu_epi16(codes + c0, lanes, none);
      continue;
    }
    // The table's slope (float max where it is not read) and far ground code gathered, the far
    // code's byte from the aligned four bytes that hold it (the table's bins are a multiple of
    // four, so none lies past its end). Read one cell at a time into stack arrays and loaded as
    // vectors, the lanes' scalar stores could not be forwarded to the loads, which waited for them
    // (the look-up's hottest loads).
    const __m512i at = _mm512_add_epi32(_mm512_mullo_epi32(beyond, azimuths), azimuth);
    const __m512 t = _mm512_mask_i32gather_ps(float_max, look, at, in.slopes, 4);
    const __m512i four =
        _mm512_mask_i32gather_epi32(_mm512_setzero_si512(), look,
                                    _mm512_andnot_si512(_mm512_set1_epi32(3), at), in.far_codes, 1);
    const __m512i f = _mm512_and_si512(
        _mm512_srlv_epi32(four, _mm512_slli_epi32(_mm512_and_si512(at, _mm512_set1_epi32(3)), 3)),
        _mm512_set1_epi32(0xff));
    // shadowBlock's test (a cell not looked up has slope float max: no shadow).
    const __m512 over = _mm512_add_ps(oz, _mm512_mul_ps(d, t));
    const __m512 far = _mm512_add_ps(base, _mm512_mul_ps(_mm512_cvtepi32_ps(f), step));
    const __m512 steps = _mm512_mul_ps(_mm512_sub_ps(over, base), step_scale);
    __mmask16 keep = _mm512_cmp_ps_mask(low, float_max, _CMP_EQ_OQ);
    keep &= _mm512_cmp_ps_mask(t, float_max, _CMP_LT_OQ);
    keep &= _mm512_cmp_ps_mask(t, ray_slope, _CMP_GT_OQ);
    keep &= _mm512_cmp_ps_mask(_mm512_sub_ps(over, far), depth, _CMP_GT_OQ);
    keep &= _mm512_cmp_ps_mask(steps, zero, _CMP_GE_OQ);
    keep &= _mm512_cmpneq_epi32_mask(f, top_code);
    const __m512i code =
        _mm512_or_si512(_mm512_slli_epi32(_mm512_cvttps_epi32(_mm512_min_ps(steps, top)), 8), f);
    _mm512_mask_cvtepi32_storeu_epi16(codes + c0, lanes, _mm512_mask_blend_epi32(keep, none, code));
  }
  return true;
#else
  (void)in, (void)codes;
  return false;
#endif
}

bool wideShadowTable(const RayShadowTable& in) {
#if TERRAGRID_AVX512_UNIT
  const __m512 zero = _mm512_setzero_ps(), last = _mm512_set1_ps(in.last),
               range_scale = _mm512_set1_ps(in.range_scale),
               float_max = _mm512_set1_ps(__FLT_MAX__), oz = _mm512_set1_ps(in.oz),
               base = _mm512_set1_ps(in.base), min_d = _mm512_set1_ps(in.min_distance),
               step_scale = _mm512_set1_ps(1.f / in.step), top = _mm512_set1_ps(255.f);
  const __m512d corner_x = _mm512_set1_pd(in.corner_x), res = _mm512_set1_pd(in.resolution),
                origin_x = _mm512_set1_pd(in.origin_x);
  const __m512i n = _mm512_set1_epi32(in.n), azimuths = _mm512_set1_epi32(in.azimuths);
  const __m512 inverse_n = _mm512_set1_ps(1.f / static_cast<float>(in.n));
  const __m512i own_lo = _mm512_set1_epi32(in.own_lo), own_hi = _mm512_set1_epi32(in.own_hi);
  alignas(64) int at[16];
  alignas(64) float slope[16];
  alignas(64) int code[16];
  for (std::size_t j0 = 0; j0 < in.count; j0 += 16) {
    const int m = in.count - j0 < 16 ? static_cast<int>(in.count - j0) : 16;
    const __mmask16 lanes = static_cast<__mmask16>((1u << m) - 1u);
    const __m512i k = _mm512_maskz_loadu_epi32(lanes, in.cells + j0);
    // The low points of the next block's cells, scattered over the grid, are asked for now.
    if (j0 + 32 <= in.count) {
      for (int i = 16; i < 32; ++i) __builtin_prefetch(in.low + in.cells[j0 + i]);
    }
    const __m512 z = _mm512_mask_i32gather_ps(float_max, lanes, k, in.low, 4);
    // The row and column of k: the quotient by a float estimate (k < 2^24: exact as a float),
    // corrected by one either way (the exact integers).
    __m512i r = _mm512_cvttps_epi32(_mm512_mul_ps(_mm512_cvtepi32_ps(k), inverse_n));
    __m512i c = _mm512_sub_epi32(k, _mm512_mullo_epi32(r, n));
    const __mmask16 under = _mm512_cmplt_epi32_mask(c, _mm512_setzero_si512());
    r = _mm512_mask_sub_epi32(r, under, r, _mm512_set1_epi32(1));
    c = _mm512_mask_add_epi32(c, under, c, n);
    const __mmask16 over = _mm512_cmpge_epi32_mask(c, n);
    r = _mm512_mask_add_epi32(r, over, r, _mm512_set1_epi32(1));
    c = _mm512_mask_sub_epi32(c, over, c, n);
    // The row's x in double as cast's rowDx (corner − r · resolution − origin), then a float.
    auto rowDx = [&](__m256i rows) {
      const __m512d x = _mm512_sub_pd(
          _mm512_sub_pd(corner_x, _mm512_mul_pd(_mm512_cvtepi32_pd(rows), res)), origin_x);
      return _mm512_cvtpd_ps(x);
    };
    const __m512 dx = _mm512_insertf32x8(_mm512_castps256_ps512(rowDx(_mm512_castsi512_si256(r))),
                                         rowDx(_mm512_extracti32x8_epi32(r, 1)), 1);
    const __m512 dy = _mm512_mask_i32gather_ps(zero, lanes, c, in.column_dy, 4);
    // cellLane: the distance, the azimuth bin (RayShadows::azimuthOf) and the cell's range bin.
    const auto [d, ok, azimuth] = cellLanes(dx, dy, in.azimuths);
    const __m512i own = _mm512_cvttps_epi32(
        _mm512_maskz_mov_ps(ok, _mm512_min_ps(_mm512_mul_ps(d, range_scale), last)));
    // The slope and the far ground's code rounded up, clamped to 0 … 255.
    const __m512 t = _mm512_div_ps(_mm512_sub_ps(z, oz), d);
    const __m512 steps = _mm512_roundscale_ps(_mm512_mul_ps(_mm512_sub_ps(z, base), step_scale),
                                              _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC);
    const __m512i codes = _mm512_cvttps_epi32(_mm512_min_ps(_mm512_max_ps(steps, zero), top));
    // A finite low point (not float max), off the sensor's own cell centre, at min_distance or
    // farther.
    __mmask16 take = lanes & ok;
    take &= _mm512_cmp_ps_mask(z, float_max, _CMP_NEQ_UQ);
    take &= _mm512_cmp_ps_mask(_mm512_sub_ps(z, z), zero, _CMP_EQ_OQ);
    take &= _mm512_cmp_ps_mask(d, min_d, _CMP_GE_OQ);
    // Cells of bins another call writes are deferred (their index kept for the caller).
    const __mmask16 in_range =
        _mm512_cmpge_epi32_mask(azimuth, own_lo) & _mm512_cmplt_epi32_mask(azimuth, own_hi);
    const __mmask16 owned = in.inside ? in_range : static_cast<__mmask16>(~in_range);
    for (unsigned bits = take & ~owned & 0xffffu; bits != 0; bits &= bits - 1) {
      const std::size_t j = (*in.deferred_count)++;
      if (j < in.deferred_capacity) in.deferred[j] = in.cells[j0 + __builtin_ctz(bits)];
    }
    take &= owned;
    _mm512_store_si512(at, _mm512_add_epi32(_mm512_mullo_epi32(own, azimuths), azimuth));
    _mm512_store_ps(slope, t);
    _mm512_store_si512(code, codes);
    // The least slope, the lower code on a tie, without a branch: the bins' order of arrival is
    // random, and the compare's branches mispredicted (the table's hottest loop). The selected
    // float's bits are the taken value's.
    for (unsigned bits = take; bits != 0; bits &= bits - 1) {
      const int i = __builtin_ctz(bits);
      float* const s = in.slopes + at[i];
      std::uint8_t* const f = in.far_codes + at[i];
      const float old_slope = *s, new_slope = slope[i];
      const unsigned old_code = *f, new_code = static_cast<unsigned>(code[i]) & 0xffu;
      const unsigned lower = static_cast<unsigned>(new_slope < old_slope) |
                             (static_cast<unsigned>(new_slope == old_slope) &
                              static_cast<unsigned>(new_code < old_code));
      const unsigned keep_new = 0u - lower;
      const unsigned slope_bits = (__builtin_bit_cast(unsigned, new_slope) & keep_new) |
                                  (__builtin_bit_cast(unsigned, old_slope) & ~keep_new);
      *s = __builtin_bit_cast(float, slope_bits);
      *f = static_cast<std::uint8_t>((new_code & keep_new) | (old_code & ~keep_new));
    }
  }
  return true;
#else
  (void)in;
  return false;
#endif
}

}  // namespace terragrid
