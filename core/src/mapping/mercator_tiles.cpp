#include "terragrid/mercator_tiles.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "png_encode.hpp"

namespace terragrid {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kWorld = 2.0 * kPi * GeoAnchor::kEarthRadius;  // EPSG:3857 width, metres
constexpr int kTile = TileRenderer::kTileSize;
// Points per edge when a map box is turned into another CRS's rectangle: the map frame is a
// rotated (conformal) projection, so its edges stay nearly straight; 16 points bound the error
// far below a pixel at every zoom a map of a few km is seen at.
constexpr int kEdgePoints = 16;

bool isDem(TileEncoding e) { return e == TileEncoding::kTerrarium || e == TileEncoding::kMapbox; }

// Points along the edges of a box.
void edgePoints(const Box& b, std::vector<double>& x, std::vector<double>& y) {
  for (int k = 0; k <= kEdgePoints; ++k) {
    const double t = static_cast<double>(k) / kEdgePoints;
    const double bx = b[0] + t * (b[2] - b[0]), by = b[1] + t * (b[3] - b[1]);
    x.insert(x.end(), {bx, bx, b[0], b[2]});
    y.insert(y.end(), {b[1], b[3], by, by});
  }
}

Box boundsOf(const std::vector<double>& x, const std::vector<double>& y) {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  Box out{kInf, kInf, -kInf, -kInf};
  for (std::size_t i = 0; i < x.size(); ++i) {
    if (std::isnan(x[i])) continue;
    out[0] = std::min(out[0], x[i]), out[1] = std::min(out[1], y[i]);
    out[2] = std::max(out[2], x[i]), out[3] = std::max(out[3], y[i]);
  }
  return out;
}

bool intersects(const Box& a, const Box& b) {
  return a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3];
}

// Unknown pixels take the value of the nearest known one (breadth-first from all known pixels,
// 4-neighbours: deterministic, one pass). Only the RGB of DEM tiles uses it; alpha stays 0.
std::vector<float> nearestKnown(const std::vector<float>& values,
                                const std::vector<std::uint8_t>& known) {
  std::vector<float> out = values;
  std::vector<std::uint8_t> done = known;
  std::vector<int> queue;
  queue.reserve(values.size());
  for (int k = 0; k < static_cast<int>(values.size()); ++k)
    if (known[k]) queue.push_back(k);
  for (std::size_t head = 0; head < queue.size(); ++head) {
    const int k = queue[head], i = k % kTile, j = k / kTile;
    const int next[4] = {i > 0 ? k - 1 : -1, i + 1 < kTile ? k + 1 : -1, j > 0 ? k - kTile : -1,
                         j + 1 < kTile ? k + kTile : -1};
    for (int n : next) {
      if (n < 0 || done[n]) continue;
      done[n] = 1, out[n] = out[k];
      queue.push_back(n);
    }
  }
  return out;
}

}  // namespace

MercatorTiles::MercatorTiles(const GeoAnchor& anchor, const TileRenderer& renderer,
                             double resolution_m)
    : anchor_(anchor), renderer_(renderer) {
  std::vector<double> x{0.0}, y{0.0};
  anchor_.mapToLonLat(x, y);
  origin_lat_ = std::isnan(y[0]) ? 0.0 : y[0];
  const double cells_per_tile_at_0 = groundPixel(0, origin_lat_) / resolution_m;
  max_zoom_ = std::clamp(static_cast<int>(std::ceil(std::log2(cells_per_tile_at_0) - 1e-9)), 0, 24);
  min_zoom_ = std::max(0, max_zoom_ - (renderer.nativeZoom() - renderer.minZoom()));
}

int MercatorTiles::maxRequestZoom() const { return std::min(30, max_zoom_ + 8); }

bool MercatorTiles::validTile(long z, long x, long y) const {
  if (z < 0 || z > maxRequestZoom()) return false;
  const long n = 1L << z;
  return x >= 0 && x < n && y >= 0 && y < n;
}

bool MercatorTiles::servesEncoding(TileEncoding encoding) {
  return isDem(encoding) || encoding == TileEncoding::kColor;
}

Box MercatorTiles::tileBox(int z, long x, long y) {
  const double span = kWorld / std::ldexp(1.0, z);
  const double west = -kWorld / 2 + static_cast<double>(x) * span;
  const double north = kWorld / 2 - static_cast<double>(y) * span;
  return {west, north - span, west + span, north};
}

double MercatorTiles::groundPixel(int z, double lat_deg) {
  return kWorld * std::cos(lat_deg * kPi / 180.0) / (kTile * std::ldexp(1.0, z));
}

