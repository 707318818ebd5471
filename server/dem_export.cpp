#include "dem_export.hpp"

#include <gdal.h>

#include <cpl_conv.h>
#include <cpl_string.h>
#include <cpl_vsi.h>
#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <mutex>
#include <vector>

#include "terragrid/tile_renderer.hpp"

namespace terragrid::server {

namespace {

// Coordinates beyond 10 000 km are not a place on a map (and would overflow the pixel indices).
constexpr double kMaxCoordinate = 1e7;

double parseNumber(const std::string& name, const std::string& text) {
  const char* begin = text.c_str();
  char* end = nullptr;
  const double v = std::strtod(begin, &end);
  if (end == begin || *end != '\0' || !std::isfinite(v) || std::abs(v) > kMaxCoordinate)
    throw DemError(name + " must be x,y with finite numbers within ±1e7 m, got '" + text + "'");
  return v;
}

// GDAL's drivers, registered once per process.
void registerGdal() {
  static std::once_flag once;
  std::call_once(once, [] { GDALAllRegister(); });
}

}  // namespace

void DemExport::parsePoint(const std::string& name, const std::string& text, double& x, double& y) {
  const std::size_t comma = text.find(',');
  if (comma == std::string::npos || text.find(',', comma + 1) != std::string::npos)
    throw DemError(name + " must be x,y (two numbers), got '" + text + "'");
  x = parseNumber(name, text.substr(0, comma));
  y = parseNumber(name, text.substr(comma + 1));
}

std::optional<DemBox> DemExport::parseBox(const std::optional<std::string>& min,
                                          const std::optional<std::string>& max) {
  if (!min && !max) return std::nullopt;
  if (!min || !max) throw DemError("give both min=x,y and max=x,y, or neither (the live window)");
  DemBox box;
  parsePoint("min", *min, box.min_x, box.min_y);
  parsePoint("max", *max, box.max_x, box.max_y);
  if (!(box.min_x < box.max_x && box.min_y < box.max_y))
    throw DemError("min must be below max on both axes");
  return box;
}

float DemExport::parseMinConfidence(const std::optional<std::string>& text, float fallback) {
  if (!text) return fallback;
  const char* begin = text->c_str();
  char* end = nullptr;
  const double v = std::strtod(begin, &end);
  if (end == begin || *end != '\0' || !(v >= 0.0 && v <= 1.0))
    throw DemError("min_confidence must be a number in [0, 1], got '" + *text + "'");
  return static_cast<float>(v);
}

DemGrid DemExport::gridFor(const DemBox& box, double pixel) {
  // Whole pixels of the map frame's grid (edges at multiples of the pixel size).
  const double i0 = std::floor(box.min_x / pixel), i1 = std::ceil(box.max_x / pixel);
  const double j0 = std::floor(box.min_y / pixel), j1 = std::ceil(box.max_y / pixel);
  const double width = std::max(1.0, i1 - i0), height = std::max(1.0, j1 - j0);
  if (width * height > static_cast<double>(kMaxPixels))
    throw DemError("the box is " + std::to_string(static_cast<long long>(width)) + " x " +
                   std::to_string(static_cast<long long>(height)) + " pixels of " +
                   std::to_string(pixel) + " m, over the limit of " + std::to_string(kMaxPixels) +
                   " pixels");
  DemGrid g;
  g.pixel = pixel;
  g.west = i0 * pixel;
  g.north = (j0 + height) * pixel;
  g.width = static_cast<int>(width);
  g.height = static_cast<int>(height);
  return g;
}

std::string DemExport::geoTiff(const DemGrid& grid, float min_confidence,
                               const std::function<DemSample(double, double)>& sample,
                               const DemGeoreference* georef, const std::vector<DemBand>& extra) {
  const float height_offset = georef ? static_cast<float>(georef->height_offset) : 0.f;
  const std::size_t pixels = static_cast<std::size_t>(grid.width) * grid.height;
  for (const DemBand& b : extra)
    if (b.values.size() != pixels)
      throw std::runtime_error("DEM band " + b.name + " does not match the pixel grid");
  std::vector<float> values(static_cast<std::size_t>(grid.width) * grid.height);
  for (int j = 0; j < grid.height; ++j) {
    const double y = grid.north - (j + 0.5) * grid.pixel;
    for (int i = 0; i < grid.width; ++i) {
      const DemSample s = sample(grid.west + (i + 0.5) * grid.pixel, y);
      values[static_cast<std::size_t>(j) * grid.width + i] =
          s.known && s.confidence >= min_confidence ? s.height + height_offset
                                                    : static_cast<float>(kNoData);
    }
  }

  registerGdal();
  GDALDriverH driver = GDALGetDriverByName("GTiff");
  if (!driver) throw std::runtime_error("GDAL has no GTiff driver");
  // A name of its own per answer: requests run on several threads.
  static std::atomic<std::uint64_t> counter{0};
  const std::string name = "/vsimem/terragrid_dem_" + std::to_string(counter.fetch_add(1)) + ".tif";
  char** options = nullptr;
  options = CSLSetNameValue(options, "COMPRESS", "DEFLATE");
  options = CSLSetNameValue(options, "PREDICTOR", "3");  // floating-point differences
  options = CSLSetNameValue(options, "TILED", "YES");
  GDALDatasetH ds = GDALCreate(driver, name.c_str(), grid.width, grid.height,
                               1 + static_cast<int>(extra.size()), GDT_Float32, options);
  CSLDestroy(options);
  if (!ds)
    throw std::runtime_error(std::string("GDAL could not create the GeoTIFF: ") +
                             CPLGetLastErrorMsg());
  // North up in the map frame: x = west + column · pixel, y = north − row · pixel (outer pixel
  // edges). Without an anchor the map frame is a local metric frame, not a projection GDAL
  // knows; with one, the map frame's affine into the CRS follows (rotated when the map x axis
  // is not east: GDAL and QGIS read the rotation terms).
  double transform[6] = {grid.west, grid.pixel, 0.0, grid.north, 0.0, -grid.pixel};
  if (georef) {
    const auto& a = georef->map_to_crs;
    const double p = grid.pixel;
    const double t[6] = {a[0] + a[1] * grid.west + a[2] * grid.north, a[1] * p, -a[2] * p,
                         a[3] + a[4] * grid.west + a[5] * grid.north, a[4] * p, -a[5] * p};
    std::copy(t, t + 6, transform);
  }
  bool ok = GDALSetGeoTransform(ds, transform) == CE_None;
  const char* local = R"(LOCAL_CS["terragrid map frame",UNIT["metre",1]])";
  ok = ok && GDALSetProjection(ds, georef ? georef->wkt.c_str() : local) == CE_None;
  GDALRasterBandH band = GDALGetRasterBand(ds, 1);
  ok = ok && GDALSetRasterNoDataValue(band, kNoData) == CE_None;
  GDALSetDescription(band, "height_m");
  ok = ok && GDALRasterIO(band, GF_Write, 0, 0, grid.width, grid.height, values.data(), grid.width,
                          grid.height, GDT_Float32, 0, 0) == CE_None;
  for (std::size_t b = 0; b < extra.size() && ok; ++b) {
    GDALRasterBandH h = GDALGetRasterBand(ds, static_cast<int>(b) + 2);
    for (std::size_t k = 0; k < pixels; ++k)
      values[k] =
          std::isfinite(extra[b].values[k]) ? extra[b].values[k] : static_cast<float>(kNoData);
    ok = GDALSetRasterNoDataValue(h, kNoData) == CE_None;
    GDALSetDescription(h, extra[b].name.c_str());
    ok = ok && GDALRasterIO(h, GF_Write, 0, 0, grid.width, grid.height, values.data(), grid.width,
                            grid.height, GDT_Float32, 0, 0) == CE_None;
  }
  const std::string error = ok ? std::string() : CPLGetLastErrorMsg();
  GDALClose(ds);  // writes the file out
  vsi_l_offset length = 0;
  GByte* bytes = VSIGetMemFileBuffer(name.c_str(), &length, TRUE);  // unlinks, hands it over
  if (!ok || !bytes) {
    if (bytes) VSIFree(bytes);
    VSIUnlink(name.c_str());
    throw std::runtime_error("GDAL could not write the GeoTIFF: " + error);
  }
  std::string out(reinterpret_cast<const char*>(bytes), static_cast<std::size_t>(length));
  VSIFree(bytes);
  return out;
}

DemGrid DemExport::gridOf(const TerrainView& view, const std::optional<DemBox>& box) {
  const GridSnapshot& g = view.grid;
  const double west = TileRenderer::windowWest(g), north = TileRenderer::windowNorth(g);
  return gridFor(box.value_or(DemBox{west, north - g.length(), west + g.length(), north}),
                 g.resolution);
}

std::string DemExport::fromView(const TerrainView& view, const std::optional<DemBox>& box,
                                float min_confidence, DemGrid* grid_out,
                                const DemGeoreference* georef, const std::vector<DemBand>& extra) {
  const DemGrid grid = gridOf(view, box);
  if (grid_out) *grid_out = grid;
  return geoTiff(
      grid, min_confidence,
      [&](double x, double y) {
        const TerrainSample s = TileRenderer::sample(view, x, y, min_confidence);
        return DemSample{s.known, s.height, s.confidence};
      },
      georef, extra);
}

}  // namespace terragrid::server
