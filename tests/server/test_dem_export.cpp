// GET /api/v1/terrain/dem.tif against a real terragrid-server on a loopback port: a simulated
// urban drive is posted, the GeoTIFF is decoded with GDAL (and, where installed, described by
// gdalinfo -json), and its band, nodata, extent, pixel size and values are checked against
// /status and /terrain/height cell by cell; bad boxes are 400 and change nothing.
#include <gdal.h>
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <thread>

#include "raw_http_client.hpp"
#include "server_process.hpp"
#include "terragrid/pose.hpp"
#include "terragrid/sim/ray_caster.hpp"
#include "terragrid/sim/scene.hpp"
#include "terragrid/sim/sensor_model.hpp"
#include "terragrid/sim/trajectory.hpp"

namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using terragrid::bench::RawHttpClient;
using terragrid::bench::RawResponse;

constexpr double kNoData = -9999.0;

std::string number(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

struct Decoded {
  int width = 0, height = 0, bands = 0;
  GDALDataType type = GDT_Unknown;
  double transform[6] = {};
  bool has_nodata = false;
  double nodata = 0.0;
  std::vector<float> values;
  // Bands 2… (the terrain analysis): description and values.
  std::vector<std::string> names;
  std::vector<std::vector<float>> extra;
  float at(int i, int j) const { return values[static_cast<std::size_t>(j) * width + i]; }
};

// Decodes a GeoTIFF answer with GDAL's C API (from a file: the bytes as a GIS would get them).
Decoded decode(const std::string& bytes, const std::string& path) {
  std::ofstream(path, std::ios::binary) << bytes;
  GDALAllRegister();
  Decoded d;
  GDALDatasetH ds = GDALOpen(path.c_str(), GA_ReadOnly);
  if (!ds) return d;
  d.width = GDALGetRasterXSize(ds);
  d.height = GDALGetRasterYSize(ds);
  d.bands = GDALGetRasterCount(ds);
  GDALGetGeoTransform(ds, d.transform);
  GDALRasterBandH band = GDALGetRasterBand(ds, 1);
  d.type = GDALGetRasterDataType(band);
  int has = 0;
  d.nodata = GDALGetRasterNoDataValue(band, &has);
  d.has_nodata = has != 0;
  d.values.resize(static_cast<std::size_t>(d.width) * d.height);
  if (GDALRasterIO(band, GF_Read, 0, 0, d.width, d.height, d.values.data(), d.width, d.height,
                   GDT_Float32, 0, 0) != CE_None)
    d.values.clear();
  for (int b = 2; b <= d.bands; ++b) {
    GDALRasterBandH h = GDALGetRasterBand(ds, b);
    d.names.push_back(GDALGetDescription(h));
    d.extra.emplace_back(d.values.size());
    if (GDALRasterIO(h, GF_Read, 0, 0, d.width, d.height, d.extra.back().data(), d.width, d.height,
                     GDT_Float32, 0, 0) != CE_None)
      d.extra.back().clear();
  }
  GDALClose(ds);
  return d;
}

class DemExport : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("terragrid_dem_" + std::to_string(::getpid()));
    fs::create_directories(dir_);
    server_ = std::make_unique<terragrid::test::ServerProcess>(std::vector<std::string>{
        "--config", std::string(TERRAGRID_SOURCE_DIR) + "/config/os1-64.json", "--set",
        "server.data_dir=\"" + dir_.string() + "\"", "--set", "octree.enabled=false"});
    ASSERT_TRUE(server_->ready()) << "terragrid-server did not print its URL";
    http_ = std::make_unique<RawHttpClient>(server_->host(), server_->port(), 60.0);
  }
  void TearDown() override {
    http_.reset();
    if (server_) {
      EXPECT_EQ(server_->stop(), 0);
    }
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  // 40 scans of the simulated urban street (80 m: the window slides).
  void drive() {
    using namespace terragrid::sim;
    const Scene scene = loadScene(std::string(TERRAGRID_SOURCE_DIR) + "/config/scenes/urban.json");
    const SensorModel sensor = SensorModel::preset("os1-64");
    const Trajectory tr = Trajectory::drive(scene, sensor.mount_height_m, 40);
    RayCaster caster(scene);
    std::mt19937_64 rng(7);
    SimulatedScan scan;
    for (std::size_t i = 0; i < tr.size(); ++i) {
      caster.scan(sensor, tr[i].sensor_pose, rng, scan);
      const std::string body(reinterpret_cast<const char*>(scan.cloud.points.data()),
                             scan.cloud.points.size() * sizeof(terragrid::LidarPoint));
      const RawResponse r = http_->post(
          "/api/v1/scans?fields=xyzi&pose=" + terragrid::poseToString(tr[i].sensor_pose), "", body,
          "application/octet-stream");
      ASSERT_EQ(r.status, 200) << r.body;
    }
    // The labels come back before the scan's terrain is published: wait for the last one.
    for (int attempt = 0; attempt < 500; ++attempt) {
      if (getJson("/api/v1/status")["grid"]["scans"].get<std::size_t>() == tr.size()) return;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    FAIL() << "the terrain of the last scan was never published";
  }

  json getJson(const std::string& target) {
    const RawResponse r = http_->get(target);
    EXPECT_EQ(r.status, 200) << target << ": " << r.body;
    return json::parse(r.body);
  }

  // Every `step`-th pixel against /terrain/height at its centre.
  void expectValuesMatchHeights(const Decoded& d, float min_confidence, int step) {
    int known = 0, nodata = 0;
    for (int j = 0; j < d.height; j += step)
      for (int i = 0; i < d.width; i += step) {
        const double x = d.transform[0] + (i + 0.5) * d.transform[1];
        const double y = d.transform[3] + (j + 0.5) * d.transform[5];
        const RawResponse r =
            http_->get("/api/v1/terrain/height?x=" + number(x) + "&y=" + number(y));
        const float v = d.at(i, j);
        if (r.status == 404) {
          EXPECT_EQ(v, kNoData) << "outside the window at " << x << "," << y;
          ++nodata;
          continue;
        }
        ASSERT_EQ(r.status, 200) << r.body;
        const json h = json::parse(r.body);
        const bool expect_known =
            h["known"].get<bool>() && h["confidence"].get<float>() >= min_confidence;
        if (expect_known) {
          EXPECT_EQ(v, h["height"].get<float>()) << "at " << x << "," << y;
          ++known;
        } else {
          EXPECT_EQ(v, kNoData) << "at " << x << "," << y;
          ++nodata;
        }
      }
    EXPECT_GT(known, 20);
    EXPECT_GT(nodata, 5);
  }

  fs::path dir_;
  std::unique_ptr<terragrid::test::ServerProcess> server_;
  std::unique_ptr<RawHttpClient> http_;
};

TEST_F(DemExport, TheLiveWindowIsAFloat32GeoTiffWithNodataInTheMapFrameGrid) {
  drive();
  const json status = getJson("/api/v1/status");
  const double res = status["grid"]["resolution_m"].get<double>();
  const int cells = status["grid"]["cells"].get<int>();
  const double px = status["grid"]["position"][0].get<double>();
  const double py = status["grid"]["position"][1].get<double>();
  const RawResponse r = http_->get("/api/v1/terrain/dem.tif");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(r.header("content-type"), "image/tiff");
  const Decoded d = decode(r.body, (dir_ / "window.tif").string());
  // Band 1 the heights (what existing readers read); 2-5 the terrain analysis.
  ASSERT_EQ(d.bands, 5);
  EXPECT_EQ(d.names,
            (std::vector<std::string>{"slope_deg", "roughness_m", "step_m", "traversability"}));
  EXPECT_EQ(d.type, GDT_Float32);
  ASSERT_TRUE(d.has_nodata);
  EXPECT_EQ(d.nodata, kNoData);
  // North up, one pixel per cell, edges at multiples of the cell size, covering the window.
  EXPECT_DOUBLE_EQ(d.transform[1], res);
  EXPECT_DOUBLE_EQ(d.transform[5], -res);
  EXPECT_EQ(d.transform[2], 0.0);
  EXPECT_EQ(d.transform[4], 0.0);
  const double half = 0.5 * cells * res;
  EXPECT_NEAR(d.transform[0], std::floor((px - half) / res) * res, 1e-9);
  EXPECT_NEAR(d.transform[3], std::ceil((py + half) / res) * res, 1e-9);
  EXPECT_GE(d.width, cells);
  EXPECT_LE(d.width, cells + 1);
  EXPECT_GE(d.height, cells);
  EXPECT_LE(d.height, cells + 1);
  ASSERT_EQ(d.values.size(), static_cast<std::size_t>(d.width) * d.height);
  expectValuesMatchHeights(d, 1e-4f, 13);

  // gdalinfo (a GIS's view), where installed: one band, the nodata, the same placement.
  if (std::system("command -v gdalinfo > /dev/null 2>&1") == 0) {
    const std::string cmd = "gdalinfo -json " + (dir_ / "window.tif").string();
    FILE* p = ::popen(cmd.c_str(), "r");
    ASSERT_NE(p, nullptr);
    std::string text;
    char buf[4096];
    std::size_t n;
    while ((n = std::fread(buf, 1, sizeof buf, p)) > 0) text.append(buf, n);
    ASSERT_EQ(::pclose(p), 0);
    const json info = json::parse(text);
    ASSERT_EQ(info["bands"].size(), 5u);
    EXPECT_EQ(info["bands"][0]["type"], "Float32");
    EXPECT_EQ(info["bands"][0]["noDataValue"].get<double>(), kNoData);
    EXPECT_EQ(info["size"][0].get<int>(), d.width);
    EXPECT_DOUBLE_EQ(info["geoTransform"][1].get<double>(), res);
    EXPECT_DOUBLE_EQ(info["geoTransform"][0].get<double>(), d.transform[0]);
  }
}

TEST_F(DemExport, ABoxAndAConfidenceFloorChooseThePixels) {
  drive();
  const json status = getJson("/api/v1/status");
  const double res = status["grid"]["resolution_m"].get<double>();
  const RawResponse r =
      http_->get("/api/v1/terrain/dem.tif?min=10.1,-20.05&max=40,5.5&min_confidence=0.05");
  ASSERT_EQ(r.status, 200) << r.body;
  const Decoded d = decode(r.body, (dir_ / "box.tif").string());
  ASSERT_EQ(d.bands, 5);
  EXPECT_NEAR(d.transform[0], std::floor(10.1 / res) * res, 1e-9);
  EXPECT_NEAR(d.transform[3], std::ceil(5.5 / res) * res, 1e-9);
  EXPECT_EQ(d.width, static_cast<int>(std::ceil(40 / res) - std::floor(10.1 / res)));
  EXPECT_EQ(d.height, static_cast<int>(std::ceil(5.5 / res) - std::floor(-20.05 / res)));
  expectValuesMatchHeights(d, 0.05f, 3);
  // A box beyond the window is all nodata (nothing known there).
  const RawResponse far = http_->get("/api/v1/terrain/dem.tif?min=5000,5000&max=5010,5010");
  ASSERT_EQ(far.status, 200);
  const Decoded f = decode(far.body, (dir_ / "far.tif").string());
  ASSERT_FALSE(f.values.empty());
  for (float v : f.values) ASSERT_EQ(v, kNoData);
}

TEST_F(DemExport, AnalysisBandsAgreeWithTheHeightAnswers) {
  drive();
  const RawResponse r = http_->get("/api/v1/terrain/dem.tif?min=-10,-10&max=20,10");
  ASSERT_EQ(r.status, 200) << r.body;
  const Decoded d = decode(r.body, (dir_ / "bands.tif").string());
  ASSERT_EQ(d.bands, 5);
  ASSERT_EQ(d.extra.size(), 4u);
  int compared = 0, known = 0;
  for (int j = 0; j < d.height; j += 3)
    for (int i = 0; i < d.width; i += 3) {
      const std::size_t k = static_cast<std::size_t>(j) * d.width + i;
      const float slope = d.extra[0][k], trav = d.extra[3][k];
      if (slope == kNoData) {
        for (const auto& band : d.extra) ASSERT_EQ(band[k], kNoData);  // all or none
        continue;
      }
      ++known;
      ASSERT_NE(d.values[k], kNoData);  // analysed only where the height is known
      ASSERT_GE(slope, 0.f);
      ASSERT_LE(slope, 90.f);
      ASSERT_GE(trav, 0.f);
      ASSERT_LE(trav, 1.f);
      if (compared >= 25 || (i + j) % 7) continue;
      const double x = d.transform[0] + (i + 0.5) * d.transform[1];
      const double y = d.transform[3] + (j + 0.5) * d.transform[5];
      const json h = getJson("/api/v1/terrain/height?x=" + number(x) + "&y=" + number(y));
      ASSERT_TRUE(h["slope_deg"].is_number()) << h.dump();
      EXPECT_NEAR(h["slope_deg"].get<double>(), slope, 1e-4);
      EXPECT_NEAR(h["roughness_m"].get<double>(), d.extra[1][k], 1e-5);
      EXPECT_NEAR(h["step_m"].get<double>(), d.extra[2][k], 1e-5);
      EXPECT_NEAR(h["traversability"].get<double>(), trav, 1e-5);
      ++compared;
    }
  EXPECT_GT(known, 100);
  EXPECT_GT(compared, 5);
}

TEST_F(DemExport, BadBoxesAreBadRequestsAndChangeNothing) {
  drive();
  const std::string before = getJson("/api/v1/status")["grid"].dump();
  for (const std::string q :
       {"min=0,0", "max=1,1", "min=0&max=1,1", "min=a,b&max=1,1", "min=0,0&max=1,1,1",
        "min=5,0&max=1,1", "min=0,5&max=1,1", "min=0,0&max=nan,1", "min=0,0&max=1e12,1",
        "min=0,0&max=5000,5000", "min=0,0&max=1,1&min_confidence=1.5",
        "min=0,0&max=1,1&min_confidence=x", "min=,&max=1,1"}) {
    const RawResponse r = http_->get("/api/v1/terrain/dem.tif?" + q);
    EXPECT_EQ(r.status, 400) << q << ": " << r.body;
    EXPECT_NE(r.body.find("bad_query"), std::string::npos) << q;
  }
  EXPECT_EQ(getJson("/api/v1/status")["grid"].dump(), before);
  EXPECT_EQ(http_->get("/api/v1/healthz").status, 200);
}

}  // namespace