Box MercatorTiles::lonLatBoundsOf(const Box& map_box) const {
  std::vector<double> x, y;
  edgePoints(map_box, x, y);
  anchor_.mapToLonLat(x, y);
  return boundsOf(x, y);
}

Box MercatorTiles::mercatorBoxOf(const Box& map_box) const {
  std::vector<double> x, y;
  edgePoints(map_box, x, y);
  anchor_.mapToLonLat(x, y);
  for (std::size_t i = 0; i < x.size(); ++i)
    if (!std::isnan(x[i])) GeoAnchor::lonLatToWebMercator(x[i], y[i], x[i], y[i]);
  return boundsOf(x, y);
}

std::optional<Box> MercatorTiles::mapBoxOfTile(int z, long x, long y, const Box& map_extent) const {
  const Box tile = tileBox(z, x, y), map = mercatorBoxOf(map_extent);
  if (!intersects(tile, map)) return std::nullopt;
  const Box part{std::max(tile[0], map[0]), std::max(tile[1], map[1]), std::min(tile[2], map[2]),
                 std::min(tile[3], map[3])};
  std::vector<double> px, py;
  edgePoints(part, px, py);
  anchor_.webMercatorToMap(px, py);
  const Box out = boundsOf(px, py);
  if (!(out[0] <= out[2] && out[1] <= out[3])) return std::nullopt;
  return out;
}

void MercatorTiles::mapPositions(int z, const Box& tile, int i0, int i1, int j0, int j1,
                                 std::vector<double>& px, std::vector<double>& py) const {
  const double pixel = (tile[2] - tile[0]) / kTile;
  const std::size_t count = static_cast<std::size_t>(i1 - i0 + 1) * (j1 - j0 + 1);
  px.clear(), py.clear();
  px.reserve(count), py.reserve(count);
  auto exact = [&] {
    px.clear(), py.clear();
    for (int j = j0; j <= j1; ++j)
      for (int i = i0; i <= i1; ++i) {
        px.push_back(tile[0] + (i + 0.5) * pixel);
        py.push_back(tile[3] - (j + 0.5) * pixel);
      }
    anchor_.webMercatorToMap(px, py);
  };
  if (z < kInterpolatedFromZoom || count < static_cast<std::size_t>(kControl * kControl)) {
    exact();
    return;
  }
  // PROJ at the corners of 16 × 16-pixel cells, bilinear in between (see the header).
  constexpr int kStep = kTile / (kControl - 1);
  std::vector<double> cx, cy;
  for (int b = 0; b < kControl; ++b)
    for (int a = 0; a < kControl; ++a) {
      cx.push_back(tile[0] + a * kStep * pixel);
      cy.push_back(tile[3] - b * kStep * pixel);
    }
  anchor_.webMercatorToMap(cx, cy);
  for (double v : cx)
    if (std::isnan(v)) return exact();  // far from the CRS's domain: every pixel by PROJ
  for (int j = j0; j <= j1; ++j) {
    const double v = (j + 0.5) / kStep;
    const int b = std::min(static_cast<int>(v), kControl - 2);
    const double fv = v - b;
    for (int i = i0; i <= i1; ++i) {
      const double u = (i + 0.5) / kStep;
      const int a = std::min(static_cast<int>(u), kControl - 2);
      const double fu = u - a;
      const std::size_t k00 = static_cast<std::size_t>(b) * kControl + a, k01 = k00 + 1,
                        k10 = k00 + kControl, k11 = k10 + 1;
      auto mix = [&](const std::vector<double>& c) {
        return (1 - fv) * ((1 - fu) * c[k00] + fu * c[k01]) +
               fv * ((1 - fu) * c[k10] + fu * c[k11]);
      };
      px.push_back(mix(cx));
      py.push_back(mix(cy));
    }
  }
}

