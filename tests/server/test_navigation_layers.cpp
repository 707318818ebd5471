// The navigation layers of core (issue 16): terrain analysis on surfaces whose slope, roughness
// and steps are known in closed form; the occupancy grid from voxels over a sloped terrain (height
// above the terrain, not absolute z); the ROS map files read back; the occupied leaves of a real
// octree's .bt; a navigation tile decoded from its PNG.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "terragrid/obstacle_octree.hpp"
#include "terragrid/occupancy_grid.hpp"
#include "terragrid/occupancy_map_files.hpp"
#include "terragrid/octree_file_voxels.hpp"
#include "terragrid/terrain_analysis.hpp"
#include "terragrid/tile_renderer.hpp"
#include "terragrid/view_raster.hpp"

namespace terragrid {
namespace {

constexpr double kPi = 3.14159265358979323846;

// A raster of `n` × `n` samples of `spacing` m, west/north edges at 0 / n·spacing, heights h(x, y).
template <typename F>
HeightRaster raster(int n, double spacing, F&& h) {
  HeightRaster r;
  r.grid = {0.0, n * spacing, spacing, n, n};
  r.height.resize(r.grid.size());
  r.known.assign(r.grid.size(), 1);
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i)
      r.height[r.grid.index(i, j)] = static_cast<float>(h(r.grid.x(i), r.grid.y(j)));
  return r;
}

TraversabilityConfig limits() { return TraversabilityConfig{}; }  // 1.4 m, 2 m, 30°, 0.2 m, 0.1 m

TEST(TerrainAnalysis, PlaneOfAnyAngleHasItsSlopeAndNoStepOrRoughness) {
  for (const double deg : {0.0, 10.0, 25.0, 40.0}) {
    const double g = std::tan(deg * kPi / 180.0);
    // Downhill towards the south-west, so both gradient components count.
    const auto r =
        raster(20, 0.33, [&](double x, double y) { return 3.0 + g * (0.6 * x + 0.8 * y); });
    const int m = analysisMargin(0.33, limits());
    const TerrainAnalysis a = analyseTerrain(r, limits(), m);
    ASSERT_EQ(a.grid.columns, 20 - 2 * m);
    for (std::size_t k = 0; k < a.grid.size(); ++k) {
      ASSERT_TRUE(a.known[k]);
      EXPECT_NEAR(a.slope_deg[k], deg, 1e-3) << deg;
      EXPECT_NEAR(a.step_m[k], 0.0, 1e-4) << deg;
      EXPECT_NEAR(a.roughness_m[k], 0.0, 1e-4) << deg;
    }
    const float t = a.traversability[0];
    if (deg >= 30.0) {
      EXPECT_EQ(t, 0.f);
    } else {
      EXPECT_NEAR(t, 1.0 - deg / 30.0, 1e-3);
    }
  }
}

TEST(TerrainAnalysis, CurbIsAStepOnlyWhereItRuns) {
  // A 15 cm curb along x = 3.3 m on a road sloping 5 % along the curb (cells 0.33 m; the curb
  // between columns 9 and 10).
  const auto r =
      raster(30, 0.33, [](double x, double y) { return (x > 3.3 ? 0.15 : 0.0) + 0.05 * y; });
  const TraversabilityConfig c = limits();
  const int m = analysisMargin(0.33, c);
  EXPECT_EQ(m, 6);  // step_radius_m 2.0 → 6 cells each way
  const TerrainAnalysis a = analyseTerrain(r, c, m);
  for (int j = 0; j < a.grid.rows; ++j)
    for (int i = 0; i < a.grid.columns; ++i) {
      const std::size_t k = a.grid.index(i, j);
      const double x = a.grid.x(i);
      if (std::abs(x - 3.3) < 0.2) {  // the two cells on either side of the curb
        EXPECT_NEAR(a.step_m[k], 0.15, 1e-4) << x;
        EXPECT_LT(a.traversability[k], 0.26f) << x;
      } else if (std::abs(x - 3.3) > 0.4) {
        EXPECT_NEAR(a.step_m[k], 0.0, 1e-4) << x;
      }
      // Beyond the plane's radius (1.4 m) only the 5 % slope (2.86°) counts.
      if (std::abs(x - 3.3) > 1.5) {
        EXPECT_NEAR(a.traversability[k], 1.0 - 2.86 / 30, 0.01) << x;
      }
    }
}

TEST(TerrainAnalysis, ACurbSpreadOverCellsIsOneStep) {
  // What the terrain grid makes of a curb: 15 cm over four cells (1.3 m), flat on both sides.
  const auto r = raster(
      30, 0.33, [](double x, double) { return std::clamp((x - 3.3) / 1.32, 0.0, 1.0) * 0.15; });
  const TerrainAnalysis a = analyseTerrain(r, limits(), analysisMargin(0.33, limits()));
  double most = 0.0;
  for (int i = 0; i < a.grid.columns; ++i) {
    const double x = a.grid.x(i), step = a.step_m[a.grid.index(i, 10)];
    if (x > 3.3 && x < 4.62) {
      EXPECT_GT(step, 0.14) << x;  // every cell of the ramp
    }
    if (x < 2.9 || x > 5.0) {
      EXPECT_NEAR(step, 0.0, 1e-6) << x;
    }
    most = std::max(most, step);
  }
  EXPECT_NEAR(most, 0.15, 1e-4);
}

TEST(TerrainAnalysis, RoughnessIsTheRmsAboutThePlane) {
  // A checkerboard of ±2 cm: RMS 2 cm about the plane z = 0 (the fit of a symmetric pattern).
  const auto r = raster(21, 0.33, [](double x, double y) {
    const int s =
        (static_cast<int>(std::floor(x / 0.33)) + static_cast<int>(std::floor(y / 0.33))) & 1;
    return s ? 0.02 : -0.02;
  });
  TraversabilityConfig c = limits();
  c.radius_m = 0.7;
  c.step_radius_m = 0.7;
  const TerrainAnalysis a = analyseTerrain(r, c, 2);
  const std::size_t centre = a.grid.index(8, 8);
  EXPECT_NEAR(a.roughness_m[centre], 0.02, 0.003);
  EXPECT_NEAR(a.slope_deg[centre], 0.0, 0.5);
}

TEST(TerrainAnalysis, TooFewKnownNeighboursIsUnknown) {
  auto r = raster(9, 0.33, [](double, double) { return 1.0; });
  for (std::size_t k = 0; k < r.known.size(); ++k) r.known[k] = 0;
  r.known[r.grid.index(4, 4)] = 1;
  r.known[r.grid.index(5, 4)] = 1;
  r.known[r.grid.index(4, 5)] = 1;
  const TerrainAnalysis a = analyseTerrain(r, limits(), 2);
  ASSERT_EQ(a.known.size(), 25u);
  for (std::size_t k = 0; k < a.known.size(); ++k) EXPECT_FALSE(a.known[k]);
}

TEST(TerrainAnalysis, TraversabilityIsTheWorstFactor) {
  const TraversabilityConfig c = limits();
  EXPECT_FLOAT_EQ(traversabilityOf(0, 0, 0, c), 1.f);
  EXPECT_NEAR(traversabilityOf(15, 0.05, 0.01, c), 0.5, 1e-6);  // slope is the worst
  EXPECT_NEAR(traversabilityOf(3, 0.15, 0.01, c), 0.25, 1e-6);  // step is the worst
  EXPECT_FLOAT_EQ(traversabilityOf(3, 0.0, 0.2, c), 0.f);       // beyond max roughness
}

TEST(OccupancyGrid, BandIsAboveTheTerrainNotAbsoluteHeight) {
  // Terrain rising 0.5 m per metre eastwards; 10 × 10 samples of 0.5 m.
  auto terrain = raster(10, 0.5, [](double x, double) { return 0.5 * x; });
  terrain.known[terrain.grid.index(0, 0)] = 0;  // never seen, nothing above it
  const OccupancyConfig band{0.3, 2.0};
  auto ground = [](double x) { return static_cast<float>(0.5 * x); };
  std::vector<float> voxels = {
      // 1 m above the terrain at x = 4.25 (absolute z 3.125): occupied.
      4.25f,
      2.25f,
      ground(4.25) + 1.0f,
      0.2f,
      // absolute z 1.0 at x = 4.75, i.e. 1.375 m *below* the terrain there: not an obstacle.
      4.75f,
      2.25f,
      1.0f,
      0.2f,
      // 3 m above the terrain (a canopy): not in the band.
      1.25f,
      3.25f,
      ground(1.25) + 3.0f,
      0.2f,
      // 0.1 m above the terrain (a curb's top): below the band.
      2.25f,
      1.25f,
      ground(2.25) + 0.1f,
      0.2f,
      // over the unknown sample (0, 0): its neighbour's terrain stands in.
      0.25f,
      4.75f,
      1.0f,
      0.2f,
  };
  const OccupancyRaster o = occupancyGrid(terrain, voxels, band);
  auto at = [&](double x, double y) {
    const int i = static_cast<int>(std::floor((x - o.grid.west) / o.grid.spacing));
    const int j = static_cast<int>(std::floor((o.grid.north - y) / o.grid.spacing));
    return o.cells[o.grid.index(i, j)];
  };
  EXPECT_EQ(at(4.25, 2.25), CellOccupancy::kOccupied);
  EXPECT_EQ(at(4.75, 2.25), CellOccupancy::kFree);
  EXPECT_EQ(at(1.25, 3.25), CellOccupancy::kFree);
  EXPECT_EQ(at(2.25, 1.25), CellOccupancy::kFree);
  EXPECT_EQ(at(0.25, 4.75), CellOccupancy::kOccupied);  // terrain 0.25 m from a neighbour, 1 m up
  int occupied = 0, unknown = 0;
  for (const auto c : o.cells) {
    occupied += c == CellOccupancy::kOccupied;
    unknown += c == CellOccupancy::kUnknown;
  }
  EXPECT_EQ(occupied, 2);
  EXPECT_EQ(unknown, 0);  // (0, 0) is occupied now
}

TEST(OccupancyGrid, UnknownTerrainStaysUnknownAndBigLeavesCoverTheirFootprint) {
  auto terrain = raster(10, 0.5, [](double, double) { return 0.0; });
  for (int i = 0; i < 10; ++i) terrain.known[terrain.grid.index(i, 9)] = 0;  // south row unseen
  // A pruned 1.6 m leaf centred at (2.0, 2.0), 1 m up: covers the samples whose centres lie in
  // [1.2, 2.8]² (centres at 0.25 + 0.5k: 1.25 … 2.75 → 4 × 4).
  const OccupancyRaster o = occupancyGrid(terrain, {2.0f, 2.0f, 1.0f, 1.6f}, {0.3, 2.0});
  int occupied = 0, unknown = 0;
  for (const auto c : o.cells) {
    occupied += c == CellOccupancy::kOccupied;
    unknown += c == CellOccupancy::kUnknown;
  }
  EXPECT_EQ(occupied, 16);
  EXPECT_EQ(unknown, 10);
}

TEST(OccupancyMapFiles, PgmAndYamlAsMapServerReadsThem) {
  OccupancyRaster m;
  m.grid = {-1.5, 2.0, 0.25, 3, 2};  // west −1.5, north 2.0: south 1.5
  m.cells = {CellOccupancy::kOccupied, CellOccupancy::kFree, CellOccupancy::kUnknown,
             CellOccupancy::kFree,     CellOccupancy::kFree, CellOccupancy::kOccupied};
  const std::string pgm = occupancyPgm(m);
  // A real decoder: OpenCV reads binary PGM (P5).
  const std::vector<std::uint8_t> bytes(pgm.begin(), pgm.end());
  const cv::Mat img = cv::imdecode(bytes, cv::IMREAD_UNCHANGED);
  ASSERT_EQ(img.type(), CV_8UC1);
  ASSERT_EQ(img.cols, 3);
  ASSERT_EQ(img.rows, 2);
  EXPECT_EQ(img.at<std::uint8_t>(0, 0), 0);
  EXPECT_EQ(img.at<std::uint8_t>(0, 1), 254);
  EXPECT_EQ(img.at<std::uint8_t>(0, 2), 205);
  EXPECT_EQ(img.at<std::uint8_t>(1, 2), 0);
  const std::string yaml = occupancyYaml(m, "occupancy.pgm");
  EXPECT_NE(yaml.find("image: occupancy.pgm\n"), std::string::npos);
  EXPECT_NE(yaml.find("resolution: 0.25\n"), std::string::npos);
  EXPECT_NE(yaml.find("origin: [-1.5, 1.5, 0.0]\n"), std::string::npos);  // lower-left corner
  EXPECT_NE(yaml.find("negate: 0\n"), std::string::npos);
  EXPECT_NE(yaml.find("mode: trinary\n"), std::string::npos);
  // The thresholds put the three values in three classes (p = (255 − v) / 255).
  const double occ = 0.65, free = 0.196;
  EXPECT_GT((255 - 0) / 255.0, occ);
  EXPECT_LT((255 - 254) / 255.0, free);
  EXPECT_GE((255 - 205) / 255.0, free);
  EXPECT_LE((255 - 205) / 255.0, occ);
}

TEST(OctreeFileVoxels, OccupiedLeavesOfARealOctree) {
  OctreeConfig config;
  config.resolution_m = 0.2;
  ObstacleOctree octree(config, false);
  auto scan = std::make_shared<LabelledScan>();
  scan->origin = {0.0, 0.0, 1.7};
  for (int k = 0; k < 5; ++k) {
    scan->points.emplace_back(5.1f, 1.1f, 0.9f);  // one obstacle voxel, hit five times
    scan->labels.push_back(2);
  }
  octree.submit(scan);
  ASSERT_EQ(octree.processPending(), 1u);
  const Eigen::Vector3d inf = Eigen::Vector3d::Constant(1e9);
  const std::string bt = octree.exportMap({}, 51.2, -inf, inf, false, 0, 0);
  const std::vector<float> v = occupiedVoxelsInFile(bt, {100.0, 0.0, 0.0});
  ASSERT_EQ(v.size(), 4u);
  EXPECT_NEAR(v[0], 105.1, 0.11);
  EXPECT_NEAR(v[1], 1.1, 0.11);
  EXPECT_NEAR(v[2], 0.9, 0.11);
  EXPECT_NEAR(v[3], 0.2, 1e-6);
  EXPECT_TRUE(occupiedVoxelsInFile("", {0, 0, 0}).empty());
  EXPECT_THROW(occupiedVoxelsInFile("not an octree", {0, 0, 0}), std::invalid_argument);
}

TEST(NavigationTiles, SlopeTileDecodesToTheSlope) {
  // A 40 × 40 window of 1 m tilted 20° along x; gray16 slope values decode to 20°.
  TerrainView v;
  GridSnapshot& g = v.grid;
  g.cells = 40;
  g.resolution = 1.0;
  g.initialized = true;
  const std::size_t n = 40 * 40;
  g.height.resize(n);
  g.confidence.assign(n, 1.f);
  g.obstacles.assign(n, 0.f);
  g.observed.assign(n, 1.f);
  const double grad = std::tan(20.0 * kPi / 180.0);
  for (int r = 0; r < 40; ++r)
    for (int c = 0; c < 40; ++c)
      g.height[r * 40 + c] = static_cast<float>(grad * g.cellCentre(r, c).x());
  const RasterGrid grid{-10.0, 10.0, 1.0, 20, 20};
  TraversabilityConfig c = limits();
  c.radius_m = 1.5;
  c.step_radius_m = 1.5;
  const int m = analysisMargin(1.0, c);
  const TerrainAnalysis a = analyseTerrain(sampleHeights(v, grid.grown(m), 1e-4), c, m);
  TilesConfig t;
  const TileRenderer renderer(t, 1.0);
  const auto png = renderer.renderValues(a.slope_deg, a.known, 20, 20, 1.0, TileLayer::kSlope,
                                         TileEncoding::kGray16, v);
  const cv::Mat img = cv::imdecode(png, cv::IMREAD_UNCHANGED);
  ASSERT_EQ(img.type(), CV_16UC1);
  const double scale = TileRenderer::valueScale(TileLayer::kSlope);
  const double offset = TileRenderer::valueOffset(TileLayer::kSlope);
  for (int j = 0; j < 20; ++j)
    for (int i = 0; i < 20; ++i)
      EXPECT_NEAR(img.at<std::uint16_t>(j, i) * scale + offset, 20.0, 0.02);
  // A layer name round trip for every navigation layer.
  for (const char* name : {"occupancy", "slope", "roughness", "step", "traversability"}) {
    TileLayer layer;
    ASSERT_TRUE(parseTileLayer(name, layer));
    EXPECT_TRUE(isNavigationLayer(layer));
    EXPECT_STREQ(tileLayerName(layer), name);
  }
}

}  // namespace
}  // namespace terragrid
