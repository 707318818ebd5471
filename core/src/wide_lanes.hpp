#pragma once
// Whether this CPU runs the files built for AVX-512 alone (cone_sweeps_wide.cpp,
// ray_shadows_wide.cpp, point_indexing_wide.cpp): AVX-512 F, BW, DQ and VL, asked once. Internal
// to terragrid_core; false off x86-64.

namespace terragrid {

bool cpuHasWideLanes();

}  // namespace terragrid
