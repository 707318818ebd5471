// TileRenderer: tile geometry, every encoding decoded back (real PNG decoding with OpenCV),
// unknown cells and tiles outside the window transparent, the whole-window heightmap, TileJSON.
#include <gtest/gtest.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "terragrid/tile_renderer.hpp"

namespace terragrid {
namespace {

// 16 × 16 cells of 1 m around (0, 0): x, y ∈ [−8, 8], cell edges on whole metres. Heights vary with
// both axes and go negative; cell (3, 4) was never observed and (5, 5) has no confidence.
TerrainView testView() {
  TerrainView v;
  GridSnapshot& g = v.grid;
  g.cells = 16;
  g.resolution = 1.0;
  g.position = {0.0, 0.0};
  g.initialized = true;
  g.scan_count = 7;
  const std::size_t n = 16 * 16;
  g.height.resize(n);
  g.confidence.assign(n, 0.8f);
  g.obstacles.assign(n, 0.f);
  v.grid.observed.assign(n, 1.f);
  for (int r = 0; r < 16; ++r)
    for (int c = 0; c < 16; ++c) g.height[r * 16 + c] = -2.0f + 0.37f * r + 0.113f * c * c;
  v.grid.observed[3 * 16 + 4] = 0.f;
  g.confidence[5 * 16 + 5] = 0.f;
  g.obstacles[2 * 16 + 9] = 6.f;
  return v;
}

TilesConfig tilesConfig() {
  TilesConfig t;
  t.native_zoom = 20;
  t.min_zoom = 14;
  return t;
}

cv::Mat decode(const std::vector<std::uint8_t>& png) {
  cv::Mat m = cv::imdecode(png, cv::IMREAD_UNCHANGED);
  EXPECT_FALSE(m.empty());
  return m;
}

// Decoded value and alpha of pixel (i, j), per encoding.
double decodedValue(const cv::Mat& m, int i, int j, TileEncoding e, double& alpha) {
  if (e == TileEncoding::kGray16) {
    const auto p = m.at<cv::Vec<std::uint16_t, 4>>(j, i);
    alpha = p[3] / 65535.0;
    return p[0] * TileRenderer::kHeightScale + TileRenderer::kHeightOffset;
  }
  const cv::Vec4b p = m.at<cv::Vec4b>(j, i);  // B, G, R, A
  alpha = p[3] / 255.0;
  const double R = p[2], G = p[1], B = p[0];
  if (e == TileEncoding::kTerrarium) return R * 256 + G + B / 256 - 32768;
  return -10000 + (R * 65536 + G * 256 + B) * 0.1;
}

double stepOf(TileEncoding e) {
  switch (e) {
    case TileEncoding::kTerrarium:
      return 1.0 / 256;
    case TileEncoding::kMapbox:
      return 0.1;
    case TileEncoding::kGray16:
      return TileRenderer::kHeightScale;
    default:
      return 0;
  }
}

TEST(TileRenderer, GeometryFollowsTheNativeZoom) {
  const TileRenderer r(tilesConfig(), 0.33);
  EXPECT_DOUBLE_EQ(r.pixelSize(20), 0.33);
  EXPECT_DOUBLE_EQ(r.pixelSize(18), 1.32);
  EXPECT_DOUBLE_EQ(r.pixelSize(21), 0.165);
  EXPECT_DOUBLE_EQ(r.tileSpan(20), 256 * 0.33);
}

TEST(TileRenderer, EveryNumericEncodingDecodesToTheCellHeight) {
  const TerrainView view = testView();
  const TileRenderer r(tilesConfig(), 1.0);  // one pixel = one metre at z 20; tile = 256 m
  // At z 22 a pixel is 0.25 m and a tile 64 m: tile (0, 0) holds x ∈ [0, 64), y ∈ (−64, 0].
  // Tile (−1, −1) holds x ∈ [−64, 0), y ∈ (0, 64].
  for (TileEncoding e : {TileEncoding::kTerrarium, TileEncoding::kMapbox, TileEncoding::kGray16}) {
    int known = 0, unknown = 0;
    for (long tx : {-1L, 0L}) {
      for (long ty : {-1L, 0L}) {
        const cv::Mat m = decode(r.renderTile(view, 22, tx, ty, TileLayer::kHeight, e));
        ASSERT_EQ(m.rows, 256);
        ASSERT_EQ(m.cols, 256);
        for (int j = 0; j < 256; j += 3) {
          for (int i = 0; i < 256; i += 3) {
            const double x = tx * 64.0 + (i + 0.5) * 0.25;
            const double y = -ty * 64.0 - (j + 0.5) * 0.25;
            const TerrainSample s = TileRenderer::sample(view, x, y);
            double alpha = 0;
            const double v = decodedValue(m, i, j, e, alpha);
            if (!s.known) {
              EXPECT_EQ(alpha, 0.0) << "x " << x << " y " << y;
              ++unknown;
              continue;
            }
            EXPECT_EQ(alpha, 1.0);
            EXPECT_NEAR(v, s.height, stepOf(e) / 2 + 1e-6) << tileEncodingName(e);
            ++known;
          }
        }
      }
    }
    EXPECT_GT(known, 300) << tileEncodingName(e);
    EXPECT_GT(unknown, 1000) << tileEncodingName(e);
  }
}

TEST(TileRenderer, UnobservedAndUnconfidentCellsAreTransparent) {
  const TerrainView view = testView();
  const GridSnapshot& g = view.grid;
  const Eigen::Vector2d unobserved = g.cellCentre(3, 4), unconfident = g.cellCentre(5, 5);
  const Eigen::Vector2d fine = g.cellCentre(6, 6);
  EXPECT_FALSE(TileRenderer::sample(view, unobserved.x(), unobserved.y()).known);
  EXPECT_FALSE(TileRenderer::sample(view, unconfident.x(), unconfident.y()).known);
  EXPECT_TRUE(TileRenderer::sample(view, fine.x(), fine.y()).known);
  EXPECT_FALSE(TileRenderer::sample(view, 100.0, 0.0).inside);
  // At z 20 (1 m pixels) the cell centre is the pixel centre of some pixel of some tile.
  const TileRenderer r(tilesConfig(), 1.0);
  for (const auto& [p, known] :
       {std::pair{unobserved, false}, {unconfident, false}, {fine, true}}) {
    const long tx = static_cast<long>(std::floor(p.x() / 256.0));
    const long ty = static_cast<long>(std::floor(-p.y() / 256.0));
    const int i = static_cast<int>(std::floor(p.x() - tx * 256.0));
    const int j = static_cast<int>(std::floor(-ty * 256.0 - p.y()));
    const cv::Mat m =
        decode(r.renderTile(view, 20, tx, ty, TileLayer::kHeight, TileEncoding::kColor));
    EXPECT_EQ(m.at<cv::Vec4b>(j, i)[3], known ? 255 : 0);
  }
}

TEST(TileRenderer, TilesOutsideTheWindowAreFullyTransparent) {
  const TerrainView view = testView();
  const TileRenderer r(tilesConfig(), 1.0);
  for (TileEncoding e : {TileEncoding::kTerrarium, TileEncoding::kGray16, TileEncoding::kColor}) {
    const cv::Mat m = decode(r.renderTile(view, 20, 5000, -3000, TileLayer::kHeight, e));
    ASSERT_EQ(m.rows, 256);
    std::vector<cv::Mat> channels;
    cv::split(m, channels);
    EXPECT_EQ(cv::countNonZero(channels[3]), 0);
  }
  TerrainView empty;  // before any scan
  const cv::Mat m =
      decode(r.renderTile(empty, 20, 0, 0, TileLayer::kHeight, TileEncoding::kMapbox));
  std::vector<cv::Mat> channels;
  cv::split(m, channels);
  EXPECT_EQ(cv::countNonZero(channels[3]), 0);
}

TEST(TileRenderer, ConfidenceAndObstacleLayersEncodeTheirValues) {
  const TerrainView view = testView();
  const TileRenderer r(tilesConfig(), 1.0);
  const Eigen::Vector2d p = view.grid.cellCentre(2, 9);  // 6 obstacle points
  const cv::Mat c16 =
      decode(r.renderHeightmap(view, TileLayer::kConfidence, TileEncoding::kGray16));
  const cv::Mat obs =
      decode(r.renderHeightmap(view, TileLayer::kObstacles, TileEncoding::kTerrarium));
  const int i = static_cast<int>(std::floor(p.x() - TileRenderer::windowWest(view.grid)));
  const int j = static_cast<int>(std::floor(TileRenderer::windowNorth(view.grid) - p.y()));
  const double stored = c16.at<cv::Vec<std::uint16_t, 4>>(j, i)[0];
  EXPECT_NEAR(stored * TileRenderer::valueScale(TileLayer::kConfidence), 0.8, 1e-4);
  double alpha = 0;
  EXPECT_NEAR(decodedValue(obs, i, j, TileEncoding::kTerrarium, alpha), 6.0, 1e-6);
}

TEST(TileRenderer, HeightmapIsTheWholeWindowNorthUp) {
  const TerrainView view = testView();
  const TileRenderer r(tilesConfig(), 1.0);
  const cv::Mat m = decode(r.renderHeightmap(view, TileLayer::kHeight, TileEncoding::kTerrarium));
  ASSERT_EQ(m.rows, 16);
  ASSERT_EQ(m.cols, 16);
  const double west = TileRenderer::windowWest(view.grid),
               north = TileRenderer::windowNorth(view.grid);
  EXPECT_DOUBLE_EQ(west, -8.0);
  EXPECT_DOUBLE_EQ(north, 8.0);
  for (int j = 0; j < 16; ++j) {
    for (int i = 0; i < 16; ++i) {
      const TerrainSample s = TileRenderer::sample(view, west + i + 0.5, north - j - 0.5);
      double alpha = 0;
      const double v = decodedValue(m, i, j, TileEncoding::kTerrarium, alpha);
      EXPECT_EQ(alpha, s.known ? 1.0 : 0.0);
      if (s.known) {
        EXPECT_NEAR(v, s.height, 1.0 / 512 + 1e-6);
      }
    }
  }
}

TEST(TileRenderer, TileJsonCarriesZoomsScaleAndFrame) {
  const TerrainView view = testView();
  const TileRenderer r(tilesConfig(), 1.0);
  const auto j = nlohmann::json::parse(
      r.tileJson(view, "http://h/{z}/{x}/{y}.png", TileLayer::kHeight, TileEncoding::kGray16));
  EXPECT_EQ(j["tilejson"], "3.0.0");
  EXPECT_EQ(j["tiles"][0], "http://h/{z}/{x}/{y}.png");
  EXPECT_EQ(j["maxzoom"], 20);
  EXPECT_EQ(j["minzoom"], 14);
  EXPECT_DOUBLE_EQ(j["metres_per_pixel"].get<double>(), 1.0);
  EXPECT_EQ(j["frame"], "map");
  EXPECT_DOUBLE_EQ(j["gray16"]["scale"].get<double>(), 0.01);
  EXPECT_DOUBLE_EQ(j["gray16"]["offset"].get<double>(), -327.68);
  EXPECT_DOUBLE_EQ(j["bounds"][0].get<double>(), -8.0);
  EXPECT_DOUBLE_EQ(j["bounds"][3].get<double>(), 8.0);
}

}  // namespace
}  // namespace terragrid
