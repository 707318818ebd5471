// GeoAnchor (map.geo) and the Web-Mercator tiles: PROJ's answers against closed formulas that do
// not use PROJ (a local ellipsoidal approximation near the origin, exact points of UTM), the
// bilinear pixel positions against PROJ per pixel, tiles decoded with OpenCV, the config keys.
#include <gtest/gtest.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "terragrid/config.hpp"
#include "terragrid/geo_anchor.hpp"
#include "terragrid/mercator_tiles.hpp"

namespace terragrid {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;

GeoConfig originAt(double lat, double lon, double alt, double heading) {
  GeoConfig g;
  g.mode = "origin";
  g.origin_lat_deg = lat, g.origin_lon_deg = lon, g.origin_alt_m = alt;
  g.origin_heading_deg = heading;
  return g;
}

// WGS84 of a point `east`, `north` metres from (lat, lon): the ellipsoid's radii of curvature at
// the origin. Its error grows as d²·tan(lat)/(2R): about 5e-9° (0.5 mm) at 80 m.
void localLonLat(double lat, double lon, double east, double north, double& out_lon,
                 double& out_lat) {
  const double a = 6378137.0, f = 1.0 / 298.257223563, e2 = f * (2 - f);
  const double s = std::sin(lat * kDeg), w = std::sqrt(1 - e2 * s * s);
  const double meridian = a * (1 - e2) / (w * w * w), normal = a / w;
  out_lat = lat + north / meridian / kDeg;
  out_lon = lon + east / (normal * std::cos(lat * kDeg)) / kDeg;
}

TEST(GeoAnchor, OriginModeMapsAxesByHeading) {
  for (double heading : {90.0, 0.0, 60.0, 235.0}) {
    const GeoAnchor anchor(originAt(48.137, 11.575, 520.0, heading));
    EXPECT_DOUBLE_EQ(anchor.heightOffset(), 520.0);
    std::vector<double> x{0.0, 80.0, 0.0, -35.0}, y{0.0, 0.0, 80.0, 52.0};
    const auto mx = x, my = y;
    anchor.mapToLonLat(x, y);
    const double h = heading * kDeg;
    for (std::size_t i = 0; i < x.size(); ++i) {
      // +x at bearing `heading`, +y 90° to its left.
      const double east = mx[i] * std::sin(h) - my[i] * std::cos(h);
      const double north = mx[i] * std::cos(h) + my[i] * std::sin(h);
      double lon = 0, lat = 0;
      localLonLat(48.137, 11.575, east, north, lon, lat);
      EXPECT_NEAR(x[i], lon, 1e-8) << "heading " << heading << " point " << i;  // 1 mm
      EXPECT_NEAR(y[i], lat, 1e-8) << "heading " << heading << " point " << i;
    }
  }
}

TEST(GeoAnchor, WebMercatorRoundTrip) {
  const GeoAnchor anchor(originAt(-33.86, 151.21, 12.0, 17.0));
  std::vector<double> x{0.0, 50.0, -120.0, 300.0}, y{0.0, -40.0, 75.0, 300.0};
  const auto mx = x, my = y;
  anchor.mapToLonLat(x, y);
  for (std::size_t i = 0; i < x.size(); ++i) GeoAnchor::lonLatToWebMercator(x[i], y[i], x[i], y[i]);
  anchor.webMercatorToMap(x, y);
  for (std::size_t i = 0; i < x.size(); ++i) {
    EXPECT_NEAR(x[i], mx[i], 1e-6);
    EXPECT_NEAR(y[i], my[i], 1e-6);
  }
  double lon = 0, lat = 0, wx = 0, wy = 0;
  GeoAnchor::lonLatToWebMercator(151.21, -33.86, wx, wy);
  GeoAnchor::webMercatorToLonLat(wx, wy, lon, lat);
  EXPECT_NEAR(lon, 151.21, 1e-12);
  EXPECT_NEAR(lat, -33.86, 1e-12);
}

TEST(GeoAnchor, EpsgModeIsCrsMinusOffset) {
  GeoConfig g;
  g.mode = "epsg";
  g.epsg = 32632;  // UTM 32N: central meridian 9°E, k0 0.9996, false easting 500 km
  g.offset_easting_m = 500000.0, g.offset_northing_m = 0.0, g.offset_up_m = 88.0;
  const GeoAnchor anchor(g);
  EXPECT_NE(anchor.crsWkt().find("UTM zone 32N"), std::string::npos) << anchor.crsWkt();
  EXPECT_NE(anchor.crsWkt().find("32632"), std::string::npos);
  EXPECT_DOUBLE_EQ(anchor.heightOffset(), 88.0);
  // On the equator at the central meridian: exactly (9°, 0°); 60 m east / north of it by the
  // radii of curvature scaled by k0.
  std::vector<double> x{0.0, 60.0, 0.0}, y{0.0, 0.0, 60.0};
  anchor.mapToLonLat(x, y);
  EXPECT_NEAR(x[0], 9.0, 1e-12);
  EXPECT_NEAR(y[0], 0.0, 1e-12);
  const double a = 6378137.0, f = 1.0 / 298.257223563, e2 = f * (2 - f), k0 = 0.9996;
  EXPECT_NEAR(x[1], 9.0 + 60.0 / (k0 * a) / kDeg, 1e-10);
  EXPECT_NEAR(y[2], 60.0 / (k0 * a * (1 - e2)) / kDeg, 1e-10);
}

TEST(GeoAnchor, RefusesWhatIsNotAProjectedMetricCrs) {
  GeoConfig g;
  g.mode = "epsg";
  g.epsg = 4326;  // geographic: degrees
  EXPECT_THROW(GeoAnchor{g}, GeoAnchorError);
  g.epsg = 999998;  // no such code
  EXPECT_THROW(GeoAnchor{g}, GeoAnchorError);
  g.epsg = 2264;  // NAD83 / North Carolina (ftUS): projected, but in feet
  EXPECT_THROW(GeoAnchor{g}, GeoAnchorError);
  EXPECT_EQ(GeoAnchor::fromConfig(GeoConfig{}), nullptr);  // mode none: no anchor
}

TEST(GeoConfigKeys, NestedKeysAndOneModeOnly) {
  Config c;
  applyConfigJson(c,
                  R"({"map": {"geo": {"mode": "origin", "origin": {"lat_deg": 48.1,
                      "lon_deg": 11.5, "alt_m": 520, "heading_deg": 30}}}})",
                  "test");
  EXPECT_EQ(c.map.geo.mode, "origin");
  EXPECT_DOUBLE_EQ(c.map.geo.origin_lat_deg, 48.1);
  EXPECT_DOUBLE_EQ(c.map.geo.origin_heading_deg, 30.0);
  const auto dumped = nlohmann::json::parse(configToJson(c));
  EXPECT_DOUBLE_EQ(dumped["map"]["geo"]["origin"]["alt_m"].get<double>(), 520.0);

  auto refused = [](const std::string& text) {
    Config d;
    EXPECT_THROW(applyConfigJson(d, text, "test"), ConfigError) << text;
  };
  refused(R"({"map": {"geo": {"origin": {"lat_deg": 48.1}}}})");      // mode none
  refused(R"({"map": {"geo": {"mode": "origin", "epsg": 32632}}})");  // other mode's key
  refused(R"({"map": {"geo": {"mode": "epsg"}}})");                   // no code
  refused(R"({"map": {"geo": {"mode": "epsg", "epsg": 32632, "origin": {"alt_m": 3}}}})");
  refused(R"({"map": {"geo": {"mode": "utm"}}})");
  refused(R"({"map": {"geo": {"mode": "origin", "origin": {"lat_deg": 86}}}})");
  refused(R"({"map": {"geo": {"mode": "origin", "origin": {"latitude": 4}}}})");
  Config e;
  EXPECT_NO_THROW(applyConfigJson(
      e, R"({"map": {"geo": {"mode": "epsg", "epsg": 32632, "offset": {"easting_m": 691000}}}})",
      "test"));
}

