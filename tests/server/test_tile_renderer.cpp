// TileRenderer: tile geometry, every encoding decoded back (real PNG decoding with OpenCV),
// unknown cells and tiles outside the window transparent, the whole-window heightmap, TileJSON.
#include <gtest/gtest.h>

#include <cmath>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include <opencv2/imgproc.hpp>
#include <sstream>

#include "terragrid/png_chunks.hpp"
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
    // One 16-bit gray band; 0 is unknown.
    EXPECT_EQ(m.type(), CV_16UC1);
    const std::uint16_t s = m.at<std::uint16_t>(j, i);
    alpha = s == 0 ? 0.0 : 1.0;
    return s * TileRenderer::kHeightScale + TileRenderer::kHeightOffset;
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
    // gray16 has no alpha: its unknown value is 0.
    EXPECT_EQ(cv::countNonZero(channels.size() == 4 ? channels[3] : channels[0]), 0);
  }
  TerrainView empty;  // before any scan
  const cv::Mat m =
      decode(r.renderTile(empty, 20, 0, 0, TileLayer::kHeight, TileEncoding::kMapbox));
  std::vector<cv::Mat> channels;
  cv::split(m, channels);
  EXPECT_EQ(cv::countNonZero(channels[3]), 0);
}

// The renderer keeps its tiles' buffers for the next tile (scratch_pool.hpp): a tile with known
// pixels, then one outside the window, is answered as a fresh renderer answers it.
TEST(TileRenderer, AKeptBufferCarriesNothingIntoTheNextTile) {
  const TerrainView view = testView();
  const TileRenderer used(tilesConfig(), 1.0);
  for (TileEncoding e : {TileEncoding::kTerrarium, TileEncoding::kGray16, TileEncoding::kColor}) {
    const cv::Mat known = decode(used.renderTile(view, 20, 0, 0, TileLayer::kHeight, e));
    std::vector<cv::Mat> channels;
    cv::split(known, channels);
    ASSERT_GT(cv::countNonZero(channels.size() == 4 ? channels[3] : channels[0]), 0)
        << "the first tile has no known pixel: no test";
    const TileRenderer fresh(tilesConfig(), 1.0);
    EXPECT_EQ(used.renderTile(view, 20, 5000, -3000, TileLayer::kHeight, e),
              fresh.renderTile(view, 20, 5000, -3000, TileLayer::kHeight, e))
        << tileEncodingName(e);
  }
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
  ASSERT_EQ(c16.type(), CV_16UC1);
  const double stored = c16.at<std::uint16_t>(j, i);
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
  // The window in metres under its own keys; TileJSON's WGS84 `bounds`/`center` are absent.
  EXPECT_FALSE(j.contains("bounds"));
  EXPECT_FALSE(j.contains("center"));
  ASSERT_EQ(j["extent_m"].size(), 4u);
  EXPECT_DOUBLE_EQ(j["extent_m"][0].get<double>(), -8.0);
  EXPECT_DOUBLE_EQ(j["extent_m"][1].get<double>(), -8.0);
  EXPECT_DOUBLE_EQ(j["extent_m"][2].get<double>(), 8.0);
  EXPECT_DOUBLE_EQ(j["extent_m"][3].get<double>(), 8.0);
  EXPECT_EQ(j["gray16"]["nodata"], 0);
}

// The chunks of a PNG in file order: type and data.
std::vector<std::pair<std::string, std::string>> pngChunks(const std::vector<std::uint8_t>& png) {
  std::vector<std::pair<std::string, std::string>> out;
  std::size_t at = 8;
  while (at + 12 <= png.size()) {
    const std::uint32_t n = (std::uint32_t{png[at]} << 24) | (std::uint32_t{png[at + 1]} << 16) |
                            (std::uint32_t{png[at + 2]} << 8) | png[at + 3];
    out.emplace_back(std::string(png.begin() + at + 4, png.begin() + at + 8),
                     std::string(png.begin() + at + 8, png.begin() + at + 8 + n));
    at += 12 + n;
  }
  return out;
}

