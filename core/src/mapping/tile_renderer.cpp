#include "terragrid/tile_renderer.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <limits>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "png_encode.hpp"
#include "terragrid/png_chunks.hpp"

namespace terragrid {
namespace {

float layerValue(const GridSnapshot& g, std::size_t i, TileLayer layer) {
  switch (layer) {
    case TileLayer::kHeight:
      return i < g.height.size() ? g.height[i] : 0.f;
    case TileLayer::kConfidence:
      return i < g.confidence.size() ? g.confidence[i] : 0.f;
    case TileLayer::kObstacles:
      return i < g.obstacles.size() ? g.obstacles[i] : 0.f;
    default:  // navigation layers are not in the window (renderValues)
      return 0.f;
  }
  return 0.f;
}

bool cellKnown(const TerrainView& view, std::size_t i, double min_confidence) {
  const GridSnapshot& g = view.grid;
  if (!g.initialized || i >= g.confidence.size()) return false;
  if (!g.observed.empty() && (i >= g.observed.size() || !(g.observed[i] > 0.f))) return false;
  return g.confidence[i] >= min_confidence;
}

// The shortest text that reads back as `v` (0.01, not 0.010000000000000000208).
std::string shortest(double v) {
  char buf[32];
  return std::string(buf, std::to_chars(buf, buf + sizeof(buf), v).ptr);
}

}  // namespace

struct TileRenderer::Scratch {
  std::vector<float> values;
  std::vector<std::uint8_t> known;
  cv::Mat gray16, rgba;
};

bool parseTileLayer(const std::string& text, TileLayer& layer) {
  if (text == "height") return layer = TileLayer::kHeight, true;
  if (text == "confidence") return layer = TileLayer::kConfidence, true;
  if (text == "obstacles") return layer = TileLayer::kObstacles, true;
  if (text == "occupancy") return layer = TileLayer::kOccupancy, true;
  if (text == "slope") return layer = TileLayer::kSlope, true;
  if (text == "roughness") return layer = TileLayer::kRoughness, true;
  if (text == "step") return layer = TileLayer::kStep, true;
  if (text == "traversability") return layer = TileLayer::kTraversability, true;
  return false;
}

bool isNavigationLayer(TileLayer layer) {
  return layer != TileLayer::kHeight && layer != TileLayer::kConfidence &&
         layer != TileLayer::kObstacles;
}

bool parseTileEncoding(const std::string& text, TileEncoding& encoding) {
  if (text == "terrarium") return encoding = TileEncoding::kTerrarium, true;
  if (text == "mapbox") return encoding = TileEncoding::kMapbox, true;
  if (text == "gray16") return encoding = TileEncoding::kGray16, true;
  if (text == "color") return encoding = TileEncoding::kColor, true;
  return false;
}

const char* tileLayerName(TileLayer layer) {
  switch (layer) {
    case TileLayer::kHeight:
      return "height";
    case TileLayer::kConfidence:
      return "confidence";
    case TileLayer::kObstacles:
      return "obstacles";
    case TileLayer::kOccupancy:
      return "occupancy";
    case TileLayer::kSlope:
      return "slope";
    case TileLayer::kRoughness:
      return "roughness";
    case TileLayer::kStep:
      return "step";
    case TileLayer::kTraversability:
      return "traversability";
  }
  return "height";
}

const char* tileEncodingName(TileEncoding encoding) {
  switch (encoding) {
    case TileEncoding::kTerrarium:
      return "terrarium";
    case TileEncoding::kMapbox:
      return "mapbox";
    case TileEncoding::kGray16:
      return "gray16";
    case TileEncoding::kColor:
      return "color";
  }
  return "terrarium";
}

TileRenderer::TileRenderer(const TilesConfig& tiles, double resolution_m)
    : scratch_(kKeptScratch),
      native_zoom_(tiles.native_zoom),
      min_zoom_(tiles.min_zoom),
      resolution_(resolution_m),
      frame_(tiles.frame),
      default_min_confidence_(tiles.min_confidence) {
  // OpenCV's parallel loops (applyColorMap's LUT, the PNG encoder) run on TBB workers that spin
  // on sched_yield() after every tile, taking a core from segmentation. A tile is a small image
  // rendered on its HTTP thread; requests already run in parallel. Process-wide, set once.
  static std::once_flag sequential;
  std::call_once(sequential, [] { cv::setNumThreads(0); });
}

double TileRenderer::pixelSize(int z) const {
  return resolution_ * std::ldexp(1.0, native_zoom_ - z);
}

double TileRenderer::tileSpan(int z) const { return kTileSize * pixelSize(z); }

bool TileRenderer::validZoom(int z) const { return z >= 0 && z <= native_zoom_ + 8; }

double TileRenderer::valueScale(TileLayer layer) {
  switch (layer) {
    case TileLayer::kHeight:
      return kHeightScale;
    case TileLayer::kConfidence:
      return 1.0 / 65535.0;
    case TileLayer::kObstacles:
    case TileLayer::kOccupancy:
      return 1.0;
    case TileLayer::kSlope:
      return 0.01;  // degrees
    case TileLayer::kRoughness:
    case TileLayer::kStep:
      return 0.001;  // metres
    case TileLayer::kTraversability:
      return 1e-4;
  }
  return kHeightScale;
}

double TileRenderer::valueOffset(TileLayer layer) {
  // Stored 0 means unknown, so a count of 0 obstacles is stored as 1.
  switch (layer) {
    case TileLayer::kHeight:
      return kHeightOffset;
    case TileLayer::kConfidence:
      return 0.0;
    case TileLayer::kObstacles:
    case TileLayer::kOccupancy:  // free 0 → 1, occupied 1 → 2
      return -1.0;
    case TileLayer::kSlope:
    case TileLayer::kRoughness:
    case TileLayer::kStep:
    case TileLayer::kTraversability:
      return -valueScale(layer);  // 0 → 1
  }
  return kHeightOffset;
}

TerrainSample TileRenderer::sample(const TerrainView& view, double x, double y,
                                   double min_confidence) {
  TerrainSample s;
  const GridSnapshot& g = view.grid;
  int r = 0, c = 0;
  if (!g.initialized || !g.cellOf(x, y, r, c)) return s;
  const std::size_t i =
      static_cast<std::size_t>(r) * static_cast<std::size_t>(g.cells) + static_cast<std::size_t>(c);
  s.inside = true;
  s.known = cellKnown(view, i, min_confidence);
  s.height = layerValue(g, i, TileLayer::kHeight);
  s.confidence = layerValue(g, i, TileLayer::kConfidence);
  s.obstacles = layerValue(g, i, TileLayer::kObstacles);
  return s;
}

bool TileRenderer::layerValueAt(const TerrainView& view, double x, double y, TileLayer layer,
                                double min_confidence, float& value) {
  const GridSnapshot& g = view.grid;
  int r = 0, c = 0;
  if (!g.initialized || !g.cellOf(x, y, r, c)) return false;
  const std::size_t i =
      static_cast<std::size_t>(r) * static_cast<std::size_t>(g.cells) + static_cast<std::size_t>(c);
  if (!cellKnown(view, i, min_confidence)) return false;
  value = layerValue(g, i, layer);
  return true;
}

double TileRenderer::windowWest(const GridSnapshot& grid) {
  return grid.position.x() - grid.length() / 2.0;
}

double TileRenderer::windowNorth(const GridSnapshot& grid) {
  return grid.position.y() + grid.length() / 2.0;
}

std::string TileRenderer::worldFile(const GridSnapshot& grid) {
  const double r = grid.resolution;
  return shortest(r) + "\n0\n0\n" + shortest(-r) + "\n" + shortest(windowWest(grid) + r / 2) +
         "\n" + shortest(windowNorth(grid) - r / 2) + "\n";
}

std::vector<std::uint8_t> TileRenderer::renderTile(const TerrainView& view, int z, long x, long y,
                                                   TileLayer layer, TileEncoding encoding,
                                                   const TileOptions& options) const {
  const double pixel = pixelSize(z);
  const double span = kTileSize * pixel;
  const double x0 = static_cast<double>(x) * span;
  const double y0 = -static_cast<double>(y) * span;  // the tile's north edge
  const GridSnapshot& g = view.grid;
  const std::shared_ptr<Scratch> scratch = scratch_.take();
  std::vector<float>& values = scratch->values;
  std::vector<std::uint8_t>& known = scratch->known;
  values.assign(kTileSize * kTileSize, 0.f);
  known.assign(kTileSize * kTileSize, 0);
  // Whether the tile touches the window at all: if not, skip sampling.
  const bool overlaps = g.initialized && x0 < windowWest(g) + g.length() &&
                        x0 + span > windowWest(g) && y0 > windowNorth(g) - g.length() &&
                        y0 - span < windowNorth(g);
  if (overlaps) {
    // Cell rows depend on x only and columns on y only: one cellOf per pixel column and row.
    std::vector<int> rows(kTileSize, -1), cols(kTileSize, -1);
    const double probe_y = g.position.y();
    const double probe_x = g.position.x();
    for (int i = 0; i < kTileSize; ++i) {
      int r = 0, c = 0;
      if (g.cellOf(x0 + (i + 0.5) * pixel, probe_y, r, c)) rows[i] = r;
      if (g.cellOf(probe_x, y0 - (i + 0.5) * pixel, r, c)) cols[i] = c;
    }
    for (int j = 0; j < kTileSize; ++j) {
      if (cols[j] < 0) continue;
      for (int i = 0; i < kTileSize; ++i) {
        if (rows[i] < 0) continue;
        const std::size_t cell = static_cast<std::size_t>(rows[i]) * g.cells + cols[j];
        if (!cellKnown(view, cell, options.min_confidence)) continue;
        values[j * kTileSize + i] = layerValue(g, cell, layer);
        known[j * kTileSize + i] = 1;
      }
    }
  }
  return encodeInto(values, known, kTileSize, kTileSize, pixel, layer, encoding, view, options,
                    *scratch);
}

std::vector<std::uint8_t> TileRenderer::renderValues(const std::vector<float>& values,
                                                     const std::vector<std::uint8_t>& known,
                                                     int width, int height, double pixel_m,
                                                     TileLayer layer, TileEncoding encoding,
                                                     const TerrainView& view,
                                                     const TileOptions& options) const {
  // Tile-sized images from the kept buffers; a larger raster's own (the pool keeps no big ones).
  if (static_cast<long>(width) * height > static_cast<long>(kTileSize) * kTileSize)
    return encode(values, known, width, height, pixel_m, layer, encoding, view, options);
  return encodeInto(values, known, width, height, pixel_m, layer, encoding, view, options,
                    *scratch_.take());
}

std::vector<std::uint8_t> TileRenderer::renderHeightmap(const TerrainView& view, TileLayer layer,
                                                        TileEncoding encoding,
                                                        const TileOptions& options) const {
  const GridSnapshot& g = view.grid;
  const int n = std::max(g.cells, 1);
  std::vector<float> values(static_cast<std::size_t>(n) * n, 0.f);
  std::vector<std::uint8_t> known(values.size(), 0);
  if (g.initialized) {
    // Image column i runs west → east (logical r = N − 1 − i), row j north → south (c = j).
    for (int j = 0; j < n; ++j) {
      for (int i = 0; i < n; ++i) {
        const std::size_t cell = static_cast<std::size_t>(n - 1 - i) * n + j;
        if (!cellKnown(view, cell, options.min_confidence)) continue;
        values[static_cast<std::size_t>(j) * n + i] = layerValue(g, cell, layer);
        known[static_cast<std::size_t>(j) * n + i] = 1;
      }
    }
  }
  return encode(values, known, n, n, g.resolution, layer, encoding, view, options);
}

std::pair<double, double> TileRenderer::colorRange(const TerrainView& view, TileLayer layer,
                                                   const TileOptions& options) {
  const bool ranged = layer == TileLayer::kHeight || layer == TileLayer::kSlope ||
                      layer == TileLayer::kRoughness || layer == TileLayer::kStep;
  if (!ranged) return {0.0, 1.0};
  if (options.color_min && options.color_max && *options.color_max > *options.color_min)
    return {*options.color_min, *options.color_max};
  if (layer != TileLayer::kHeight) return {0.0, 1.0};
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  const GridSnapshot& g = view.grid;
  for (std::size_t c = 0; c < g.height.size(); ++c) {
    if (!cellKnown(view, c, options.min_confidence)) continue;
    lo = std::min(lo, static_cast<double>(g.height[c]));
    hi = std::max(hi, static_cast<double>(g.height[c]));
  }
  if (!std::isfinite(lo)) return {0.0, 1.0};
  if (!(hi > lo)) hi = lo + 1.0;
  return {lo, hi};
}

std::uint32_t TileRenderer::demRgb(double value, TileEncoding encoding) {
  if (encoding == TileEncoding::kTerrarium) {
    const double v = std::clamp(value + 32768.0, 0.0, 65535.996);
    return static_cast<std::uint32_t>(std::min(std::round(v * 256.0), 16777215.0));
  }
  const double v = std::round((value + 10000.0) * 10.0);
  return static_cast<std::uint32_t>(std::clamp(v, 0.0, 16777215.0));
}

std::vector<std::uint8_t> TileRenderer::encode(const std::vector<float>& values,
                                               const std::vector<std::uint8_t>& known, int width,
                                               int height, double pixel_m, TileLayer layer,
                                               TileEncoding encoding, const TerrainView& view,
                                               const TileOptions& options) const {
  Scratch scratch;  // not kept: a heightmap's or another caller's size
  return encodeInto(values, known, width, height, pixel_m, layer, encoding, view, options, scratch);
}

std::vector<std::uint8_t> TileRenderer::encodeInto(
    const std::vector<float>& values, const std::vector<std::uint8_t>& known, int width, int height,
    double pixel_m, TileLayer layer, TileEncoding encoding, const TerrainView& view,
    const TileOptions& options, Scratch& scratch) const {
  if (encoding == TileEncoding::kGray16) {
    cv::Mat& image = scratch.gray16;
    image.create(height, width, CV_16UC1);  // the kept one when the size is the same
    image.setTo(cv::Scalar(0));
    const double scale = valueScale(layer), offset = valueOffset(layer);
    for (int j = 0; j < height; ++j) {
      auto* row = image.ptr<std::uint16_t>(j);
      for (int i = 0; i < width; ++i) {
        const std::size_t k = static_cast<std::size_t>(j) * width + i;
        if (!known[k]) continue;
        // 0 is reserved for unknown: a known value at or below the offset is stored as 1.
        const double q = std::clamp(std::round((values[k] - offset) / scale), 1.0, 65535.0);
        row[i] = static_cast<std::uint16_t>(q);
      }
    }
    return withPngChunks(encodePng(image), true, 0,
                         {{"layer", tileLayerName(layer)},
                          {"scale", shortest(scale)},
                          {"offset", shortest(offset)},
                          {"nodata", "0"},
                          {"value", "stored * scale + offset"}});
  }
  cv::Mat& image = scratch.rgba;  // OpenCV order: B, G, R, A
  image.create(height, width, CV_8UC4);
  image.setTo(cv::Scalar::all(0));
  if (encoding == TileEncoding::kTerrarium || encoding == TileEncoding::kMapbox) {
    for (int j = 0; j < height; ++j) {
      auto* row = image.ptr<cv::Vec4b>(j);
      for (int i = 0; i < width; ++i) {
        const std::size_t k = static_cast<std::size_t>(j) * width + i;
        if (!known[k]) continue;
        const std::uint32_t rgb = demRgb(values[k], encoding);
        row[i] = {static_cast<std::uint8_t>(rgb & 0xff),
                  static_cast<std::uint8_t>((rgb >> 8) & 0xff),
                  static_cast<std::uint8_t>(rgb >> 16), 255};
      }
    }
    return encodePng(image);
  }
  // color: a ramp (turbo) over colorRange, hill-shaded for heights; obstacles in magenta, which
  // the turbo ramp (blue → green → yellow → red) never shows.
  if (layer == TileLayer::kObstacles) {
    for (int j = 0; j < height; ++j) {
      auto* row = image.ptr<cv::Vec4b>(j);
      for (int i = 0; i < width; ++i) {
        const std::size_t k = static_cast<std::size_t>(j) * width + i;
        if (!known[k] || values[k] <= 0.f) continue;
        const double a = std::min(1.0, 0.4 + 0.1 * values[k]);
        row[i] = {255, 0, 255, static_cast<std::uint8_t>(255 * a)};
      }
    }
    return encodePng(image);
  }
  if (layer == TileLayer::kOccupancy) {
    // As a navigation map shows it: occupied dark, free light, both see-through over the terrain.
    for (int j = 0; j < height; ++j) {
      auto* row = image.ptr<cv::Vec4b>(j);
      for (int i = 0; i < width; ++i) {
        const std::size_t k = static_cast<std::size_t>(j) * width + i;
        if (!known[k]) continue;
        row[i] = values[k] > 0.5f ? cv::Vec4b{20, 20, 20, 230} : cv::Vec4b{255, 255, 255, 120};
      }
    }
    return encodePng(image);
  }
  if (layer == TileLayer::kTraversability) {
    // Red (0, not traversable) → yellow (0.5) → green (1).
    for (int j = 0; j < height; ++j) {
      auto* row = image.ptr<cv::Vec4b>(j);
      for (int i = 0; i < width; ++i) {
        const std::size_t k = static_cast<std::size_t>(j) * width + i;
        if (!known[k]) continue;
        const double t = std::clamp(static_cast<double>(values[k]), 0.0, 1.0);
        const auto red = cv::saturate_cast<std::uint8_t>(255.0 * std::min(1.0, 2.0 - 2.0 * t));
        const auto green = cv::saturate_cast<std::uint8_t>(255.0 * std::min(1.0, 2.0 * t));
        row[i] = {0, green, red, 255};
      }
    }
    return encodePng(image);
  }
  const auto [lo, hi] = colorRange(view, layer, options);
  cv::Mat level(height, width, CV_8UC1, cv::Scalar(0));
  for (int j = 0; j < height; ++j)
    for (int i = 0; i < width; ++i) {
      const std::size_t k = static_cast<std::size_t>(j) * width + i;
      if (known[k])
        level.at<std::uint8_t>(j, i) =
            cv::saturate_cast<std::uint8_t>(255.0 * (values[k] - lo) / (hi - lo));
    }
  cv::Mat ramp;
  cv::applyColorMap(level, ramp, cv::COLORMAP_TURBO);
  for (int j = 0; j < height; ++j) {
    auto* row = image.ptr<cv::Vec4b>(j);
    const auto* src = ramp.ptr<cv::Vec3b>(j);
    for (int i = 0; i < width; ++i) {
      const std::size_t k = static_cast<std::size_t>(j) * width + i;
      if (!known[k]) continue;
      double shade = 1.0;
      if (layer == TileLayer::kHeight) {
        // Lambert shading from the north-west, slopes from known neighbours only.
        auto at = [&](int ii, int jj) {
          ii = std::clamp(ii, 0, width - 1), jj = std::clamp(jj, 0, height - 1);
          const std::size_t kk = static_cast<std::size_t>(jj) * width + ii;
          return known[kk] ? static_cast<double>(values[kk]) : static_cast<double>(values[k]);
        };
        const double dzdx = (at(i + 1, j) - at(i - 1, j)) / (2.0 * pixel_m);
        const double dzdy = (at(i, j - 1) - at(i, j + 1)) / (2.0 * pixel_m);  // north positive
        const double nx = -dzdx, ny = -dzdy, nz = 1.0;
        const double norm = std::sqrt(nx * nx + ny * ny + nz * nz);
        const double lx = -0.5, ly = 0.5, lz = 0.7071;  // light from the north-west, 45°
        shade = std::clamp(0.35 + 0.65 * (nx * lx + ny * ly + nz * lz) / norm, 0.2, 1.0);
      }
      row[i] = {cv::saturate_cast<std::uint8_t>(src[i][0] * shade),
                cv::saturate_cast<std::uint8_t>(src[i][1] * shade),
                cv::saturate_cast<std::uint8_t>(src[i][2] * shade), 255};
    }
  }
  return encodePng(image);
}

std::string TileRenderer::tileJson(const TerrainView& view, const std::string& url_template,
                                   TileLayer layer, TileEncoding encoding,
                                   const TileOptions& options) const {
  const GridSnapshot& g = view.grid;
  nlohmann::json j;
  j["tilejson"] = "3.0.0";
  j["name"] = "terragrid terrain";
  j["scheme"] = "xyz";
  j["tiles"] = {url_template};
  j["minzoom"] = min_zoom_;
  j["maxzoom"] = native_zoom_;
  j["tileSize"] = kTileSize;
  j["layer"] = tileLayerName(layer);
  j["encoding"] = tileEncodingName(encoding);
  j["metres_per_pixel"] = pixelSize(native_zoom_);
  j["frame"] = frame_;
  j["gray16"] = {{"scale", valueScale(layer)}, {"offset", valueOffset(layer)}, {"nodata", 0}};
  j["min_confidence"] = options.min_confidence;
  if (encoding == TileEncoding::kColor && layer != TileLayer::kObstacles &&
      layer != TileLayer::kOccupancy) {
    const auto [lo, hi] = colorRange(view, layer, options);
    j["color_range"] = {lo, hi};
  }
  // The window in map metres (west, south, east, north), also before the first scan (then
  // around where the grid starts). TileJSON's `bounds` and `center` are WGS84 degrees, which
  // this local metric frame is not, so they are absent.
  // With a store the extent covers the whole map (window and store), not only the window.
  if (view.map_extent) {
    const auto& e = *view.map_extent;
    j["extent_m"] = {e[0], e[1], e[2], e[3]};
    j["center_m"] = {0.5 * (e[0] + e[2]), 0.5 * (e[1] + e[3])};
  } else {
    const double w = windowWest(g), n = windowNorth(g);
    j["extent_m"] = {w, n - g.length(), w + g.length(), n};
    j["center_m"] = {g.position.x(), g.position.y()};
  }
  j["scans"] = g.scan_count;
  j["unknown"] = "transparent";
  return j.dump();
}

}  // namespace terragrid
