#include "cone_sweeps.hpp"

#include "cone_sweep_lanes.hpp"
#include "ray_shadows.hpp"
#include "wide_lanes.hpp"

namespace terragrid {

static_assert(kConeNoShadow == RayShadows::kNoShadow, "the quiet chunks' shadow code");

namespace {

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("avx2", "default")))
#endif
void laneRowSweeps(const ConeSweepInput& in, std::size_t r_lo, std::size_t r_hi, float* cone,
                   float* reach, float* trend, float* gap, float* scratch, std::uint64_t* active,
                   std::int32_t* first_seen, std::size_t block_groups) {
  rowSweeps<Lanes>(in, r_lo, r_hi, cone, reach, trend, gap, scratch, active, first_seen,
                   block_groups);
}

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("avx2", "default")))
#endif
void laneColumnSweeps(const ConeSweepInput& in, std::size_t c_lo, std::size_t c_hi, float* cone,
                      float* reach, float* trend, float* gap, float* pure,
                      const std::uint64_t* active, const std::int32_t* first_seen,
                      std::size_t parts) {
  columnSweeps<Lanes>(in, c_lo, c_hi, cone, reach, trend, gap, pure, active, first_seen, parts);
}

// The sixteen-lane sweeps of cone_sweeps_wide.cpp where the CPU has AVX-512.
bool wideLanes() { return cpuHasWideLanes(); }

}  // namespace

void coneRowSweeps(const ConeSweepInput& in, std::size_t r_lo, std::size_t r_hi, float* cone,
                   float* reach, float* trend, float* gap, float* scratch, std::uint64_t* active,
                   std::int32_t* first_seen, std::size_t block_groups) {
  if (wideLanes() && wideConeRowSweeps(in, r_lo, r_hi, cone, reach, trend, gap, scratch, active,
                                       first_seen, block_groups)) {
    return;
  }
  laneRowSweeps(in, r_lo, r_hi, cone, reach, trend, gap, scratch, active, first_seen, block_groups);
}

// Sixteen lanes where the CPU has AVX-512 (cone_sweeps_wide.cpp; measured on the shared
// machine's AMD EPYC: docs/benchmarks.md, tenth session), else eight (the AVX2 clone) or the
// default clone's. The same floats on every path.
void coneColumnSweeps(const ConeSweepInput& in, std::size_t c_lo, std::size_t c_hi, float* cone,
                      float* reach, float* trend, float* gap, float* pure,
                      const std::uint64_t* active, const std::int32_t* first_seen,
                      std::size_t parts) {
  if (wideLanes() && wideConeColumnSweeps(in, c_lo, c_hi, cone, reach, trend, gap, pure, active,
                                          first_seen, parts)) {
    return;
  }
  laneColumnSweeps(in, c_lo, c_hi, cone, reach, trend, gap, pure, active, first_seen, parts);
}

}  // namespace terragrid