// gray16 is what GIS tools read as one band: 16-bit grayscale (colour type 0), a tRNS chunk
// making 0 (unknown) transparent, and the scale and offset as text, all before the image data.
TEST(TileRenderer, Gray16IsOneGrayBandWithNoDataAndItsScaleAsText) {
  const TerrainView view = testView();
  const TileRenderer r(tilesConfig(), 1.0);
  const auto png = r.renderHeightmap(view, TileLayer::kHeight, TileEncoding::kGray16);
  ASSERT_GT(png.size(), 26u);
  EXPECT_EQ(png[24], 16);  // bit depth
  EXPECT_EQ(png[25], 0);   // colour type 0: grayscale, no alpha
  const auto chunks = pngChunks(png);
  std::map<std::string, std::string> text;
  bool trns_before_idat = false, seen_idat = false;
  for (const auto& [type, data] : chunks) {
    if (type == "IDAT") seen_idat = true;
    if (type == "tRNS") trns_before_idat = !seen_idat && data == std::string("\0\0", 2);
    if (type == "tEXt" && !seen_idat) {
      const std::size_t nul = data.find('\0');
      text[data.substr(0, nul)] = data.substr(nul + 1);
    }
  }
  EXPECT_TRUE(trns_before_idat);
  EXPECT_EQ(text["scale"], "0.01");
  EXPECT_EQ(text["offset"], "-327.68");
  EXPECT_EQ(text["layer"], "height");
  const cv::Mat m = decode(png);
  ASSERT_EQ(m.type(), CV_16UC1);
  // The never-observed cell (3, 4) is 0; every known one is at least 1.
  const Eigen::Vector2d p = view.grid.cellCentre(3, 4);
  const int i = static_cast<int>(std::floor(p.x() - TileRenderer::windowWest(view.grid)));
  const int j = static_cast<int>(std::floor(TileRenderer::windowNorth(view.grid) - p.y()));
  EXPECT_EQ(m.at<std::uint16_t>(j, i), 0);
  EXPECT_EQ(cv::countNonZero(m), 16 * 16 - 2);
  // Obstacle counts: stored = count + 1, so a cell without obstacles is not unknown.
  const cv::Mat obs = decode(r.renderHeightmap(view, TileLayer::kObstacles, TileEncoding::kGray16));
  EXPECT_EQ(cv::countNonZero(obs), 16 * 16 - 2);
  EXPECT_DOUBLE_EQ(TileRenderer::valueScale(TileLayer::kObstacles) * 1 +
                       TileRenderer::valueOffset(TileLayer::kObstacles),
                   0.0);
}

TEST(PngChunks, ChunksCarryTheStandardCrc) {
  const TerrainView view = testView();
  const TileRenderer r(tilesConfig(), 1.0);
  const auto plain = r.renderHeightmap(view, TileLayer::kHeight, TileEncoding::kTerrarium);
  EXPECT_THROW(withPngChunks(plain, true, 0, {}), std::invalid_argument);  // RGBA: no gray tRNS
  const auto png = withPngChunks(plain, false, 0, {{"scale", "0.01"}});
  // Signature 8 + IHDR 25, then the new chunk: length 10, "tEXt", "scale\00.01", CRC.
  const std::vector<std::uint8_t> crc(png.begin() + 33 + 8 + 10, png.begin() + 33 + 8 + 10 + 4);
  EXPECT_EQ(crc, (std::vector<std::uint8_t>{0xca, 0xc8, 0x54, 0x87}));  // zlib.crc32
  EXPECT_FALSE(decode(png).empty());
  EXPECT_THROW(withPngChunks({1, 2, 3}, false, 0, {}), std::invalid_argument);
}

// min_confidence: cells below it are unknown (transparent), in tiles, the heightmap and samples.
TEST(TileRenderer, MinConfidenceHidesWeakCells) {
  TerrainView view = testView();
  view.grid.confidence[7 * 16 + 7] = 0.05f;
  const TileRenderer r(tilesConfig(), 1.0);
  TileOptions strict;
  strict.min_confidence = 0.1;
  const cv::Mat all = decode(r.renderHeightmap(view, TileLayer::kHeight, TileEncoding::kGray16));
  const cv::Mat trusted =
      decode(r.renderHeightmap(view, TileLayer::kHeight, TileEncoding::kGray16, strict));
  EXPECT_EQ(cv::countNonZero(all) - cv::countNonZero(trusted), 1);
  const Eigen::Vector2d p = view.grid.cellCentre(7, 7);
  EXPECT_TRUE(TileRenderer::sample(view, p.x(), p.y()).known);
  EXPECT_FALSE(TileRenderer::sample(view, p.x(), p.y(), 0.1).known);
  // The same on the tile that holds the cell (native zoom: one 1 m pixel per cell).
  const long tx = static_cast<long>(std::floor(p.x() / 256.0));
  const long ty = static_cast<long>(std::floor(-p.y() / 256.0));
  const cv::Mat t_all =
      decode(r.renderTile(view, 20, tx, ty, TileLayer::kHeight, TileEncoding::kTerrarium));
  const cv::Mat t_strict =
      decode(r.renderTile(view, 20, tx, ty, TileLayer::kHeight, TileEncoding::kTerrarium, strict));
  std::vector<cv::Mat> a, b;
  cv::split(t_all, a);
  cv::split(t_strict, b);
  EXPECT_EQ(cv::countNonZero(a[3]) - cv::countNonZero(b[3]), 1);
}

