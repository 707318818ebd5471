// terragrid-server over real HTTP on a free loopback port: labels identical to terragrid-eval,
// tiles that decode to /terrain/height, octree downloads that OctoMap loads with the labelled
// cars and buildings in them, a table of bad inputs that change nothing, readers under ingest,
// the viewer's routes, poses by stamp, PCD bodies, and a clean SIGTERM.
#include <gtest/gtest.h>
#include <octomap/AbstractOcTree.h>
#include <octomap/OcTree.h>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <thread>

#include "terragrid/kitti_sequence.hpp"
#include "terragrid/label.hpp"
#include "terragrid/pose.hpp"
// httplib after Eigen (its <resolv.h> defines `_res`).
#include <httplib.h>

#include "raw_http_client.hpp"
#include "server_process.hpp"

namespace terragrid {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

const std::string kToken = "test-token-42";

// A KITTI-format sequence: the shared KITTI scans when they are there, else the simulated drive
// the build writes (tests/CMakeLists.txt), so every test here runs on any clone.
std::string sequenceDir() {
  const std::string kitti = std::string(TERRAGRID_SHARED_DIR) + "/data/semantickitti/sequences/00";
  return fs::exists(kitti + "/velodyne") ? kitti : std::string(TERRAGRID_TEST_DRIVE);
}

#define REQUIRE_KITTI()                                                                        \
  do {                                                                                         \
    ASSERT_TRUE(fs::exists(sequenceDir() + "/velodyne"))                                       \
        << "neither the shared KITTI scans nor the simulated test drive at " << sequenceDir(); \
  } while (0)

std::string readFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

std::string poseQuery(const Pose& pose) { return poseToString(pose); }

class Server : public ::testing::Test {
 protected:
  void start(std::vector<std::string> extra = {}) {
    std::vector<std::string> args = {"--set", "server.api_token=\"" + kToken + "\"", "--set",
                                     "server.max_body_bytes=4000000"};
    args.insert(args.end(), extra.begin(), extra.end());
    server_ = std::make_unique<test::ServerProcess>(args);
    ASSERT_TRUE(server_->ready()) << "terragrid-server did not print its URL";
    client_ = std::make_unique<httplib::Client>(server_->host(), server_->port());
    client_->set_read_timeout(120, 0);
    client_->set_write_timeout(120, 0);
  }
  void TearDown() override {
    client_.reset();
    if (server_) {
      EXPECT_EQ(server_->stop(), 0) << "SIGTERM must end the server with status 0";
    }
  }

  httplib::Headers auth() const { return {{"Authorization", "Bearer " + kToken}}; }

  // POSTs one KITTI scan with its pose (shifted by `shift`), labels as octets.
  httplib::Result postScan(const KittiSequence& seq, int f,
                           const Eigen::Vector3d& shift = {0, 0, 0},
                           const std::string& extra_query = "") {
    const std::string body = readFile(seq.scanPath(f));
    Pose pose = seq.pose(f);
    pose.translation() += shift;
    auto headers = auth();
    headers.emplace("Accept", "application/octet-stream");
    return client_->Post(("/api/v1/scans?pose=" + poseQuery(pose) + extra_query).c_str(), headers,
                         body, "application/octet-stream");
  }

  json status() {
    auto r = client_->Get("/api/v1/status");
    EXPECT_TRUE(r && r->status == 200);
    return r ? json::parse(r->body) : json();
  }

