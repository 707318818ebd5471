#pragma once
// DemExport: the terrain as a GeoTIFF a GIS opens (GET /api/v1/terrain/dem.tif) — one float32
// band of heights (m, map frame), nodata where nothing confident is known, north up, in the map
// frame's own grid: pixel size = the grid resolution, pixel edges at multiples of it from the map
// origin (the terrain tiles' pixels at their native zoom), each pixel the cell under its centre.
// GDAL writes it into an in-memory /vsimem/ file whose bytes are the answer; GDAL's headers stay
// in dem_export.cpp.
#include <array>
#include <cstdint>
#include <functional>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace terragrid {
struct TerrainView;
}

namespace terragrid::server {

// A bad request (the route answers 400 with the message).
struct DemError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

struct DemBox {
  double min_x = 0.0, min_y = 0.0, max_x = 0.0, max_y = 0.0;
};

// The pixel grid of an export: the box grown to whole pixels of the map frame.
struct DemGrid {
  double west = 0.0, north = 0.0;  // outer edges of the first column and row
  double pixel = 0.0;              // m
  int width = 0, height = 0;
};

// Where a geo-anchored map lies (GeoAnchor, map.geo): the GeoTIFF then carries this projected
// CRS, a geotransform from pixels through map metres to the CRS, and heights + height_offset.
struct DemGeoreference {
  std::string wkt;                     // the CRS (GeoAnchor::crsWkt)
  std::array<double, 6> map_to_crs{};  // E = a0 + a1·x + a2·y, N = a3 + a4·x + a5·y
  double height_offset = 0.0;          // the anchor's vertical datum: height = z + this
};

// A band after the heights (the terrain analysis layers): grid.width × grid.height values, row 0
// north, NaN where nothing is known (written as kNoData).
struct DemBand {
  std::string name;  // the band's description, e.g. "slope_deg"
  std::vector<float> values;
};

struct DemSample {
  bool known = false;  // observed and confident enough (see the source)
  float height = 0.f;
  float confidence = 0.f;
};

class DemExport {
 public:
  static constexpr double kNoData = -9999.0;
  // At most this many pixels per answer (4096 × 4096: 64 MiB of float32 before compression).
  static constexpr std::int64_t kMaxPixels = 4096LL * 4096LL;

  // "x,y" text → a point; DemError naming `name` when it is not two finite numbers.
  static void parsePoint(const std::string& name, const std::string& text, double& x, double& y);
  // The box of ?min=&max= (both or neither: nullopt = neither). DemError when one is missing,
  // malformed or min is not below max on both axes.
  static std::optional<DemBox> parseBox(const std::optional<std::string>& min,
                                        const std::optional<std::string>& max);
  // ?min_confidence= : a number in [0, 1]; `fallback` when absent.
  static float parseMinConfidence(const std::optional<std::string>& text, float fallback);

  // The whole pixels covering `box` at `pixel` metres; DemError when more than kMaxPixels.
  static DemGrid gridFor(const DemBox& box, double pixel);

  // The GeoTIFF bytes: every pixel sampled at its centre from `sample(x, y)`; band 1 the heights
  // of known cells with confidence >= min_confidence, kNoData elsewhere; then the `extra` bands
  // in order (same nodata). Throws std::runtime_error when GDAL fails. Without `georef` the CRS
  // is the local map frame (LOCAL_CS).
  static std::string geoTiff(const DemGrid& grid, float min_confidence,
                             const std::function<DemSample(double x, double y)>& sample,
                             const DemGeoreference* georef = nullptr,
                             const std::vector<DemBand>& extra = {});

  // From the live window (TerrainMapper::terrain()): `box`, or without one the window itself
  // (grown to whole pixels). Cells are known as in the tiles (TileRenderer::sample with the
  // same min_confidence). `grid_out`
  // (optional) gets the pixel grid. Throws DemError for a box over the limit.
  static std::string fromView(const TerrainView& view, const std::optional<DemBox>& box,
                              float min_confidence, DemGrid* grid_out = nullptr,
                              const DemGeoreference* georef = nullptr,
                              const std::vector<DemBand>& extra = {});
  // The pixel grid fromView() uses: `box`, or without one the window grown to whole pixels.
  static DemGrid gridOf(const TerrainView& view, const std::optional<DemBox>& box);
};

}  // namespace terragrid::server