// encoding=color with a range: a height has the same colour whatever else the window holds.
TEST(TileRenderer, ColorRangeGivenByTheRequestFixesTheMeaningOfAColour) {
  TerrainView low = testView(), high = testView();
  high.grid.height[0] = 500.f;  // one far higher cell stretches a window-relative ramp
  const TileRenderer r(tilesConfig(), 1.0);
  TileOptions fixed;
  fixed.color_min = -5.0;
  fixed.color_max = 30.0;
  const auto lo_range = TileRenderer::colorRange(low, TileLayer::kHeight, {});
  const auto hi_range = TileRenderer::colorRange(high, TileLayer::kHeight, {});
  EXPECT_NE(lo_range.second, hi_range.second);
  EXPECT_EQ(TileRenderer::colorRange(high, TileLayer::kHeight, fixed), std::make_pair(-5.0, 30.0));
  const cv::Mat a = decode(r.renderHeightmap(low, TileLayer::kHeight, TileEncoding::kColor, fixed));
  const cv::Mat b =
      decode(r.renderHeightmap(high, TileLayer::kHeight, TileEncoding::kColor, fixed));
  const cv::Mat c = decode(r.renderHeightmap(high, TileLayer::kHeight, TileEncoding::kColor));
  EXPECT_EQ(a.at<cv::Vec4b>(8, 8), b.at<cv::Vec4b>(8, 8));
  EXPECT_NE(a.at<cv::Vec4b>(8, 8), c.at<cv::Vec4b>(8, 8));
}

// The obstacle overlay's colour is nowhere on the height ramp.
TEST(TileRenderer, ObstaclesAreDrawnInAColourOutsideTheRamp) {
  const TerrainView view = testView();
  const TileRenderer r(tilesConfig(), 1.0);
  const cv::Mat obs = decode(r.renderHeightmap(view, TileLayer::kObstacles, TileEncoding::kColor));
  const Eigen::Vector2d p = view.grid.cellCentre(2, 9);
  const int i = static_cast<int>(std::floor(p.x() - TileRenderer::windowWest(view.grid)));
  const int j = static_cast<int>(std::floor(TileRenderer::windowNorth(view.grid) - p.y()));
  const cv::Vec4b o = obs.at<cv::Vec4b>(j, i);
  ASSERT_GT(o[3], 0);
  cv::Mat levels(1, 256, CV_8UC1), ramp;
  for (int k = 0; k < 256; ++k) levels.at<std::uint8_t>(0, k) = static_cast<std::uint8_t>(k);
  cv::applyColorMap(levels, ramp, cv::COLORMAP_TURBO);
  double nearest = 1e9;
  for (int k = 0; k < 256; ++k) {
    const cv::Vec3b q = ramp.at<cv::Vec3b>(0, k);
    double d = 0;
    for (int ch = 0; ch < 3; ++ch) d += std::pow(double(q[ch]) - double(o[ch]), 2.0);
    nearest = std::min(nearest, std::sqrt(d));
  }
  EXPECT_GT(nearest, 120.0) << "obstacle colour too close to the height ramp";
}

// The world file places the heightmap: pixel size, no rotation, the upper-left pixel's centre.
TEST(TileRenderer, WorldFilePlacesTheHeightmap) {
  const TerrainView view = testView();
  std::istringstream in(TileRenderer::worldFile(view.grid));
  std::vector<double> v;
  for (double d; in >> d;) v.push_back(d);
  ASSERT_EQ(v.size(), 6u);
  EXPECT_EQ(v, (std::vector<double>{1.0, 0.0, 0.0, -1.0, -7.5, 7.5}));
}

// Before the first scan the extent is there (never null), around where the grid starts.
TEST(TileRenderer, TileJsonExtentIsNeverNull) {
  TerrainView view = testView();
  view.grid.initialized = false;
  const TileRenderer r(tilesConfig(), 1.0);
  const auto j = nlohmann::json::parse(
      r.tileJson(view, "http://h/{z}/{x}/{y}.png", TileLayer::kHeight, TileEncoding::kColor));
  ASSERT_TRUE(j["extent_m"].is_array());
  for (const auto& v : j["extent_m"]) EXPECT_TRUE(v.is_number());
  EXPECT_FALSE(j.contains("bounds"));
}

}  // namespace
}  // namespace terragrid
