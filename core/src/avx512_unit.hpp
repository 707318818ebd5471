#pragma once
// Included first by the files compiled for AVX-512 alone (core/CMakeLists.txt: the cone's sweeps,
// the ray shadows' rows, point indexing and the terragrid cell fit on wide lanes; each is chosen
// at run time by cpuHasWideLanes). TERRAGRID_AVX512_UNIT is 1 where this translation unit has the
// four AVX-512 subsets the lanes use (then <immintrin.h> is in), 0 on other compilers or targets,
// where the files' entry points answer that they have no wide lanes.
#if defined(__AVX512F__) && defined(__AVX512BW__) && defined(__AVX512DQ__) && defined(__AVX512VL__)
#define TERRAGRID_AVX512_UNIT 1
// GCC 12's AVX-512 intrinsics start vectors from an undefined value (_mm512_undefined_*), which
// -Wmaybe-uninitialized reports as used uninitialized wherever they are inlined.
#if !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <immintrin.h>
#else
#define TERRAGRID_AVX512_UNIT 0
#endif