  // Waits until `n` scans are processed and published (and, if asked, in the octree).
  json waitProcessed(std::uint64_t n, bool octree = false) {
    for (int i = 0; i < 3000; ++i) {
      json s = status();
      if (s["scans_processed"].get<std::uint64_t>() >= n &&
          (!octree || s["octree_lag_scans"].get<std::uint64_t>() == 0))
        return s;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    ADD_FAILURE() << "server did not process " << n << " scans";
    return status();
  }

  std::unique_ptr<test::ServerProcess> server_;
  std::unique_ptr<httplib::Client> client_;
};

TEST_F(Server, LabelsAreByteIdenticalToTerragridEval) {
  REQUIRE_KITTI();
  start();
  const KittiSequence seq(sequenceDir());
  const std::string frames = "9-3,2-0";  // the warm protocol: replay backwards, then 2, 1, 0
  const fs::path out = fs::temp_directory_path() / ("tg_eval_" + std::to_string(getpid()));
  const std::string cmd = std::string(TERRAGRID_EVAL_BIN) + " --sequence " + sequenceDir() +
                          " --frames " + frames + " --config " + TERRAGRID_SOURCE_DIR +
                          "/config/default.json --predictions-out " + out.string() + " > /dev/null";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  const std::vector<int> order = {9, 8, 7, 6, 5, 4, 3, 2, 1, 0};
  for (std::size_t k = 0; k < order.size(); ++k) {
    auto r = postScan(seq, order[k]);
    ASSERT_TRUE(r);
    ASSERT_EQ(r->status, 200) << r->body;
    EXPECT_EQ(r->get_header_value("X-Scan"), std::to_string(k));
    char name[32];
    std::snprintf(name, sizeof(name), "%06d.label", order[k]);
    const std::string expected = readFile((out / name).string());
    ASSERT_EQ(r->body.size(), expected.size()) << "scan " << order[k];
    EXPECT_TRUE(r->body == expected)
        << "labels of scan " << order[k] << " differ from terragrid-eval";
    for (unsigned char c : r->body) ASSERT_LE(c, 3);
  }
  fs::remove_all(out);
  // The JSON answer carries the same counts the labels give.
  const std::string body = readFile(seq.scanPath(0));
  auto r = client_->Post(("/api/v1/scans?pose=" + poseQuery(seq.pose(0))).c_str(), auth(), body,
                         "application/octet-stream");
  ASSERT_TRUE(r && r->status == 200);
  const json j = json::parse(r->body);
  EXPECT_EQ(j["scan"], 10);
  EXPECT_EQ(j["points"].get<std::size_t>(), body.size() / 16);
  EXPECT_EQ(j["ground"].get<std::size_t>() + j["obstacle"].get<std::size_t>() +
                j["outlier"].get<std::size_t>() + j["unclassified"].get<std::size_t>(),
            body.size() / 16);
  for (const char* k :
       {"segmentation", "move", "rasterize", "patches", "interpolate", "classify", "total"})
    EXPECT_TRUE(j["timing_ms"][k].is_number()) << k;
}

TEST_F(Server, PcdBodyAfterResetGivesTheSameLabelsAsRaw) {
  REQUIRE_KITTI();
  start();
  const KittiSequence seq(sequenceDir());
  auto raw = postScan(seq, 0);
  ASSERT_TRUE(raw && raw->status == 200);
  auto reset = client_->Post("/api/v1/map/reset", auth(), "", "application/json");
  ASSERT_TRUE(reset && reset->status == 200) << (reset ? reset->body : "");
  // The same scan as a binary PCD with x y z intensity.
  const std::string bin = readFile(seq.scanPath(0));
  const std::size_t n = bin.size() / 16;
  std::string pcd =
      "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\n"
      "COUNT 1 1 1 1\nWIDTH " +
      std::to_string(n) +
      "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
      "POINTS " +
      std::to_string(n) + "\nDATA binary\n" + bin;
  auto headers = auth();
  headers.emplace("Accept", "application/octet-stream");
  auto r = client_->Post(("/api/v1/scans?format=pcd&pose=" + poseQuery(seq.pose(0))).c_str(),
                         headers, pcd, "application/octet-stream");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_TRUE(r->body == raw->body)
      << "a reset map and a PCD body must give the first labels again";
  // xyz without intensity too (the segmenter ignores intensity).
  client_->Post("/api/v1/map/reset", auth(), "", "application/json");
  std::string xyz;
  for (std::size_t i = 0; i < n; ++i) xyz.append(bin, i * 16, 12);
  r = client_->Post(("/api/v1/scans?fields=xyz&pose=" + poseQuery(seq.pose(0))).c_str(), headers,
                    xyz, "application/octet-stream");
  ASSERT_TRUE(r && r->status == 200);
  EXPECT_TRUE(r->body == raw->body);
}

// Decoded value of a tile pixel.
double decodePixel(const cv::Mat& m, int i, int j, const std::string& enc, double scale,
                   double offset, bool& opaque) {
  if (enc == "gray16") {
    EXPECT_EQ(m.type(), CV_16UC1) << "gray16 is one 16-bit gray band";
    const std::uint16_t s = m.at<std::uint16_t>(j, i);
    opaque = s != 0;  // 0 is unknown
    return s * scale + offset;
  }
  const cv::Vec4b p = m.at<cv::Vec4b>(j, i);
  opaque = p[3] == 255;
  const double R = p[2], G = p[1], B = p[0];
  if (enc == "terrarium") return R * 256 + G + B / 256 - 32768;
  return -10000 + (R * 65536 + G * 256 + B) * 0.1;
}

TEST_F(Server, TilesDecodeToTheHeightsOfTerrainHeight) {
  REQUIRE_KITTI();
  start();
  const KittiSequence seq(sequenceDir());
  for (int f = 0; f < 6; ++f) ASSERT_EQ(postScan(seq, f)->status, 200);
  const json st = waitProcessed(6);
  auto tj = client_->Get("/api/v1/terrain/tiles.json?encoding=gray16");
  ASSERT_TRUE(tj && tj->status == 200);
  const json tilejson = json::parse(tj->body);
  const int maxzoom = tilejson["maxzoom"];
  const double mpp = tilejson["metres_per_pixel"];
  EXPECT_EQ(tilejson["tilejson"], "3.0.0");
  EXPECT_NEAR(mpp, 0.33, 1e-12);
  const double vx = st["vehicle"]["x"], vy = st["vehicle"]["y"];

  // Sample pixels once; ask /terrain/height for each.
  struct Probe {
    int z;
    long tx, ty;
    int i, j;
    bool inside, known;
    double height;
  };
  std::vector<Probe> probes;
  for (int z : {maxzoom, maxzoom - 1}) {
    const double pixel = mpp * std::ldexp(1.0, maxzoom - z), span = 256 * pixel;
    // Positions across the window around the vehicle, each at the centre of its tile pixel.
    for (double dy = -45; dy <= 45; dy += 9) {
      for (double dx = -45; dx <= 45; dx += 9) {
        const double px = vx + dx + 0.1 * z, py = vy + dy - 0.07 * z;
        const long tx = static_cast<long>(std::floor(px / span));
        const long ty = static_cast<long>(std::floor(-py / span));
        const int i = static_cast<int>(std::floor((px - tx * span) / pixel));
        const int j = static_cast<int>(std::floor((-ty * span - py) / pixel));
        const double x = tx * span + (i + 0.5) * pixel, y = -ty * span - (j + 0.5) * pixel;
        auto h = client_->Get(
            ("/api/v1/terrain/height?x=" + std::to_string(x) + "&y=" + std::to_string(y)).c_str());
        ASSERT_TRUE(h);
        Probe p{z, tx, ty, i, j, h->status == 200, false, 0};
        if (h->status == 200) {
          const json hj = json::parse(h->body);
          p.known = hj["known"];
          p.height = hj["height"];
          EXPECT_EQ(hj["scans"], 6);
        } else {
          EXPECT_EQ(h->status, 404);
          EXPECT_EQ(json::parse(h->body)["error"]["code"], "outside_grid");
        }
        probes.push_back(p);
      }
    }
  }
  int known = 0;
  for (const auto& enc : {std::string("terrarium"), std::string("mapbox"), std::string("gray16"),
                          std::string("color")}) {
    const double step = enc == "terrarium" ? 1.0 / 256 : enc == "mapbox" ? 0.1 : 0.01;
    std::map<std::string, httplib::Result> tiles;
    for (const Probe& p : probes) {
      const std::string path = "/api/v1/terrain/tiles/" + std::to_string(p.z) + "/" +
                               std::to_string(p.tx) + "/" + std::to_string(p.ty) +
                               ".png?encoding=" + enc;
      if (!tiles.count(path)) tiles.emplace(path, client_->Get(path.c_str()));
      const auto& t = tiles.at(path);
      ASSERT_TRUE(t && t->status == 200);
      EXPECT_EQ(t->get_header_value("Content-Type"), "image/png");
      // Kept by clients but revalidated with the ETag.
      EXPECT_EQ(t->get_header_value("Cache-Control"), "no-cache");
      double scale = 0, offset = 0;
      if (enc == "gray16") {
        scale = std::stod(t->get_header_value("X-Height-Scale"));
        offset = std::stod(t->get_header_value("X-Height-Offset"));
        EXPECT_DOUBLE_EQ(scale, tilejson["gray16"]["scale"].get<double>());
        EXPECT_DOUBLE_EQ(offset, tilejson["gray16"]["offset"].get<double>());
      }
      const cv::Mat m = cv::imdecode(std::vector<std::uint8_t>(t->body.begin(), t->body.end()),
                                     cv::IMREAD_UNCHANGED);
      ASSERT_EQ(m.rows, 256);
      ASSERT_EQ(m.cols, 256);
      bool opaque = false;
      const double v = decodePixel(m, p.i, p.j, enc, scale, offset, opaque);
      EXPECT_EQ(opaque, p.inside && p.known) << enc << " z " << p.z << " px " << p.i << "," << p.j;
      if (enc != "color" && opaque) {
        EXPECT_NEAR(v, p.height, step / 2 + 1e-4) << enc;
        ++known;
      }
    }
  }
  EXPECT_GT(known, 3 * 60) << "too few known pixels to judge";
  // Far away: a transparent tile, not an error.
  auto far = client_->Get("/api/v1/terrain/tiles/20/100000/-100000.png");
  ASSERT_TRUE(far && far->status == 200);
  const cv::Mat m = cv::imdecode(std::vector<std::uint8_t>(far->body.begin(), far->body.end()),
                                 cv::IMREAD_UNCHANGED);
  std::vector<cv::Mat> ch;
  cv::split(m, ch);
  EXPECT_EQ(cv::countNonZero(ch[3]), 0);
  // The whole window: 364 × 364, placed by its headers.
  auto hm = client_->Get("/api/v1/terrain/heightmap.png");
  ASSERT_TRUE(hm && hm->status == 200);
  const cv::Mat w = cv::imdecode(std::vector<std::uint8_t>(hm->body.begin(), hm->body.end()),
                                 cv::IMREAD_UNCHANGED);
  EXPECT_EQ(w.rows, 364);
  EXPECT_EQ(w.cols, 364);
  const double west = std::stod(hm->get_header_value("X-Map-West"));
  const double north = std::stod(hm->get_header_value("X-Map-North"));
  int hm_known = 0;
  for (int k = 0; k < 40; ++k) {
    const int i = 100 + 4 * k, j = 120 + 3 * k;
    const double x = west + (i + 0.5) * 0.33, y = north - (j + 0.5) * 0.33;
    const json hj = json::parse(
        client_
            ->Get(("/api/v1/terrain/height?x=" + std::to_string(x) + "&y=" + std::to_string(y))
                      .c_str())
            ->body);
    bool opaque = false;
    const double v = decodePixel(w, i, j, "terrarium", 0, 0, opaque);
    EXPECT_EQ(opaque, hj["known"].get<bool>());
    if (opaque) {
      EXPECT_NEAR(v, hj["height"].get<double>(), 1.0 / 512 + 1e-4);
      ++hm_known;
    }
  }
  EXPECT_GT(hm_known, 10);
}

TEST_F(Server, OctreeDownloadsHoldTheLabelledCarsAndBuildings) {
  REQUIRE_KITTI();
  start();
  const KittiSequence seq(sequenceDir());
  for (int f = 0; f < 3; ++f) ASSERT_EQ(postScan(seq, f)->status, 200);
  const json st = waitProcessed(3, true);
  EXPECT_EQ(st["octree"]["scans_inserted"].get<int>() + st["octree"]["scans_dropped"].get<int>(),
            3);
  auto bt = client_->Get("/api/v1/octree.bt");
  auto ot = client_->Get("/api/v1/octree.ot");
  ASSERT_TRUE(bt && bt->status == 200 && ot && ot->status == 200);
  std::istringstream bts(bt->body);
  octomap::OcTree tree(0.1);
  ASSERT_TRUE(tree.readBinary(bts));
  EXPECT_DOUBLE_EQ(tree.getResolution(), 0.2);
  std::istringstream ots(ot->body);
  std::unique_ptr<octomap::AbstractOcTree> any(octomap::AbstractOcTree::read(ots));
  auto* full = dynamic_cast<octomap::OcTree*>(any.get());
  ASSERT_NE(full, nullptr);

  // Labelled points of scans 0–2 within 40 m, in the map frame: cars and buildings should sit in
  // occupied voxels, the road should not.
  std::size_t solid = 0, solid_hit = 0, road = 0, road_hit = 0;
  for (int f = 0; f < 3; ++f) {
    const PointCloud cloud = seq.readScan(f);
    const std::vector<std::uint16_t> classes = seq.readLabels(f, cloud.size());
    const Pose pose = seq.pose(f);
    for (std::size_t i = 0; i < cloud.size(); i += 3) {
      const LidarPoint& p = cloud.points[i];
      if (std::hypot(p.x, p.y) > 40.0) continue;
      const Eigen::Vector3d m = pose * Eigen::Vector3d(p.x, p.y, p.z);
      const octomap::OcTreeNode* n = tree.search(m.x(), m.y(), m.z());
      const octomap::OcTreeNode* nf = full->search(m.x(), m.y(), m.z());
      const bool occ = n && tree.isNodeOccupied(n);
      EXPECT_EQ(occ, nf && full->isNodeOccupied(nf));  // .bt and .ot agree
      if (classes[i] == 10 || classes[i] == 50) {
        ++solid;
        solid_hit += occ;
      } else if (classes[i] == 40) {
        ++road;
        road_hit += occ;
      }
    }
  }
  ASSERT_GT(solid, 1000u);
  ASSERT_GT(road, 1000u);
  const double solid_rate = double(solid_hit) / solid, road_rate = double(road_hit) / road;
  std::printf("cars+buildings in occupied voxels: %.3f, road: %.3f\n", solid_rate, road_rate);
  EXPECT_GT(solid_rate, 0.6);
  EXPECT_LT(road_rate, 0.1);

  // The viewer's list of occupied voxels matches the tree.
  auto vox = client_->Get("/api/v1/octree/voxels.bin");
  ASSERT_TRUE(vox && vox->status == 200);
  const std::size_t count = std::stoul(vox->get_header_value("X-Voxel-Count"));
  EXPECT_EQ(vox->body.size(), count * 16);
  std::size_t occupied_leaves = 0;
  for (auto it = full->begin_leafs(); it != full->end_leafs(); ++it)
    occupied_leaves += full->isNodeOccupied(*it);
  EXPECT_EQ(count, occupied_leaves);
  auto few = client_->Get("/api/v1/octree/voxels.bin?max_voxels=100");
  EXPECT_LE(std::stoul(few->get_header_value("X-Voxel-Count")), 100u);
  EXPECT_EQ(few->body.size(), std::stoul(few->get_header_value("X-Voxel-Count")) * 16);

  // Clearing a box around the vehicle removes those voxels; reset empties everything.
  const double vx = st["vehicle"]["x"], vy = st["vehicle"]["y"], vz = st["vehicle"]["z"];
  json box = {{"min", {vx - 10, vy - 10, vz - 5}}, {"max", {vx + 10, vy + 10, vz + 5}}};
  auto cl = client_->Post("/api/v1/octree/clear", auth(), box.dump(), "application/json");
  ASSERT_TRUE(cl && cl->status == 200) << (cl ? cl->body : "");
  EXPECT_GT(json::parse(cl->body)["deleted_leaves"].get<std::size_t>(), 100u);
  auto after = client_->Get("/api/v1/octree.bt");
  std::istringstream as(after->body);
  octomap::OcTree cleared(0.1);
  ASSERT_TRUE(cleared.readBinary(as));
  EXPECT_EQ(cleared.search(vx + 5.05, vy + 3.05, vz - 1.0), nullptr);
  ASSERT_EQ(client_->Post("/api/v1/map/reset", auth(), "", "application/json")->status, 200);
  const json s = status();
  EXPECT_EQ(s["octree"]["nodes"], 0);
  EXPECT_TRUE(s["vehicle"].is_null());
  EXPECT_EQ(client_->Get("/api/v1/scans/last.bin")->get_header_value("X-Point-Count"), "0");
}

struct BadInput {
  const char* name;
  const char* method;
  std::string path;
  std::string body;
  std::string content_type;
  bool with_token;
  int status;
  bool is_scan;  // counts in scans_rejected
};

TEST_F(Server, BadInputsGetTheirStatusAndChangeNothing) {
  REQUIRE_KITTI();
  start();
  const KittiSequence seq(sequenceDir());
  ASSERT_EQ(postScan(seq, 0)->status, 200);
  waitProcessed(1, true);
  const std::string scan = readFile(seq.scanPath(0));
  const std::string pose = poseQuery(seq.pose(0));
  const std::string ok = "/api/v1/scans?pose=" + pose;
  const std::string oct = "application/octet-stream";
  std::string xyzir_bad_ring(20, '\0');
  const float ring = 1.5f;
  std::memcpy(xyzir_bad_ring.data() + 16, &ring, 4);
  const std::vector<BadInput> table = {
      {"body not a multiple of the point size", "POST", ok, scan.substr(0, scan.size() - 5), oct,
       true, 400, true},
      {"xyz body not a multiple of 12", "POST", ok + "&fields=xyz", std::string(13, 'a'), oct, true,
       400, true},
      {"NaN in the pose", "POST", "/api/v1/scans?pose=1,0,0,nan,0,1,0,0,0,0,1,0", scan, oct, true,
       400, true},
      {"12 numbers that are not a rigid transform", "POST",
       "/api/v1/scans?pose=1,0,0,0,0,2,0,0,0,0,1,0", scan, oct, true, 400, true},
      {"11 pose numbers", "POST", "/api/v1/scans?pose=1,0,0,0,0,1,0,0,0,0,1", scan, oct, true, 400,
       true},
      {"16 numbers with a bad last row", "POST",
       "/api/v1/scans?pose=1,0,0,0,0,1,0,0,0,0,1,0,0,0,1,1", scan, oct, true, 400, true},
      {"unknown fields", "POST", ok + "&fields=xyzrgb", scan, oct, true, 400, true},
      {"unknown format", "POST", ok + "&format=ply", scan, oct, true, 415, true},
      {"bad stamp", "POST", ok + "&stamp=yesterday", scan, oct, true, 400, true},
      {"ring not a whole number", "POST", ok + "&fields=xyzir", xyzir_bad_ring, oct, true, 400,
       true},
      {"empty body", "POST", ok, "", oct, true, 400, true},
      {"broken PCD", "POST", ok + "&format=pcd", "VERSION 0.7\nFIELDS x\n", oct, true, 400, true},
      {"huge body", "POST", ok, std::string(4000016, '\0'), oct, true, 413, true},
      {"missing token", "POST", ok, scan, oct, false, 401, true},
      {"unknown route", "GET", "/api/v1/nothing", "", "", false, 404, false},
      {"unknown POST route", "POST", "/api/v1/nothing", "{}", "application/json", true, 404, false},
      {"malformed JSON pose", "POST", "/api/v1/poses", "{\"stamp\": 1, \"matrix\": [1,",
       "application/json", true, 400, false},
      {"pose JSON without stamp", "POST", "/api/v1/poses",
       "{\"matrix\": [1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1]}", "application/json", true, 400, false},
      {"pose JSON with a zero quaternion", "POST", "/api/v1/poses",
       "{\"stamp\": 1, \"position\": [0,0,0], \"orientation\": [0,0,0,0]}", "application/json",
       true, 400, false},
      {"pose as text/plain", "POST", "/api/v1/poses", "stamp=1", "text/plain", true, 415, false},
      {"pose without token", "POST", "/api/v1/poses",
       "{\"stamp\": 1, \"matrix\": [1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1]}", "application/json", false,
       401, false},
      {"reset without token", "POST", "/api/v1/map/reset", "", "application/json", false, 401,
       false},
      {"clear with min above max", "POST", "/api/v1/octree/clear",
       "{\"min\": [1,1,1], \"max\": [0,2,2]}", "application/json", true, 400, false},
      {"clear without a box", "POST", "/api/v1/octree/clear", "{}", "application/json", true, 400,
       false},
      {"unknown tile encoding", "GET", "/api/v1/terrain/tiles/20/0/0.png?encoding=jpeg", "", "",
       false, 400, false},
      {"unknown tile layer", "GET", "/api/v1/terrain/tiles/20/0/0.png?layer=rgb", "", "", false,
       400, false},
      {"zoom out of range", "GET", "/api/v1/terrain/tiles/99/0/0.png", "", "", false, 400, false},
      {"height without y", "GET", "/api/v1/terrain/height?x=1", "", "", false, 400, false},
      {"height far outside", "GET", "/api/v1/terrain/height?x=1e6&y=0", "", "", false, 404, false},
      {"bad max_points", "GET", "/api/v1/scans/last.bin?max_points=-3", "", "", false, 400, false},
  };
  for (const BadInput& b : table) {
    const json before = status();
    httplib::Headers headers;
    if (b.with_token) headers = auth();
    httplib::Result r =
        std::string(b.method) == "GET"
            ? client_->Get(b.path.c_str(), headers)
            : client_->Post(b.path.c_str(), headers, b.body, b.content_type.c_str());
    ASSERT_TRUE(r) << b.name << ": no answer (" << httplib::to_string(r.error()) << ")";
    EXPECT_EQ(r->status, b.status) << b.name << ": " << r->body;
    json err;
    ASSERT_NO_THROW(err = json::parse(r->body)) << b.name << ": " << r->body;
    EXPECT_TRUE(err["error"]["code"].is_string()) << b.name;
    EXPECT_TRUE(err["error"]["message"].is_string()) << b.name;
    const json after = status();
    EXPECT_EQ(after["scans_processed"], before["scans_processed"]) << b.name;
    EXPECT_EQ(after["points_processed"], before["points_processed"]) << b.name;
    EXPECT_EQ(after["poses"], before["poses"]) << b.name;
    EXPECT_EQ(after["octree"]["scans_submitted"], before["octree"]["scans_submitted"]) << b.name;
    EXPECT_EQ(after["octree"]["nodes"], before["octree"]["nodes"]) << b.name;
    EXPECT_EQ(after["grid"]["position"], before["grid"]["position"]) << b.name;
    EXPECT_EQ(after["scans_rejected"].get<int>(),
              before["scans_rejected"].get<int>() + (b.is_scan ? 1 : 0))
        << b.name;
    if (b.status == 401) {
      EXPECT_EQ(r->get_header_value("WWW-Authenticate"), "Bearer");
    }
  }
  // A wrong token is as bad as none.
  httplib::Headers wrong = {{"Authorization", "Bearer nope"}};
  auto r = client_->Post(ok.c_str(), wrong, scan, oct.c_str());
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 401);
  EXPECT_EQ(json::parse(r->body)["error"]["code"], "unauthorized");
  EXPECT_EQ(status()["scans_processed"], 1);
}

TEST_F(Server, TilesAndOctreeDownloadsNeverFailOrTearDuringIngest) {
  REQUIRE_KITTI();
  start();
  const KittiSequence seq(sequenceDir());
  std::atomic<bool> done{false};
  std::atomic<int> post_failures{0}, posted{0};
  std::thread poster([&] {
    httplib::Client c(server_->host(), server_->port());
    c.set_read_timeout(120, 0);
    for (int k = 0; k < 30; ++k) {
      const int f = k % 10;
      Pose pose = seq.pose(f);
      pose.translation().x() += 8.0 * (k / 10);
      const std::string body = readFile(seq.scanPath(f));
      auto r = c.Post(("/api/v1/scans?pose=" + poseQuery(pose)).c_str(), auth(), body,
                      "application/octet-stream");
      if (!r || r->status != 200) ++post_failures;
      ++posted;
    }
    done = true;
  });
  int tiles = 0, trees = 0, voxels = 0, scans = 0;
  std::vector<std::string> failures;
  httplib::Client c(server_->host(), server_->port());
  c.set_read_timeout(120, 0);
  while (!done || tiles == 0) {
    const json st = status();
    const double vx = st["vehicle"].is_null() ? 0.0 : st["vehicle"]["x"].get<double>();
    const double vy = st["vehicle"].is_null() ? 0.0 : st["vehicle"]["y"].get<double>();
    const double span = 256 * 0.33;
    const std::string tile = "/api/v1/terrain/tiles/20/" +
                             std::to_string(long(std::floor(vx / span))) + "/" +
                             std::to_string(long(std::floor(-vy / span))) +
                             ".png?encoding=" + (tiles % 2 ? "gray16" : "terrarium");
    auto t = c.Get(tile.c_str());
    if (!t || t->status != 200) {
      failures.push_back("tile " + tile);
    } else {
      const cv::Mat m = cv::imdecode(std::vector<std::uint8_t>(t->body.begin(), t->body.end()),
                                     cv::IMREAD_UNCHANGED);
      if (m.rows != 256 || m.cols != 256) failures.push_back("tile did not decode");
      ++tiles;
    }
    auto bt = c.Get("/api/v1/octree.bt");
    if (!bt || bt->status != 200) {
      failures.push_back("octree.bt");
    } else {
      std::istringstream in(bt->body);
      octomap::OcTree tree(0.1);
      if (!tree.readBinary(in)) failures.push_back("octree.bt did not load");
      ++trees;
    }
    auto v = c.Get("/api/v1/octree/voxels.bin?max_voxels=50000");
    if (!v || v->status != 200 ||
        v->body.size() != 16 * std::stoul(v->get_header_value("X-Voxel-Count")))
      failures.push_back("voxels.bin");
    else
      ++voxels;
    auto s = c.Get("/api/v1/scans/last.bin?max_points=20000");
    if (!s || s->status != 200 ||
        s->body.size() != 16 * std::stoul(s->get_header_value("X-Point-Count")))
      failures.push_back("last.bin");
    else
      ++scans;
  }
  poster.join();
  EXPECT_EQ(post_failures.load(), 0);
  EXPECT_TRUE(failures.empty()) << failures.size() << " failures, first: " << failures.front();
  EXPECT_GT(tiles, 0);
  EXPECT_GT(trees, 0);
  EXPECT_GT(voxels, 0);
  EXPECT_GT(scans, 0);
  waitProcessed(30);
}

TEST_F(Server, ViewerRoutesStatusMetricsAndStaticFiles) {
  REQUIRE_KITTI();
  start();
  auto empty = client_->Get("/api/v1/scans/last.bin");
  ASSERT_TRUE(empty && empty->status == 200);
  EXPECT_EQ(empty->get_header_value("X-Point-Count"), "0");
  EXPECT_TRUE(empty->body.empty());
  EXPECT_EQ(json::parse(client_->Get("/api/v1/path")->body)["points"].size(), 0u);
  EXPECT_TRUE(status()["vehicle"].is_null());

  const KittiSequence seq(sequenceDir());
  // One connection: its requests run one after another on one server thread, so each scan
  // answer's write is observed (after it was written) before the next request is read.
  client_->set_keep_alive(true);
  for (int f = 0; f < 3; ++f) {
    auto r = postScan(seq, f);
    ASSERT_EQ(r->status, 200);
    // Where the request's time went (scan_request_timing.hpp): every stage, and they add up to
    // no more than the handler's own X-Total-Ms (decode … handoff; the body read is before it).
    const std::string timing = r->get_header_value("Server-Timing");
    double handler_stages = 0.0;
    for (const char* stage : {"read", "decode", "queue", "prepare", "segmentation", "handoff"}) {
      const std::string key = std::string(stage) + ";dur=";
      const auto at = timing.find(key);
      ASSERT_NE(at, std::string::npos) << stage << " in " << timing;
      const double ms = std::stod(timing.substr(at + key.size()));
      EXPECT_GE(ms, 0.0) << stage;
      if (std::string(stage) != "read") handler_stages += ms;
    }
    EXPECT_LE(handler_stages, std::stod(r->get_header_value("X-Total-Ms")) + 0.01) << timing;
    EXPECT_NEAR(std::stod(timing.substr(timing.find("segmentation;dur=") + 17)),
                std::stod(r->get_header_value("X-Segmentation-Ms")), 0.0015);
  }
  const json st = waitProcessed(3);
  auto last = client_->Get("/api/v1/scans/last.bin");
  ASSERT_TRUE(last && last->status == 200);
  const std::size_t n = std::stoul(last->get_header_value("X-Point-Count"));
  const PointCloud cloud = seq.readScan(2);
  EXPECT_EQ(n, cloud.size());  // KITTI points are all finite
  ASSERT_EQ(last->body.size(), n * 16);
  std::vector<float> v(n * 4);
  std::memcpy(v.data(), last->body.data(), last->body.size());
  const Eigen::Vector3d first =
      seq.pose(2) * Eigen::Vector3d(cloud.points[0].x, cloud.points[0].y, cloud.points[0].z);
  EXPECT_NEAR(v[0], first.x(), 1e-3);
  EXPECT_NEAR(v[1], first.y(), 1e-3);
  EXPECT_NEAR(v[2], first.z(), 1e-3);
  for (std::size_t i = 0; i < n; ++i) ASSERT_TRUE(v[4 * i + 3] >= 0 && v[4 * i + 3] <= 3);
  auto thin = client_->Get("/api/v1/scans/last.bin?max_points=1000");
  EXPECT_LE(std::stoul(thin->get_header_value("X-Point-Count")), 1000u);
  EXPECT_GE(std::stoul(thin->get_header_value("X-Point-Count")), 900u);

  const json path = json::parse(client_->Get("/api/v1/path")->body);
  ASSERT_EQ(path["points"].size(), 3u);
  EXPECT_NEAR(path["points"][1][0].get<double>(), seq.pose(1).translation().x(), 1e-9);
  EXPECT_NEAR(st["vehicle"]["x"].get<double>(), seq.pose(2).translation().x(), 1e-9);

  for (const char* k : {"scans_processed", "points_processed", "scans_rejected", "scans_per_second",
                        "ingest_queue_depth", "octree_queue_depth", "octree_lag_scans", "uptime_s"})
    EXPECT_TRUE(st.contains(k)) << k;
  for (const char* k : {"segmentation", "move", "rasterize", "patches", "interpolate", "classify",
                        "segmentation_median"})
    EXPECT_TRUE(st["timing_ms"][k].is_number()) << k;
  for (const char* k :
       {"nodes", "leaves", "memory_bytes", "resolution_m", "scans_inserted", "insert_ms_last"})
    EXPECT_TRUE(st["octree"][k].is_number()) << k;
  EXPECT_EQ(st["grid"]["cells"], 364);
  EXPECT_EQ(st["points_processed"].get<std::size_t>(),
            seq.readScan(0).size() + seq.readScan(1).size() + cloud.size());

  auto metrics = client_->Get("/metrics");
  ASSERT_TRUE(metrics && metrics->status == 200);
  EXPECT_NE(metrics->body.find("terragrid_scans_total 3\n"), std::string::npos) << metrics->body;
  EXPECT_NE(metrics->body.find("terragrid_stage_seconds_count{stage=\"rasterize\"} 3\n"),
            std::string::npos);
  // The request's own stages, every answered scan once.
  for (const char* stage :
       {"read_body", "decode", "queue_wait", "prepare", "handoff", "answer", "write"})
    EXPECT_NE(metrics->body.find("terragrid_stage_seconds_count{stage=\"" + std::string(stage) +
                                 "\"} 3\n"),
              std::string::npos)
        << stage;
  EXPECT_NE(metrics->body.find("terragrid_octree_memory_bytes"), std::string::npos);
  EXPECT_EQ(json::parse(client_->Get("/healthz")->body)["status"], "ok");
  EXPECT_EQ(client_->Get("/api/v1/healthz")->status, 200);

  // The viewer page, and nothing outside web/.
  const std::string index = std::string(TERRAGRID_SOURCE_DIR) + "/web/index.html";
  if (fs::exists(index)) {
    auto page = client_->Get("/");
    ASSERT_TRUE(page && page->status == 200);
    EXPECT_EQ(page->body, readFile(index));
  }
  for (const char* bad : {"/../CMakeLists.txt", "/%2e%2e/CMakeLists.txt", "/..%2fCMakeLists.txt"}) {
    auto r = client_->Get(bad);
    EXPECT_TRUE(!r || r->status == 404 || r->status == 400) << bad;
  }
}

TEST_F(Server, ScansWithoutAPoseUseThePosesPostedByStamp) {
  REQUIRE_KITTI();
  // This test is about which posted pose a scan takes, not about its age: a scan without a stamp
  // takes the latest pose, whose age is wall-clock time since it was posted, and on a loaded
  // machine the scans before it can take longer than the default pose.max_age_s = 1 s
  // (the stale-pose refusal has its own test in test_bad_input.cpp).
  start({"--set", "pose.max_age_s=0"});  // no age limit
  const KittiSequence seq(sequenceDir());
  auto post_pose = [&](double stamp, double x) {
    json j = {{"stamp", stamp}, {"matrix", {1, 0, 0, x, 0, 1, 0, 0, 0, 0, 1, 1.73, 0, 0, 0, 1}}};
    return client_->Post("/api/v1/poses", auth(), j.dump(), "application/json");
  };
  ASSERT_EQ(post_pose(10.0, 0.0)->status, 200);
  ASSERT_EQ(post_pose(11.0, 4.0)->status, 200);
  const std::string body = readFile(seq.scanPath(0));
  auto r = client_->Post("/api/v1/scans?stamp=10.25", auth(), body, "application/octet-stream");
  ASSERT_TRUE(r && r->status == 200) << (r ? r->body : "");
  json st = waitProcessed(1);
  EXPECT_NEAR(st["vehicle"]["x"].get<double>(), 1.0, 1e-9);  // interpolated
  r = client_->Post("/api/v1/scans", auth(), body, "application/octet-stream");
  ASSERT_TRUE(r && r->status == 200) << (r ? r->body : "");
  st = waitProcessed(2);
  EXPECT_NEAR(st["vehicle"]["x"].get<double>(), 4.0, 1e-9);  // no stamp: the latest
  json q = {{"stamp", 12.0}, {"position", {9.0, 1.0, 1.73}}, {"orientation", {0, 0, 0, 1}}};
  ASSERT_EQ(client_->Post("/api/v1/poses", auth(), q.dump(), "application/json")->status, 200);
  // After the last: the last (with an age limit, farther is refused: see test_bad_input.cpp).
  r = client_->Post("/api/v1/scans?stamp=12.5", auth(), body, "application/octet-stream");
  ASSERT_TRUE(r && r->status == 200) << (r ? r->body : "");
  st = waitProcessed(3);
  EXPECT_NEAR(st["vehicle"]["x"].get<double>(), 9.0, 1e-9);
  EXPECT_NEAR(st["vehicle"]["y"].get<double>(), 1.0, 1e-9);
  EXPECT_EQ(st["poses"], 3);
}

// The server's own connection layer (BufferedHttpServer): a kept-alive connection carries many
// requests (more than httplib's default of 5), requests sent back to back in one write are
// answered in order, a body that arrives in slow pieces is read whole, and a body cut short by
// a closing client changes nothing.
TEST_F(Server, OneConnectionCarriesPipelinedRequestsSlowBodiesAndCutBodies) {
  REQUIRE_KITTI();
  start();
  const KittiSequence seq(sequenceDir());
  const std::string body = readFile(seq.scanPath(0));
  const std::size_t points = body.size() / 16;
  const std::string head = "POST /api/v1/scans?pose=" + poseQuery(seq.pose(0)) +
                           " HTTP/1.1\r\nHost: t\r\nAuthorization: Bearer " + kToken +
                           "\r\nAccept: application/octet-stream\r\nContent-Type: "
                           "application/octet-stream\r\nContent-Length: " +
                           std::to_string(body.size()) + "\r\n\r\n";
  const std::string health = "GET /api/v1/healthz HTTP/1.1\r\nHost: t\r\n\r\n";

  bench::RawHttpClient raw(server_->host(), server_->port());
  // Pipelined: a scan and a GET in one write, both answered, in order.
  ASSERT_TRUE(raw.sendBytes(head + body + health));
  bench::RawResponse first, second;
  ASSERT_TRUE(raw.receive(first));
  EXPECT_EQ(first.status, 200);
  EXPECT_EQ(first.body.size(), points);
  ASSERT_TRUE(raw.receive(second));
  EXPECT_EQ(second.status, 200);
  EXPECT_NE(second.body.find("ok"), std::string::npos) << second.body;

  // A body in three pieces 100 ms apart: read whole, same labels.
  ASSERT_TRUE(raw.sendBytes(head + body.substr(0, 1000)));
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  ASSERT_TRUE(raw.sendBytes(body.substr(1000, 700000)));
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  ASSERT_TRUE(raw.sendBytes(body.substr(701000)));
  bench::RawResponse slow;
  ASSERT_TRUE(raw.receive(slow));
  EXPECT_EQ(slow.status, 200);
  EXPECT_EQ(slow.body.size(), points);

  // Twelve more requests on the same connection, none of them closing it.
  for (int i = 0; i < 12; ++i) {
    bench::RawResponse r = raw.post(
        "/api/v1/poses", "Authorization: Bearer " + kToken + "\r\n",
        R"({"stamp": )" + std::to_string(i) + R"(, "matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0]})",
        "application/json");
    EXPECT_EQ(r.status, 200) << r.body;
    EXPECT_NE(r.header("connection"), "close") << "request " << i;
  }
  json s = waitProcessed(2);
  EXPECT_EQ(s["scans_processed"], 2);
  EXPECT_EQ(s["poses"], 12);

  // A client that sends half a body and closes: no scan, no answer, the server goes on.
  {
    bench::RawHttpClient cut(server_->host(), server_->port());
    ASSERT_TRUE(cut.sendBytes(head + body.substr(0, body.size() / 2)));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  s = status();
  EXPECT_EQ(s["scans_processed"], 2);
  bench::RawResponse again =
      raw.post("/api/v1/scans?pose=" + poseQuery(seq.pose(1)),
               "Authorization: Bearer " + kToken + "\r\nAccept: application/octet-stream\r\n",
               readFile(seq.scanPath(1)), "application/octet-stream");
  EXPECT_EQ(again.status, 200);
  EXPECT_EQ(again.body.size() * 16, readFile(seq.scanPath(1)).size());
}

