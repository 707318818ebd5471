#include "patch_sums.hpp"

#include <cstring>

namespace terragrid {

namespace {

using Lanes = float __attribute__((vector_size(32)));

[[gnu::always_inline]] inline Lanes load(const float* p) {
  Lanes v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
[[gnu::always_inline]] inline void store(float* p, const Lanes& v) { std::memcpy(p, &v, sizeof v); }

template <int Half>
[[gnu::always_inline]] inline void sums(const PatchPlanes& p, std::ptrdiff_t i, int c_lo, int c_hi,
                                        float* out_var, float* out_min, float* out_low) {
  const std::ptrdiff_t n = p.cells;
  constexpr float kMax = __FLT_MAX__;
  int c = c_lo;
  for (; c + 8 <= c_hi; c += 8) {
    Lanes var = {}, mn = {};
    Lanes low = {kMax, kMax, kMax, kMax, kMax, kMax, kMax, kMax};
    for (int dr = -Half; dr <= Half; ++dr) {
      const std::ptrdiff_t row = i + c + dr * n;
      for (int dc = -Half; dc <= Half; ++dc) {
        var += load(p.weighted_var + row + dc);
        mn += load(p.weighted_min + row + dc);
        const Lanes v = load(p.min_z + row + dc);
        low = low < v ? low : v;
      }
    }
    store(out_var + c, var);
    store(out_min + c, mn);
    store(out_low + c, low);
  }
  for (; c < c_hi; ++c) {
    float var = 0.f, mn = 0.f, low = kMax;
    for (int dr = -Half; dr <= Half; ++dr) {
      const std::ptrdiff_t row = i + c + dr * n;
      for (int dc = -Half; dc <= Half; ++dc) {
        var += p.weighted_var[row + dc];
        mn += p.weighted_min[row + dc];
        const float v = p.min_z[row + dc];
        low = low < v ? low : v;
      }
    }
    out_var[c] = var;
    out_min[c] = mn;
    out_low[c] = low;
  }
}

}  // namespace

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("avx2", "default")))
#endif
void patchBlockSums(const PatchPlanes& planes, int half, int r, int c_lo, int c_hi,
                    float* out_var, float* out_min, float* out_low) {
  const PatchPlanes p = planes;
  const std::ptrdiff_t i = static_cast<std::ptrdiff_t>(r) * p.cells;
  if (half == 2) {
    sums<2>(p, i, c_lo, c_hi, out_var, out_min, out_low);
  } else {
    sums<1>(p, i, c_lo, c_hi, out_var, out_min, out_low);
  }
}

}  // namespace terragrid
