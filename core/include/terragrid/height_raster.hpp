#pragma once
// HeightRaster: terrain heights on a north-up grid of samples in the map frame, the input of the
// navigation layers (terrain analysis, occupancy). Where the samples come from (the live window,
// the stored map) is the caller's business; a sample is known when the terrain there was observed
// and is confident enough, as in the tiles.
//
// Sample (column i, row j) is at x = west + (i + ½)·spacing, y = north − (j + ½)·spacing: row 0
// is the northernmost, as in images, GeoTIFFs and the ROS map files written from it.
#include <cstddef>
#include <cstdint>
#include <vector>

namespace terragrid {

struct RasterGrid {
  double west = 0.0, north = 0.0;  // outer edges of the first column and row (map metres)
  double spacing = 0.0;            // metres between samples
  int columns = 0, rows = 0;

  double x(int i) const { return west + (i + 0.5) * spacing; }
  double y(int j) const { return north - (j + 0.5) * spacing; }
  double south() const { return north - rows * spacing; }
  double east() const { return west + columns * spacing; }
  std::size_t size() const { return static_cast<std::size_t>(columns) * rows; }
  std::size_t index(int i, int j) const { return static_cast<std::size_t>(j) * columns + i; }
  // The same grid with `k` more samples on every side (the margin a neighbourhood needs).
  RasterGrid grown(int k) const {
    return {west - k * spacing, north + k * spacing, spacing, columns + 2 * k, rows + 2 * k};
  }
};

struct HeightRaster {
  RasterGrid grid;
  std::vector<float> height;        // terrain z (m), grid.size() values
  std::vector<std::uint8_t> known;  // 1 where the terrain is known
};

}  // namespace terragrid