TEST_F(Server, TokenFromTheEnvironmentAndOpenGets) {
  server_ = std::make_unique<test::ServerProcess>(
      std::vector<std::string>{}, std::vector<std::string>{"TERRAGRID_TOKEN=envtok"});
  ASSERT_TRUE(server_->ready());
  client_ = std::make_unique<httplib::Client>(server_->host(), server_->port());
  EXPECT_EQ(client_->Get("/api/v1/status")->status, 200);  // GETs need no token
  auto r = client_->Post("/api/v1/map/reset", "", "application/json");
  EXPECT_EQ(r->status, 401);
  r = client_->Post("/api/v1/map/reset", {{"Authorization", "Bearer envtok"}}, "",
                    "application/json");
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(server_->host(), "127.0.0.1");  // loopback by default
}

// Downloads are spooled into an unlinked file in $TMPDIR (std::tmpfile would ignore it and fill
// /tmp): with TMPDIR a folder of ours the download works and leaves nothing there; with TMPDIR
// a folder that does not exist it fails with a message naming the folder, and the server goes on.
TEST_F(Server, DownloadsSpoolInTmpdirAndAMissingOneIsNamed) {
  char made[] = "/tmp/terragrid_tmpdir_XXXXXX";
  ASSERT_NE(mkdtemp(made), nullptr);
  const std::string dir = made;
  const std::string box = "/api/v1/octree.bt?min=-20,-20,-5&max=20,20,5";
  {
    server_ = std::make_unique<test::ServerProcess>(std::vector<std::string>{},
                                                    std::vector<std::string>{"TMPDIR=" + dir});
    ASSERT_TRUE(server_->ready());
    httplib::Client c(server_->host(), server_->port());
    auto r = c.Get(box);
    ASSERT_TRUE(r);
    EXPECT_EQ(r->status, 200);
    EXPECT_GT(r->body.size(), 0u);
    EXPECT_EQ(std::distance(std::filesystem::directory_iterator(dir),
                            std::filesystem::directory_iterator()),
              0);
    server_.reset();
  }
  const std::string missing = dir + "/gone";
  server_ = std::make_unique<test::ServerProcess>(std::vector<std::string>{},
                                                  std::vector<std::string>{"TMPDIR=" + missing});
  ASSERT_TRUE(server_->ready());
  httplib::Client c(server_->host(), server_->port());
  auto r = c.Get(box);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 500);
  EXPECT_NE(r->body.find(missing), std::string::npos) << r->body;
  EXPECT_NE(r->body.find("TMPDIR"), std::string::npos) << r->body;
  EXPECT_EQ(c.Get("/api/v1/status")->status, 200);
  EXPECT_EQ(c.Get("/api/v1/octree.bt")->status, 200);  // the whole live tree needs no file
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace terragrid