// A 40 × 40 m window of 0.5 m cells around the map origin, heights a tilted plane.
TerrainView planeView() {
  TerrainView v;
  GridSnapshot& g = v.grid;
  g.cells = 80, g.resolution = 0.5, g.position = {0.0, 0.0}, g.initialized = true;
  const std::size_t n = 80 * 80;
  g.height.resize(n), g.confidence.assign(n, 0.9f), g.obstacles.assign(n, 0.f);
  g.observed.assign(n, 1.f);
  for (int r = 0; r < 80; ++r)
    for (int c = 0; c < 80; ++c) {
      const Eigen::Vector2d p = g.cellCentre(r, c);
      g.height[r * 80 + c] = static_cast<float>(1.0 + 0.05 * p.x() - 0.02 * p.y());
    }
  return v;
}

// The tile (x, y) at zoom z holding a WGS84 point.
void tileOf(double lon, double lat, int z, long& x, long& y) {
  double wx = 0, wy = 0;
  GeoAnchor::lonLatToWebMercator(lon, lat, wx, wy);
  const double world = 2 * kPi * GeoAnchor::kEarthRadius, n = std::ldexp(1.0, z);
  x = static_cast<long>(std::floor((wx + world / 2) / world * n));
  y = static_cast<long>(std::floor((world / 2 - wy) / world * n));
}

TEST(MercatorTiles, InterpolatedPixelPositionsMatchProj) {
  const GeoAnchor anchor(originAt(61.5, 23.8, 100.0, 75.0));  // high latitude: most distortion
  TilesConfig tc;
  const TileRenderer renderer(tc, 0.33);
  const MercatorTiles tiles(anchor, renderer, 0.33);
  for (int z : {MercatorTiles::kInterpolatedFromZoom, 15, 19}) {
    long x = 0, y = 0;
    tileOf(23.8, 61.5, z, x, y);
    const Box box = MercatorTiles::tileBox(z, x, y);
    std::vector<double> ix, iy, ex, ey;
    tiles.mapPositions(z, box, 0, 255, 0, 255, ix, iy);
    tiles.exactMapPositions(box, 0, 255, 0, 255, ex, ey);
    ASSERT_EQ(ix.size(), 65536u);
    double worst = 0;
    for (std::size_t k = 0; k < ix.size(); ++k)
      worst = std::max(worst, std::hypot(ix[k] - ex[k], iy[k] - ey[k]));
    EXPECT_LT(worst, 0.01) << "zoom " << z;
  }
}

