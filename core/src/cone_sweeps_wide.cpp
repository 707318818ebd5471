// The cone's row and column sweeps on sixteen lanes (cone_sweeps.cpp chooses them on a CPU with
// AVX-512). This file alone is compiled for AVX-512 (core/CMakeLists.txt): GCC 12 expanded the
// sixteen-lane rule lane by lane when only the calling function had the AVX-512 target (the
// helpers' comparisons are typed in the default instruction set, where a sixteen-lane mask is not
// one register), and compiles it on mask registers with the whole file built for AVX-512.
#include "avx512_unit.hpp"
#include "cone_sweep_lanes.hpp"

namespace terragrid {

bool wideConeRowSweeps(const ConeSweepInput& in, std::size_t r_lo, std::size_t r_hi, float* cone,
                       float* reach, float* trend, float* gap, float* scratch,
                       std::uint64_t* active, std::int32_t* first_seen, std::size_t block_groups) {
#if TERRAGRID_AVX512_UNIT
  rowSweeps<WideLanes>(in, r_lo, r_hi, cone, reach, trend, gap, scratch, active, first_seen,
                       block_groups);
  return true;
#else
  (void)in, (void)r_lo, (void)r_hi, (void)cone, (void)reach, (void)trend, (void)gap, (void)scratch,
      (void)active, (void)first_seen, (void)block_groups;
  return false;
#endif
}

bool wideConeColumnSweeps(const ConeSweepInput& in, std::size_t c_lo, std::size_t c_hi, float* cone,
                          float* reach, float* trend, float* gap, float* pure,
                          const std::uint64_t* active, const std::int32_t* first_seen,
                          std::size_t parts) {
#if TERRAGRID_AVX512_UNIT
  columnSweeps<WideLanes>(in, c_lo, c_hi, cone, reach, trend, gap, pure, active, first_seen, parts);
  return true;
#else
  (void)in, (void)c_lo, (void)c_hi, (void)cone, (void)reach, (void)trend, (void)gap, (void)pure,
      (void)active, (void)first_seen, (void)parts;
  return false;
#endif
}

}  // namespace terragrid