std::optional<std::vector<std::uint8_t>> MercatorTiles::renderTile(
    const TerrainView& view, const Box& map_extent, int z, long x, long y, TileLayer layer,
    TileEncoding encoding, const TileOptions& options) const {
  const Box tile = tileBox(z, x, y), map = mercatorBoxOf(map_extent);
  if (!intersects(tile, map)) return std::nullopt;
  // Only the pixels over the map's rectangle are transformed (at low zooms a handful).
  const double pixel = (tile[2] - tile[0]) / kTile;
  auto column = [&](double mx) { return static_cast<int>(std::floor((mx - tile[0]) / pixel)); };
  auto row = [&](double my) { return static_cast<int>(std::floor((tile[3] - my) / pixel)); };
  const int i0 = std::clamp(column(map[0]), 0, kTile - 1),
            i1 = std::clamp(column(map[2]), 0, kTile - 1);
  const int j0 = std::clamp(row(map[3]), 0, kTile - 1), j1 = std::clamp(row(map[1]), 0, kTile - 1);
  std::vector<double> px, py;
  mapPositions(z, tile, i0, i1, j0, j1, px, py);

  std::vector<float> values(kTile * kTile, 0.f);
  std::vector<std::uint8_t> known(kTile * kTile, 0);
  std::size_t n = 0, count = 0;
  for (int j = j0; j <= j1; ++j)
    for (int i = i0; i <= i1; ++i, ++n) {
      float v = 0.f;
      if (std::isnan(px[n]) ||
          !TileRenderer::layerValueAt(view, px[n], py[n], layer, options.min_confidence, v))
        continue;
      values[j * kTile + i] = v, known[j * kTile + i] = 1, ++count;
    }
  if (count == 0) return std::nullopt;

  double lon = 0.0, lat = 0.0;
  GeoAnchor::webMercatorToLonLat(0.5 * (tile[0] + tile[2]), 0.5 * (tile[1] + tile[3]), lon, lat);
  if (!isDem(encoding))
    return renderer_.encode(values, known, kTile, kTile, groundPixel(z, lat), layer, encoding, view,
                            options);
  const double offset = layer == TileLayer::kHeight ? anchor_.heightOffset() : 0.0;
  const std::vector<float> filled = nearestKnown(values, known);
  cv::Mat image(kTile, kTile, CV_8UC4);  // OpenCV order: B, G, R, A
  for (int j = 0; j < kTile; ++j) {
    auto* out = image.ptr<cv::Vec4b>(j);
    for (int i = 0; i < kTile; ++i) {
      const std::size_t k = static_cast<std::size_t>(j) * kTile + i;
      const std::uint32_t rgb = TileRenderer::demRgb(filled[k] + offset, encoding);
      out[i] = {static_cast<std::uint8_t>(rgb & 0xff), static_cast<std::uint8_t>((rgb >> 8) & 0xff),
                static_cast<std::uint8_t>(rgb >> 16),
                static_cast<std::uint8_t>(known[k] ? 255 : 0)};
    }
  }
  return encodePng(image);
}

std::string MercatorTiles::tileJson(const TerrainView& view, const Box& map_extent,
                                    const std::string& url_template, TileLayer layer,
                                    TileEncoding encoding, const TileOptions& options) const {
  const Box b = lonLatBoundsOf(map_extent);
  std::vector<double> cx{0.5 * (map_extent[0] + map_extent[2])},
      cy{0.5 * (map_extent[1] + map_extent[3])};
  anchor_.mapToLonLat(cx, cy);
  // The zoom MapLibre opens at: the whole extent in about 2 tiles across.
  const double span_m = std::max(map_extent[2] - map_extent[0], map_extent[3] - map_extent[1]);
  const int fit = static_cast<int>(
      std::floor(std::log2(groundPixel(0, origin_lat_) * kTile * 2.0 / std::max(span_m, 1.0))));
  nlohmann::json j;
  j["tilejson"] = "3.0.0";
  j["name"] = "terragrid terrain (Web Mercator)";
  j["scheme"] = "xyz";
  j["tiles"] = {url_template};
  j["minzoom"] = min_zoom_;
  j["maxzoom"] = max_zoom_;
  j["tileSize"] = kTile;
  j["bounds"] = {b[0], b[1], b[2], b[3]};
  j["center"] = {cx[0], cy[0], std::clamp(fit, min_zoom_, max_zoom_)};
  j["encoding"] = tileEncodingName(encoding);
  j["layer"] = tileLayerName(layer);
  j["crs"] = "EPSG:3857";
  j["map_crs"] = {{"name", anchor_.crsName()},
                  {"definition", anchor_.crsDefinition()},
                  {"map_to_crs", anchor_.mapToCrs()}};
  j["height_offset_m"] =
      layer == TileLayer::kHeight && isDem(encoding) ? anchor_.heightOffset() : 0.0;
  j["min_confidence"] = options.min_confidence;
  if (encoding == TileEncoding::kColor && layer != TileLayer::kObstacles) {
    const auto [lo, hi] = TileRenderer::colorRange(view, layer, options);
    j["color_range"] = {lo, hi};
  }
  j["extent_m"] = {map_extent[0], map_extent[1], map_extent[2], map_extent[3]};
  j["center_m"] = {0.5 * (map_extent[0] + map_extent[2]), 0.5 * (map_extent[1] + map_extent[3])};
  j["scans"] = view.grid.scan_count;
  j["unknown"] = "404 for a tile without known pixels; alpha 0 for an unknown pixel";
  return j.dump();
}

}  // namespace terragrid