TEST(MercatorTiles, ZoomsBoundsAndDecodedHeights) {
  const GeoAnchor anchor(originAt(48.137, 11.575, 520.0, 90.0));
  TilesConfig tc;  // native 20, min 14
  const TileRenderer renderer(tc, 0.5);
  const MercatorTiles tiles(anchor, renderer, 0.5);
  // Ground pixel at 48.137°: 156543 · cos φ / 2^z m; 0.5 m cells → zoom 18 (0.40 m).
  EXPECT_EQ(tiles.maxZoom(), 18);
  EXPECT_EQ(tiles.minZoom(), 12);
  EXPECT_LE(MercatorTiles::groundPixel(18, 48.137), 0.5);
  EXPECT_GT(MercatorTiles::groundPixel(17, 48.137), 0.5);
  EXPECT_FALSE(tiles.validTile(3, 8, 0));
  EXPECT_FALSE(tiles.validTile(-1, 0, 0));
  EXPECT_FALSE(tiles.validTile(tiles.maxRequestZoom() + 1, 0, 0));
  EXPECT_TRUE(tiles.validTile(0, 0, 0));

  const TerrainView view = planeView();
  const Box extent{-20.0, -20.0, 20.0, 20.0};
  const Box b = tiles.lonLatBoundsOf(extent);
  double lon = 0, lat = 0;
  localLonLat(48.137, 11.575, -20.0, -20.0, lon, lat);
  EXPECT_NEAR(b[0], lon, 1e-8);
  EXPECT_NEAR(b[1], lat, 1e-8);
  localLonLat(48.137, 11.575, 20.0, 20.0, lon, lat);
  EXPECT_NEAR(b[2], lon, 1e-8);
  EXPECT_NEAR(b[3], lat, 1e-8);

  long x = 0, y = 0;
  tileOf(11.575, 48.137, 18, x, y);
  for (TileEncoding e : {TileEncoding::kTerrarium, TileEncoding::kMapbox}) {
    const auto png = tiles.renderTile(view, extent, 18, x, y, TileLayer::kHeight, e, {});
    ASSERT_TRUE(png.has_value());
    const cv::Mat m = cv::imdecode(*png, cv::IMREAD_UNCHANGED);
    ASSERT_EQ(m.type(), CV_8UC4);
    const Box tile = MercatorTiles::tileBox(18, x, y);
    const double pixel = (tile[2] - tile[0]) / 256;
    int known = 0, unknown = 0;
    for (int j = 0; j < 256; j += 5)
      for (int i = 0; i < 256; i += 5) {
        const cv::Vec4b p = m.at<cv::Vec4b>(j, i);  // B, G, R, A
        const double rgb = p[2] * 65536.0 + p[1] * 256.0 + p[0];
        const double v =
            e == TileEncoding::kTerrarium ? rgb / 256.0 - 32768.0 : -10000.0 + rgb * 0.1;
        std::vector<double> px{tile[0] + (i + 0.5) * pixel}, py{tile[3] - (j + 0.5) * pixel};
        anchor.webMercatorToMap(px, py);
        float h = 0.f;
        const bool inside =
            TileRenderer::layerValueAt(view, px[0], py[0], TileLayer::kHeight, 1e-4, h);
        if (!inside) {
          EXPECT_EQ(p[3], 0) << i << "," << j;
          ++unknown;
          continue;
        }
        EXPECT_EQ(p[3], 255) << i << "," << j;
        EXPECT_NEAR(v, h + 520.0, e == TileEncoding::kTerrarium ? 1.0 / 256 : 0.051);
        ++known;
      }
    EXPECT_GT(known, 100);
    EXPECT_GT(unknown, 100);  // the tile reaches beyond the 40 m window
  }
  // A tile away from the map: no image (the route answers 404).
  EXPECT_FALSE(
      tiles.renderTile(view, extent, 18, x + 3, y, TileLayer::kHeight, TileEncoding::kTerrarium, {})
          .has_value());
  EXPECT_FALSE(tiles.mapBoxOfTile(18, x + 3, y, extent).has_value());
  const auto tj = nlohmann::json::parse(tiles.tileJson(
      view, extent, "u/{z}/{x}/{y}.png", TileLayer::kHeight, TileEncoding::kTerrarium, {}));
  EXPECT_EQ(tj["bounds"].size(), 4u);
  EXPECT_NEAR(tj["center"][0].get<double>(), 11.575, 1e-9);
  EXPECT_NEAR(tj["center"][1].get<double>(), 48.137, 1e-9);
  EXPECT_EQ(tj["maxzoom"], 18);
  EXPECT_EQ(tj["encoding"], "terrarium");
}

}  // namespace
}  // namespace terragrid