namespace terragrid {
namespace {

TEST_F(Server, SigtermFinishesTheScanInFlightAndExitsZero) {
  REQUIRE_KITTI();
  start();
  const KittiSequence seq(sequenceDir());
  const std::string body = readFile(seq.scanPath(0));
  std::atomic<int> ok{0}, started{0};
  std::atomic<bool> bad_answer{false};
  std::thread poster([&] {
    httplib::Client c(server_->host(), server_->port());
    c.set_read_timeout(60, 0);
    for (int k = 0; k < 200; ++k) {
      ++started;
      auto r = c.Post(("/api/v1/scans?pose=" + poseQuery(seq.pose(0))).c_str(), auth(), body,
                      "application/octet-stream");
      if (!r) break;  // the server is gone: refused or closed before the request was read
      if (r->status == 200) {
        ++ok;
      } else if (r->status != 503) {
        bad_answer = true;  // anything else would be a half-finished scan
      }
    }
  });
  while (ok < 3) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  EXPECT_EQ(server_->stop(), 0);
  poster.join();
  EXPECT_FALSE(bad_answer);
  EXPECT_GE(ok.load(), 3);
  EXPECT_LT(started.load(), 200);  // it did stop
}

}  // namespace
}  // namespace terragrid

namespace terragrid {
namespace {

// Many clients against a one-slot ingest queue: every answer is labels or a 503 with
// Retry-After, and the counters add up to exactly what the clients saw.
TEST_F(Server, AFullIngestQueueAnswers503AndTheCountsAddUp) {
  REQUIRE_KITTI();
  start({"--set", "server.ingest_queue_capacity=1", "--set", "octree.enabled=false"});
  const KittiSequence seq(sequenceDir());
  const std::string body = readFile(seq.scanPath(0));
  std::atomic<int> ok{0}, full{0}, other{0};
  std::vector<std::thread> clients;
  for (int t = 0; t < 6; ++t) {
    clients.emplace_back([&] {
      httplib::Client c(server_->host(), server_->port());
      c.set_read_timeout(60, 0);
      for (int k = 0; k < 15; ++k) {
        auto r = c.Post(("/api/v1/scans?pose=" + poseQuery(seq.pose(0))).c_str(), auth(), body,
                        "application/octet-stream");
        if (r && r->status == 200) {
          ++ok;
        } else if (r && r->status == 503 && r->get_header_value("Retry-After") == "1" &&
                   json::parse(r->body)["error"]["code"] == "queue_full") {
          ++full;
        } else {
          ++other;
        }
      }
    });
  }
  for (auto& c : clients) c.join();
  std::printf("%d labelled, %d answered 503\n", ok.load(), full.load());
  EXPECT_EQ(other.load(), 0);
  EXPECT_EQ(ok + full, 90);
  const json s = waitProcessed(static_cast<std::uint64_t>(ok.load()));
  EXPECT_EQ(s["scans_processed"].get<int>(), ok.load());
  EXPECT_EQ(s["scans_rejected"].get<int>(), full.load());
  EXPECT_EQ(s["ingest_queue_capacity"], 1);
}

// What GIS tools and polling clients need from the terrain and octree downloads: TileJSON without
// WGS84 fields misused (the metric extent under its own keys, also before the first scan), ETags
// answered with 304 on If-None-Match, min_confidence=, a fixed colour range, and the heightmap's
// world file.
TEST_F(Server, TerrainDownloadsServeGisToolsAndConditionalGets) {
  REQUIRE_KITTI();
  start();
  const KittiSequence seq(sequenceDir());
  auto tj0 = client_->Get("/api/v1/terrain/tiles.json");
  ASSERT_TRUE(tj0 && tj0->status == 200);
  const json before = json::parse(tj0->body);
  EXPECT_FALSE(before.contains("bounds"));
  EXPECT_FALSE(before.contains("center"));
  ASSERT_TRUE(before["extent_m"].is_array()) << tj0->body;
  ASSERT_EQ(before["extent_m"].size(), 4u);
  for (int f = 0; f < 3; ++f) ASSERT_EQ(postScan(seq, f)->status, 200);
  const json st = waitProcessed(3, true);
  const double vx = st["vehicle"]["x"], vy = st["vehicle"]["y"];
  const json tiles =
      json::parse(client_->Get("/api/v1/terrain/tiles.json?min_confidence=0.1")->body);
  const auto& e = tiles["extent_m"];
  EXPECT_LT(e[0].get<double>(), vx);
  EXPECT_GT(e[2].get<double>(), vx);
  EXPECT_LT(e[1].get<double>(), vy);
  EXPECT_GT(e[3].get<double>(), vy);
  EXPECT_DOUBLE_EQ(tiles["min_confidence"].get<double>(), 0.1);
  EXPECT_NE(tiles["tiles"][0].get<std::string>().find("min_confidence=0.1"), std::string::npos);

  // The tile under the vehicle at the native zoom.
  const double span = 256 * 0.33;
  const std::string tile = "/api/v1/terrain/tiles/20/" +
                           std::to_string(static_cast<long>(std::floor(vx / span))) + "/" +
                           std::to_string(static_cast<long>(std::floor(-vy / span))) + ".png";
  auto first = client_->Get(tile.c_str());
  ASSERT_TRUE(first && first->status == 200);
  const std::string etag = first->get_header_value("ETag");
  ASSERT_FALSE(etag.empty());
  auto same = client_->Get(tile.c_str(), {{"If-None-Match", etag}});
  ASSERT_TRUE(same);
  EXPECT_EQ(same->status, 304);
  EXPECT_TRUE(same->body.empty());
  EXPECT_EQ(same->get_header_value("ETag"), etag);
  auto listed = client_->Get(tile.c_str(), {{"If-None-Match", "\"other\", W/" + etag}});
  EXPECT_EQ(listed->status, 304);
  auto other = client_->Get(tile.c_str(), {{"If-None-Match", "\"other\""}});
  EXPECT_EQ(other->status, 200);
  EXPECT_EQ(other->body, first->body);
  // Another encoding is another entity.
  auto gray = client_->Get((tile + "?encoding=gray16").c_str(), {{"If-None-Match", etag}});
  EXPECT_EQ(gray->status, 200);
  EXPECT_NE(gray->get_header_value("ETag"), etag);

  // min_confidence hides weak cells: fewer opaque pixels at 0.1 than at the default.
  auto opaque = [&](const std::string& query) {
    auto r = client_->Get((tile + query).c_str());
    EXPECT_TRUE(r && r->status == 200) << query;
    const cv::Mat m = cv::imdecode(std::vector<std::uint8_t>(r->body.begin(), r->body.end()),
                                   cv::IMREAD_UNCHANGED);
    std::vector<cv::Mat> ch;
    cv::split(m, ch);
    return cv::countNonZero(ch[3]);
  };
  const int all = opaque(""), trusted = opaque("?min_confidence=0.1"),
            none = opaque("?min_confidence=1");
  EXPECT_GT(all, trusted);
  EXPECT_GT(trusted, 0);
  EXPECT_LE(none, trusted);
  for (const char* bad : {"?min_confidence=2", "?min_confidence=-0.1", "?min_confidence=x",
                          "?encoding=color&min=3", "?encoding=color&min=3&max=2"}) {
    auto r = client_->Get((tile + bad).c_str());
    ASSERT_TRUE(r);
    EXPECT_EQ(r->status, 400) << bad;
    EXPECT_EQ(json::parse(r->body)["error"]["code"], "bad_query") << bad;
  }
  // A fixed colour range is what the answer says it used.
  auto color = client_->Get((tile + "?encoding=color&min=-5&max=10").c_str());
  EXPECT_EQ(color->get_header_value("X-Color-Min"), "-5");
  EXPECT_EQ(color->get_header_value("X-Color-Max"), "10");
  // /terrain/height takes min_confidence too.
  const std::string at =
      "/api/v1/terrain/height?x=" + std::to_string(vx) + "&y=" + std::to_string(vy);
  EXPECT_FALSE(
      json::parse(client_->Get((at + "&min_confidence=1").c_str())->body)["known"].get<bool>());

  // The world file places the heightmap as its headers do.
  auto hm = client_->Get("/api/v1/terrain/heightmap.png?encoding=gray16");
  auto pgw = client_->Get("/api/v1/terrain/heightmap.pgw");
  ASSERT_TRUE(hm && pgw && pgw->status == 200);
  EXPECT_EQ(pgw->get_header_value("X-Terrain-Scans"), hm->get_header_value("X-Terrain-Scans"));
  std::istringstream lines(pgw->body);
  std::vector<double> w;
  for (double d; lines >> d;) w.push_back(d);
  ASSERT_EQ(w.size(), 6u) << pgw->body;
  const double mpp = std::stod(hm->get_header_value("X-Metres-Per-Pixel"));
  EXPECT_NEAR(w[0], mpp, 1e-6);
  EXPECT_EQ(w[1], 0.0);
  EXPECT_EQ(w[2], 0.0);
  EXPECT_NEAR(w[3], -mpp, 1e-6);
  EXPECT_NEAR(w[4], std::stod(hm->get_header_value("X-Map-West")) + mpp / 2, 1e-5);
  EXPECT_NEAR(w[5], std::stod(hm->get_header_value("X-Map-North")) - mpp / 2, 1e-5);

  // The octree downloads: ETag and 304; the .bt pruned (writing it again pruned changes nothing).
  // With a box the file is written into a temporary file and sent from it (SpooledBody): the
  // same contract, its length announced.
  for (const char* path :
       {"/api/v1/octree.bt", "/api/v1/octree.ot", "/api/v1/octree.bt?min=-50,-50,-10&max=50,50,10",
        "/api/v1/octree.ot?min=-50,-50,-10&max=50,50,10"}) {
    auto o = client_->Get(path);
    ASSERT_TRUE(o && o->status == 200);
    const std::string tag = o->get_header_value("ETag");
    ASSERT_FALSE(tag.empty()) << path;
    EXPECT_FALSE(o->body.empty()) << path;
    EXPECT_EQ(o->get_header_value("Content-Length"), std::to_string(o->body.size())) << path;
    const auto same = client_->Get(path, {{"If-None-Match", tag}});
    ASSERT_TRUE(same);
    EXPECT_EQ(same->status, 304) << path;
    EXPECT_TRUE(same->body.empty()) << path;
    const auto other = client_->Get(path, {{"If-None-Match", "\"other\""}});
    ASSERT_TRUE(other && other->status == 200) << path;
    EXPECT_EQ(other->body, o->body) << path;
    EXPECT_EQ(other->get_header_value("ETag"), tag) << path;
  }
  const std::string bt = client_->Get("/api/v1/octree.bt")->body;
  octomap::OcTree tree(0.1);
  std::istringstream in(bt);
  ASSERT_TRUE(tree.readBinary(in));
  const std::size_t nodes = tree.size();
  tree.prune();
  EXPECT_EQ(tree.size(), nodes) << "the .bt download is not pruned";
}

}  // namespace
}  // namespace terragrid
