#pragma once
// A row of cells for RayShadows::cast's look-up on sixteen lanes (ray_shadows_wide.cpp, compiled
// for AVX-512: this header includes nothing that file should compile for it).
#include <cstddef>
#include <cstdint>

namespace terragrid {

// One row of cells for a cast's look-up on sixteen lanes (ray_shadows_wide.cpp).
struct RayShadowRow {
  int n;                   // cells in the row
  float dx;                // the row's cell centres' x − the sensor's
  const float* column_dy;  // per column: the cell centres' y − the sensor's
  const float* low_row;    // the row's low points (float max: unseen)
  const float* slopes;     // the table's suffix minima (range-major)
  const std::uint8_t* far_codes;
  // Per range bin one bit per group of azimuths / 32 azimuths: a bin of the group whose ray may
  // shadow a cell that reads it (RayShadows::cast's candidates); a cell reading none is no shadow.
  const std::uint32_t* candidates;
  float last, range_scale;  // RayShadowsFrame's last bin and 1 / its range bin
  float oz, base, ray_slope, depth;
  float step;               // RayShadows::kStep
  int azimuths;             // RayShadows::kAzimuths
  std::uint16_t no_shadow;  // RayShadows::kNoShadow
};
// The row's codes (RayShadows::cells) with the same IEEE operations per cell as cast's lanes,
// sixteen at a time, the table read only for unseen cells whose bin is a candidate (the others
// are no shadow whatever the table holds); false (and nothing written) where ray_shadows_wide.cpp
// was built without AVX-512. Call only on a CPU with AVX-512 F, BW, DQ and VL.
bool wideShadowRow(const RayShadowRow& row, std::uint16_t* codes);

// A part of the touched cells for RayShadows::cast's table on sixteen lanes.
struct RayShadowTable {
  const float* low;  // the cells' low points (logical row-major)
  const int* cells;  // the part's touched cells (logical indices)
  std::size_t count;
  int n;                                  // grid side
  double corner_x, resolution, origin_x;  // a row's x: corner_x − r · resolution − origin_x
  const float* column_dy;
  float last, range_scale, oz, base, min_distance, step;
  int azimuths;
  float* slopes;  // the table (range-major), its least slopes before the suffix minimum
  std::uint8_t* far_codes;
  // The azimuth bins this call writes: [own_lo, own_hi) where `inside`, else every bin outside
  // it (own_lo == own_hi and !inside: every bin). A cell of another bin goes into `deferred` (its
  // logical index; `*deferred_count` counts them, those past `deferred_capacity` are not stored).
  int own_lo = 0, own_hi = 0;
  bool inside = false;
  int* deferred = nullptr;
  std::size_t deferred_capacity = 0;
  std::size_t* deferred_count = nullptr;
};
// The part's cells into the table with the same IEEE operations per cell as cast's scalar loop
// (distance, bins, slope and code on sixteen lanes, then the least slope and the lower code on a
// tie one cell at a time, in the part's order); false (nothing done) where ray_shadows_wide.cpp
// was built without AVX-512. Call only on a CPU with AVX-512 F, BW, DQ and VL.
bool wideShadowTable(const RayShadowTable& part);

}  // namespace terragrid
