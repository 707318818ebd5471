// The map store through a real terragrid-server: a real SQLite file in a temporary folder, real
// HTTP on a loopback port, real SIGKILL. Scans come from the analytic scene of
// tests/core/synthetic_scene.hpp (no ../shared needed): a 64-beam sensor driving along +x over
// flat ground with boxes beside the road.
#include <gtest/gtest.h>
#include <octomap/OcTree.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/utsname.h>
#include <unistd.h>
#include <opencv2/imgcodecs.hpp>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <thread>

#include "../core/synthetic_scene.hpp"
#include "../server/octree_voxels.hpp"
#include "../server/server_process.hpp"
#include "temp_dir.hpp"
#include "terragrid/pose.hpp"
// httplib after Eigen (its <resolv.h> defines `_res`).
#include <httplib.h>

namespace terragrid {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using Clock = std::chrono::steady_clock;

struct TempDir : test::TempDir {
  TempDir() : test::TempDir("terragrid_store_server") {}
};

test::SyntheticScene roadScene() {
  test::SyntheticScene scene;
  scene.azimuth_steps = 600;  // ~38k points per scan: quick, still dense enough for patches
  for (int i = -6; i < 40; ++i) {
    const float x = 10.f * static_cast<float>(i);
    scene.boxes.push_back({{x, 6.f, 0.f}, {x + 2.f, 8.f, 1.5f}});
    scene.boxes.push_back({{x + 5.f, -9.f, 0.f}, {x + 6.f, -8.f, 2.5f}});
  }
  return scene;
}

// The sensor at (x, y) over the scene's ground (axes aligned with the map).
std::string poseAt(const test::SyntheticScene& scene, float x, float y) {
  Pose p = Pose::Identity();
  p.translation() = Eigen::Vector3d(x, y, scene.groundAt(x) + scene.sensor_height);
  return poseToString(p);
}

std::string body(const PointCloud& cloud) {
  std::string b(cloud.points.size() * 16, '\0');
  for (std::size_t i = 0; i < cloud.points.size(); ++i) {
    const float v[4] = {cloud.points[i].x, cloud.points[i].y, cloud.points[i].z,
                        cloud.points[i].intensity};
    std::memcpy(&b[i * 16], v, 16);
  }
  return b;
}

class StoreServer {
 public:
  explicit StoreServer(std::vector<std::string> args) {
    server_ = std::make_unique<test::ServerProcess>(args);
    if (!server_->ready()) return;
    client_ = std::make_unique<httplib::Client>(server_->host(), server_->port());
    client_->set_read_timeout(60, 0);
  }
  bool ready() const { return client_ != nullptr; }
  httplib::Client& http() { return *client_; }
  test::ServerProcess& process() { return *server_; }

  // POSTs the scan seen from (x, y); the labels (empty on an error).
  std::string drive(const test::SyntheticScene& scene, float x, float y) {
    const PointCloud cloud = scene.scan(x, 0.f);
    (void)y;
    auto r = client_->Post(("/api/v1/scans?pose=" + poseAt(scene, x, 0.f)).c_str(),
                           {{"Accept", "application/octet-stream"}}, body(cloud),
                           "application/octet-stream");
    if (!r || r->status != 200) return {};
    ++posted_;
    return r->body;
  }
  // The scan the scene gives at local x, posted with the sensor `offset` metres farther along x:
  // the scene's boxes then stand `offset` metres out (a straight track far from the origin).
  std::string driveFar(const test::SyntheticScene& scene, float x, double offset) {
    const PointCloud cloud = scene.scan(x, 0.f);
    Pose p = Pose::Identity();
    p.translation() = Eigen::Vector3d(offset + x, 0.0, scene.groundAt(x) + scene.sensor_height);
    auto r = client_->Post(("/api/v1/scans?pose=" + poseToString(p)).c_str(),
                           {{"Accept", "application/octet-stream"}}, body(cloud),
                           "application/octet-stream");
    if (!r || r->status != 200) return {};
    ++posted_;
    return r->body;
  }
  json status() {
    auto r = client_->Get("/api/v1/status");
    return r && r->status == 200 ? json::parse(r->body) : json();
  }
  // Waits (bounded) until the octree has every scan posted: the server answers a scan's labels
  // before it hands the scan to the octree, so a lag of 0 alone may come before the last one.
  void waitOctree() {
    for (int i = 0; i < 1500; ++i) {
      const json s = status();
      if (!s.is_null() && s["octree"]["scans_submitted"].get<std::uint64_t>() >= posted_ &&
          s["octree_lag_scans"].get<std::uint64_t>() == 0)
        return;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    ADD_FAILURE() << "the octree did not catch up";
  }
  std::string get(const std::string& path, int expect = 200) {
    auto r = client_->Get(path.c_str());
    EXPECT_TRUE(r) << path;
    if (!r) return {};
    EXPECT_EQ(r->status, expect) << path << ": " << r->body.substr(0, 300);
    return r->body;
  }

 private:
  std::unique_ptr<test::ServerProcess> server_;
  std::unique_ptr<httplib::Client> client_;
  std::uint64_t posted_ = 0;  // scans answered 200 by this server
};

std::vector<std::string> storeArgs(const std::string& dir, double interval_s) {
  return {"--set", "store.enabled=true",
          "--set", "store.path=\"" + dir + "/map.sqlite\"",
          "--set", "store.checkpoint_interval_s=" + std::to_string(interval_s)};
}

// The tiles around the drive (native zoom: 84.48 m per tile; one coarser zoom).
std::vector<std::string> tilePaths() {
  std::vector<std::string> out;
  for (int x = -1; x <= 2; ++x)
    for (int y = -1; y <= 0; ++y)
      out.push_back("/api/v1/terrain/tiles/20/" + std::to_string(x) + "/" + std::to_string(y) +
                    ".png");
  out.push_back("/api/v1/terrain/tiles/18/0/-1.png");
  out.push_back("/api/v1/terrain/tiles/18/0/0.png?layer=confidence&encoding=gray16");
  return out;
}

using test::voxels;

// ---- labels: the store changes nothing where the vehicle has not been ---------------------------

TEST(StoreServer, LabelsAreByteIdenticalWithTheStoreOnAndOffOnANewDrive) {
  TempDir dir;
  const auto scene = roadScene();
  StoreServer on(storeArgs(dir.path(), 0.3));
  StoreServer off({});
  ASSERT_TRUE(on.ready() && off.ready());
  int differing = 0;
  for (int i = 0; i < 90; ++i) {
    const float x = 1.1f * static_cast<float>(i);  // cells leave the 120 m window from scan ~1
    const std::string a = on.drive(scene, x, 0.f), b = off.drive(scene, x, 0.f);
    ASSERT_FALSE(a.empty());
    ASSERT_EQ(a.size(), b.size());
    differing += a != b;
  }
  EXPECT_EQ(differing, 0) << "scans whose labels differ with the store on";
  // Back over mapped ground: entering cells now come from the store.
  for (int i = 0; i < 30; ++i) ASSERT_FALSE(on.drive(scene, 99.f - 3.f * i, 0.f).empty());
  const json s = on.status()["store"];
  EXPECT_TRUE(s["enabled"].get<bool>());
  EXPECT_GT(s["prior_cells"].get<std::uint64_t>(), 0u) << s.dump();
  EXPECT_GT(s["checkpoints"].get<std::uint64_t>(), 0u) << s.dump();
  EXPECT_EQ(s["errors"].get<std::uint64_t>(), 0u) << s.dump();
}

// The vehicle's chunk cache keeps clean chunks only as far as the read-ahead reaches (the window's
// half, store.prefetch_margin_m and a chunk: 100.6 m by default); a vehicle that turns back finds
// those behind read again. With the earlier keep distance (three margins, 160.6 m) the cache held
// 21-22 columns of chunks behind and under the 120 m window here instead of at most 17.
TEST(StoreServer, TheChunkCacheKeepsCleanChunksAsFarAsTheReadAheadReaches) {
  TempDir dir;
  const auto scene = roadScene();
  StoreServer s(storeArgs(dir.path(), 3600.0));  // no timed checkpoint: only those asked for
  ASSERT_TRUE(s.ready());
  for (int i = 0; i < 100; ++i) ASSERT_FALSE(s.drive(scene, 3.f * i, 0.f).empty());
  // Everything committed is clean: the checkpoint's trim leaves what lies near the vehicle.
  ASSERT_EQ(s.http().Post("/api/v1/map/checkpoint", "", "application/json")->status, 200);
  json st = s.status()["store"];
  EXPECT_EQ(st["chunks_read"].get<std::uint64_t>(), 0u) << "nothing was stored before" << st.dump();
  const double chunk = 32 * 0.33, half = 60.0, keep = half + 30.0 + chunk;
  // Columns from `keep` behind the vehicle to the window's front edge, rows across the window.
  const auto columns = static_cast<std::uint64_t>((keep + half + chunk) / chunk) + 1;
  const auto rows = static_cast<std::uint64_t>(2.0 * half / chunk) + 2;
  EXPECT_LE(st["cached_chunks"].get<std::uint64_t>(), columns * rows) << st.dump();
  EXPECT_GT(st["cached_chunks"].get<std::uint64_t>(), 0u) << st.dump();
  // Back 150 m: the chunks dropped behind are read ahead again as they come within reach.
  for (int i = 0; i < 50; ++i) ASSERT_FALSE(s.drive(scene, 297.f - 3.f * i, 0.f).empty());
  for (int i = 0; i < 500 && s.status()["store"]["chunks_read"].get<std::uint64_t>() == 0; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  st = s.status()["store"];
  EXPECT_GT(st["chunks_read"].get<std::uint64_t>(), 0u) << st.dump();
  EXPECT_GT(st["prior_cells"].get<std::uint64_t>(), 0u) << st.dump();
  EXPECT_NE(s.get("/metrics").find("\nterragrid_store_chunks_read_total "), std::string::npos);
  EXPECT_EQ(s.process().stop(), 0);
}

// ---- far behind: the store answers what the live grid held when the place left it --------------

TEST(StoreServer, FarBehindTheStoreAnswersWhatTheLiveGridHeldWhenThePlaceLeftIt) {
  TempDir dir;
  const auto scene = roadScene();
  StoreServer s(storeArgs(dir.path(), 0.3));
  ASSERT_TRUE(s.ready());
  // Tile 21/0/0: x in [0, 42.24], y in [-42.24, 0] (0.165 m pixels), once wholly inside the
  // 120 m window, then (vehicle past x = 102) wholly out of it. Heights as gray16 pixels.
  const std::string tile = "/api/v1/terrain/tiles/21/0/0.png?encoding=gray16";
  const double pixel = 84.48 / 512.0;
  const int side = 256;
  std::vector<int> last_live(side * side, -1);  // the last pixel value while its cell was live
  struct Point {
    double x, y;
    json live;  // the last live answer
  };
  std::vector<Point> points;
  for (double x : {3.0, 12.5, 21.0, 33.7})
    for (double y : {-1.5, -7.9, -20.0}) points.push_back({x, y, json()});
  auto fetchTile = [&](std::uint64_t scans, cv::Mat& out) {
    for (int attempt = 0; attempt < 200; ++attempt) {  // until the view has scan `scans`
      auto r = s.http().Get(tile.c_str());
      if (!r || r->status != 200) break;
      if (r->get_header_value("X-Terrain-Scans") == std::to_string(scans)) {
        out = cv::imdecode(std::vector<std::uint8_t>(r->body.begin(), r->body.end()),
                           cv::IMREAD_UNCHANGED);
        return true;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    return false;
  };
  int scans = 0;
  for (; scans < 115; ++scans) {
    const float x = 1.5f * static_cast<float>(scans);
    ASSERT_FALSE(s.drive(scene, x, 0.f).empty());
    cv::Mat m;
    ASSERT_TRUE(fetchTile(static_cast<std::uint64_t>(scans + 1), m)) << "scan " << scans;
    ASSERT_EQ(m.type(), CV_16UC1);
    const json grid = s.status()["grid"];
    ASSERT_EQ(grid["scans"].get<int>(), scans + 1);  // nothing moved between the two answers
    const double res = grid["resolution_m"].get<double>();
    const double half = 0.5 * grid["cells"].get<double>() * res;
    const double west = grid["position"][0].get<double>() - half + res;  // one cell inside
    const double east = grid["position"][0].get<double>() + half - res;
    const double south = grid["position"][1].get<double>() - half + res;
    const double north = grid["position"][1].get<double>() + half - res;
    for (int r = 0; r < side; ++r)
      for (int c = 0; c < side; ++c) {
        const double px = (c + 0.5) * pixel, py = -(r + 0.5) * pixel;
        if (px > west && px < east && py > south && py < north)
          last_live[r * side + c] = m.at<std::uint16_t>(r, c);
      }
    for (Point& p : points) {
      const json h = json::parse(
          s.get("/api/v1/terrain/height?x=" + std::to_string(p.x) + "&y=" + std::to_string(p.y)));
      if (h["source"] == "live") p.live = h;
    }
  }
  // Far behind now: the tile and the heights come from the store (via a checkpoint or not).
  cv::Mat stored;
  ASSERT_TRUE(fetchTile(static_cast<std::uint64_t>(scans), stored));
  std::size_t compared = 0, equal = 0, known = 0;
  for (int r = 0; r < side; ++r)
    for (int c = 0; c < side; ++c) {
      const int v = last_live[r * side + c];
      ASSERT_GE(v, 0) << "pixel " << r << "," << c << " was never live";
      compared += 1;
      equal += stored.at<std::uint16_t>(r, c) == v;
      known += v != 0;
    }
  EXPECT_EQ(equal, compared) << "tile pixels that differ from the live grid at departure";
  EXPECT_GT(known, compared / 2) << "most of the tile is mapped ground";
  for (const Point& p : points) {
    ASSERT_FALSE(p.live.is_null()) << p.x << "," << p.y;
    const json h = json::parse(
        s.get("/api/v1/terrain/height?x=" + std::to_string(p.x) + "&y=" + std::to_string(p.y)));
    EXPECT_EQ(h["source"], "store") << p.x << "," << p.y;
    EXPECT_EQ(h["height"], p.live["height"]) << p.x << "," << p.y;
    EXPECT_EQ(h["confidence"], p.live["confidence"]) << p.x << "," << p.y;
    EXPECT_EQ(h["known"], p.live["known"]) << p.x << "," << p.y;
  }
  // The same after a restart (the answers come from the SQLite file alone).
  EXPECT_EQ(s.process().stop(), 0);
  StoreServer again(storeArgs(dir.path(), 0.3));
  ASSERT_TRUE(again.ready());
  for (const Point& p : points) {
    const json h = json::parse(
        again.get("/api/v1/terrain/height?x=" + std::to_string(p.x) + "&y=" + std::to_string(p.y)));
    EXPECT_EQ(h["height"], p.live["height"]) << p.x << "," << p.y;
    EXPECT_EQ(h["confidence"], p.live["confidence"]) << p.x << "," << p.y;
  }
  {  // A far height's Server-Timing: the handler's CPU, wall and wait split, no tile stages.
    const Point& p = points.front();
    auto r = again.http().Get(
        ("/api/v1/terrain/height?x=" + std::to_string(p.x) + "&y=" + std::to_string(p.y)).c_str());
    ASSERT_TRUE(r && r->status == 200);
    const std::string t = r->get_header_value("Server-Timing");
    for (const char* field : {"cpu;dur=", "total;dur=", "faults;desc=", "runq;dur=", "sleep;dur="})
      EXPECT_NE(t.find(field), std::string::npos) << field << " in " << t;
    EXPECT_EQ(t.rfind("cpu;dur=", 0), 0u) << t;  // not "read;…, fill;…, encode;…" first
  }
  // The tile from the SQLite file, then again (the second answer is the kept one: the store
  // alone answers it, nothing was written in between): both what the live grid held.
  // A kept far tile (the store alone answers it) holds only until the store changes there: the
  // vehicle comes back over the tile for one scan (one more observation: other confidences),
  // jumps away and the checkpoint commits the place; the tile is then what the live grid held.
  const std::string confidence =
      "/api/v1/terrain/tiles/21/0/0.png?layer=confidence&encoding=gray16";
  std::string timing;  // the last answer's Server-Timing
  auto fetchAt = [&](std::uint64_t scans) {
    for (int attempt = 0; attempt < 200; ++attempt) {  // until the view has scan `scans`
      auto r = again.http().Get(confidence.c_str());
      if (!r || r->status != 200) break;
      timing = r->get_header_value("Server-Timing");
      if (r->get_header_value("X-Terrain-Scans") == std::to_string(scans))
        return cv::imdecode(std::vector<std::uint8_t>(r->body.begin(), r->body.end()),
                            cv::IMREAD_UNCHANGED);
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    return cv::Mat();
  };
  auto differing = [](const cv::Mat& a, const cv::Mat& b) {
    if (a.empty() || b.empty() || a.size() != b.size() || a.type() != b.type()) return -1;
    return cv::countNonZero(a != b);
  };
  // Server-Timing (ms): the first ask read the store and encoded; the second is the kept tile.
  auto stage = [&](const std::string& name) {
    const std::size_t at = timing.find(name + ";dur=");
    return at == std::string::npos ? -1.0 : std::stod(timing.substr(at + name.size() + 5));
  };
  const cv::Mat kept = fetchAt(0);
  EXPECT_GT(stage("read"), 0.0) << timing;
  EXPECT_GE(stage("fill"), 0.0) << timing;
  EXPECT_GT(stage("encode"), 0.0) << timing;
  EXPECT_LT(stage("kept"), 0.0) << timing;
  EXPECT_GT(stage("cpu"), 0.0) << timing;
  EXPECT_GE(stage("total"), stage("read") + stage("encode")) << timing;
  EXPECT_NE(timing.find("faults;desc="), std::string::npos) << timing;  // a count of page faults
  // The handler's wait split into a core (runq) and the rest (sleep: a lock, I/O).
  EXPECT_GE(stage("runq"), 0.0) << timing;
  EXPECT_GE(stage("sleep"), 0.0) << timing;
  EXPECT_LE(stage("cpu") + stage("runq"), stage("total") + 0.01) << timing;
  const cv::Mat kept_again = fetchAt(0);
  EXPECT_GE(stage("kept"), 0.0) << timing;
  EXPECT_LT(stage("read"), 0.0) << timing;
  ASSERT_EQ(kept.type(), CV_16UC1);
  EXPECT_EQ(differing(kept, kept_again), 0);
  // A checkpoint that writes no chunk (nothing driven since the restart) keeps the kept tile: the
  // timed ones of this server (every 0.3 s) came between the two asks above under load and the
  // second ask read the store again.
  ASSERT_EQ(again.http().Post("/api/v1/map/checkpoint", "", "application/json")->status, 200);
  const cv::Mat kept_after_checkpoint = fetchAt(0);
  EXPECT_GE(stage("kept"), 0.0) << "after a checkpoint of nothing: " << timing;
  EXPECT_EQ(differing(kept, kept_after_checkpoint), 0);
  // Nor does a checkpoint of chunks elsewhere: the vehicle maps x in [240, 360] and the store
  // commits it (every checkpoint that wrote a chunk anywhere made every kept tile anew).
  const long written_before = again.status()["store"]["chunks_written"].get<long>();
  ASSERT_FALSE(again.drive(scene, 300.f, 0.f).empty());
  long written = written_before;
  for (int attempt = 0; attempt < 100 && written == written_before; ++attempt) {
    // The scan is answered before the keeper has its rows: checkpoint until it wrote them.
    ASSERT_EQ(again.http().Post("/api/v1/map/checkpoint", "", "application/json")->status, 200);
    written = again.status()["store"]["chunks_written"].get<long>();
    if (written == written_before) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ASSERT_GT(written, written_before);
  const cv::Mat kept_after_elsewhere = fetchAt(1);
  EXPECT_GE(stage("kept"), 0.0) << "after a checkpoint of chunks elsewhere: " << timing;
  EXPECT_EQ(differing(kept, kept_after_elsewhere), 0);
  // Back over the tile by a teleport from x = 300: the new window starts from the store's cells
  // there (MapLink::windowPlaced; before the seventeenth session only a first window did, and a
  // teleport's window started cold: the tile lost 44 384 of its known pixels until it left).
  ASSERT_FALSE(again.drive(scene, 21.f, 0.f).empty());
  const cv::Mat live = fetchAt(2);  // the tile lies wholly in the window around x = 21
  ASSERT_GT(differing(kept, live), 0) << "the scan changed nothing in the tile: no test";
  EXPECT_GE(cv::countNonZero(live), cv::countNonZero(kept)) << "a pixel the store knew is unknown";
  ASSERT_FALSE(again.drive(scene, 160.f, 0.f).empty());
  ASSERT_EQ(again.http().Post("/api/v1/map/checkpoint", "", "application/json")->status, 200);
  const cv::Mat stored_again = fetchAt(3), and_again = fetchAt(3);
  EXPECT_EQ(differing(stored_again, live), 0) << "the far tile after the revisit";
  EXPECT_EQ(differing(and_again, live), 0) << "the far tile asked again";
}

// ---- kill -9: the map of the last checkpoint survives ------------------------------------------

TEST(StoreServer, AfterSigkillTheRestartedServerServesTheLastCheckpoint) {
  TempDir dir;
  const auto scene = roadScene();
  // No timed checkpoints: only the one asked for below, so the test knows what was committed.
  const auto args = storeArgs(dir.path(), 3600.0);
  std::map<std::string, std::string> tiles;
  std::string bt, height_json, tilejson;
  {
    StoreServer s(args);
    ASSERT_TRUE(s.ready());
    auto checkpoint = [&] {
      auto r = s.http().Post("/api/v1/map/checkpoint", "", "application/json");
      ASSERT_TRUE(r);
      ASSERT_EQ(r->status, 200) << r->body;
    };
    // Two checkpoints with scans between: the second writes only the obstacle regions changed
    // since the first (the regions the first scans alone reached keep their first copy), and
    // the restart must still serve the whole octree.
    for (int i = 0; i < 40; ++i) ASSERT_FALSE(s.drive(scene, 1.5f * i, 0.f).empty());
    s.waitOctree();
    checkpoint();
    const auto first = s.status()["store"]["regions_written"].get<std::uint64_t>();
    for (int i = 40; i < 80; ++i) ASSERT_FALSE(s.drive(scene, 1.5f * i, 0.f).empty());
    s.waitOctree();
    checkpoint();
    const auto second = s.status()["store"]["regions_written"].get<std::uint64_t>();
    EXPECT_GT(second, first);
    // Nothing changed since: no region is written again (every live one was, every 5 s).
    checkpoint();
    EXPECT_EQ(s.status()["store"]["regions_written"].get<std::uint64_t>(), second);
    std::printf(
        "regions written: %llu at the first checkpoint, %llu at the second, 0 at the third\n",
        static_cast<unsigned long long>(first), static_cast<unsigned long long>(second - first));
    for (const std::string& p : tilePaths()) tiles[p] = s.get(p);
    bt = s.get("/api/v1/octree.bt");
    height_json = s.get("/api/v1/terrain/height?x=5.2&y=-1.1");  // left the window long ago
    // Later scans, never committed: lost by the kill (at most one checkpoint interval).
    for (int i = 80; i < 95; ++i) ASSERT_FALSE(s.drive(scene, 1.5f * i, 0.f).empty());
    kill(s.process().pid(), SIGKILL);
  }
  const auto start = Clock::now();
  StoreServer s(args);
  ASSERT_TRUE(s.ready());
  const std::string first = s.get(tilePaths()[0]);
  const double first_tile_s = std::chrono::duration<double>(Clock::now() - start).count();
  // A figure, not a timed assertion (docs/benchmarks.md has the measurement).
  std::printf("first tile %.3f s after the restart began\n", first_tile_s);
  for (const std::string& p : tilePaths()) EXPECT_EQ(s.get(p), tiles[p]) << p;
  const json h0 = json::parse(height_json),
             h1 = json::parse(s.get("/api/v1/terrain/height?x=5.2&y=-1.1"));
  EXPECT_EQ(h1["height"], h0["height"]);
  EXPECT_EQ(h1["confidence"], h0["confidence"]);
  EXPECT_EQ(h1["source"], "store");
  const auto before = voxels(bt), after = voxels(s.get("/api/v1/octree.bt"));
  EXPECT_GT(before.size(), 1000u);
  EXPECT_EQ(after.size(), before.size());
  std::size_t same = 0;
  for (const auto& [k, occupied] : before) {
    const auto it = after.find(k);
    same += it != after.end() && it->second == occupied;
  }
  EXPECT_EQ(same, before.size());
  // tiles.json covers the whole map, from the store.
  const json tj = json::parse(s.get("/api/v1/terrain/tiles.json"));
  ASSERT_TRUE(tj["extent_m"].is_array()) << tj.dump();
  EXPECT_LT(tj["extent_m"][0].get<double>(), -50.0);
  EXPECT_GT(tj["extent_m"][2].get<double>(), 170.0);
  // The DEM of a place that only the store holds now.
  const std::string tif = s.get("/api/v1/terrain/dem.tif?min=0,-20&max=40,20");
  ASSERT_GT(tif.size(), 1000u);
  EXPECT_TRUE(tif.rfind("II*", 0) == 0 || tif.rfind("MM", 0) == 0) << "not a TIFF";
  // A box of the octree.
  const auto box = voxels(s.get("/api/v1/octree.bt?min=0,0,-5&max=30,20,5"));
  EXPECT_GT(box.size(), 0u);
  EXPECT_LT(box.size(), before.size());
}

// ---- a bad store stops the start, and is left alone
// ----------------------------------------------

TEST(StoreServer, ACorruptStoreStopsTheStartNamingTheFile) {
  TempDir dir;
  const std::string path = dir.path() + "/map.sqlite";
  {
    std::ofstream f(path, std::ios::binary);
    for (int i = 0; i < 8192; ++i) f.put(static_cast<char>((i * 131) ^ 0x5a));
  }
  const auto size = fs::file_size(path);
  const auto [status, output] = test::ServerProcess::runToExit(storeArgs(dir.path(), 5.0));
  EXPECT_EQ(status, 2) << output;
  EXPECT_NE(output.find(path), std::string::npos) << output;
  EXPECT_NE(output.find("not an SQLite database"), std::string::npos) << output;
  EXPECT_EQ(fs::file_size(path), size);
}

TEST(StoreServer, AStoreOfAnotherLayoutStopsTheStart) {
  TempDir dir;
  const auto scene = roadScene();
  {
    StoreServer s(storeArgs(dir.path(), 0.2));
    ASSERT_TRUE(s.ready());
    ASSERT_FALSE(s.drive(scene, 0.f, 0.f).empty());
    EXPECT_EQ(s.process().stop(), 0);
  }
  auto args = storeArgs(dir.path(), 5.0);
  args.insert(args.end(), {"--set", "store.chunk_cells=16"});
  const auto [status, output] = test::ServerProcess::runToExit(args);
  EXPECT_EQ(status, 2) << output;
  EXPECT_NE(output.find("chunk 32 cells"), std::string::npos) << output;
}

// ---- a full disk: labelling goes on, the errors show, the backlog is written later --------------

TEST(StoreServer, AFullDiskKeepsLabellingAndIsRetried) {
  TempDir dir;
  const auto scene = roadScene();
  struct rlimit old {};
  ASSERT_EQ(getrlimit(RLIMIT_FSIZE, &old), 0);
  struct rlimit small = old;
  small.rlim_cur = 256 * 1024;  // the server may not grow any file past 256 KiB
  auto old_handler = signal(SIGXFSZ, SIG_IGN);
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &small), 0);
  StoreServer s(storeArgs(dir.path(), 0.2));
  setrlimit(RLIMIT_FSIZE, &old);  // only the server keeps the limit
  signal(SIGXFSZ, old_handler);
  ASSERT_TRUE(s.ready());
  for (int i = 0; i < 40; ++i) ASSERT_FALSE(s.drive(scene, 2.f * i, 0.f).empty()) << "scan " << i;
  json st;
  for (int i = 0; i < 200; ++i) {
    st = s.status()["store"];
    if (st["write_errors"].get<std::uint64_t>() > 0) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_GT(st["write_errors"].get<std::uint64_t>(), 0u) << st.dump();
  EXPECT_FALSE(st["ok"].get<bool>()) << st.dump();
  EXPECT_GT(st["backlog_chunks"].get<std::uint64_t>(), 0u) << st.dump();
  EXPECT_NE(s.get("/api/v1/metrics").find("terragrid_store_errors_total"), std::string::npos);
  std::uint64_t processed = 0;
  for (int i = 0; i < 250 && processed < 40; ++i) {
    processed = s.status()["scans_processed"].get<std::uint64_t>();
    if (processed < 40) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_EQ(processed, 40u);
  // Room again: the next attempts write the backlog.
  ASSERT_EQ(prlimit(s.process().pid(), RLIMIT_FSIZE, &old, nullptr), 0);
  for (int i = 0; i < 500; ++i) {
    st = s.status()["store"];
    if (st["ok"].get<bool>() && st["backlog_chunks"].get<std::uint64_t>() == 0) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_TRUE(st["ok"].get<bool>()) << st.dump();
  EXPECT_EQ(st["backlog_chunks"].get<std::uint64_t>(), 0u) << st.dump();
  EXPECT_GT(st["chunks"].get<std::uint64_t>(), 100u) << st.dump();
  EXPECT_EQ(s.process().stop(), 0);
}

// A whole-map download is written into a temporary file before it is sent (SpooledBody): with
// no room for it the answer is a 500 naming the file, the server goes on labelling, and with room
// again the same download answers the map.
TEST(StoreServer, ADownloadWithoutRoomForItsTemporaryFileAnswers500AndTheServerGoesOn) {
  TempDir dir;
  const auto scene = roadScene();
  StoreServer s(storeArgs(dir.path(), 3600.0));
  ASSERT_TRUE(s.ready());
  for (int i = 0; i < 20; ++i) ASSERT_FALSE(s.drive(scene, 2.f * i, 0.f).empty()) << "scan " << i;
  s.waitOctree();
  const std::string whole = s.get("/api/v1/octree.ot");
  ASSERT_GT(whole.size(), 16u * 1024u);
  struct rlimit old {};
  ASSERT_EQ(prlimit(s.process().pid(), RLIMIT_FSIZE, nullptr, &old), 0);
  struct rlimit small = old;
  small.rlim_cur = 8 * 1024;  // no file of the server may grow past 8 KiB (SIGXFSZ is ignored)
  ASSERT_EQ(prlimit(s.process().pid(), RLIMIT_FSIZE, &small, nullptr), 0);
  for (const char* path : {"/api/v1/octree.ot", "/api/v1/octree.bt?min=-50,-50,-10&max=90,50,10"}) {
    auto r = s.http().Get(path);
    ASSERT_TRUE(r) << path;
    EXPECT_EQ(r->status, 500) << path;
    EXPECT_NE(r->body.find("temporary file"), std::string::npos) << path << ": " << r->body;
  }
  EXPECT_FALSE(s.drive(scene, 40.f, 0.f).empty()) << "labelling stopped";
  ASSERT_EQ(prlimit(s.process().pid(), RLIMIT_FSIZE, &old, nullptr), 0);
  s.waitOctree();
  const std::string again = s.get("/api/v1/octree.ot");
  EXPECT_GT(again.size(), 16u * 1024u);
  EXPECT_EQ(again.compare(0, 21, whole, 0, 21), 0) << "not an .ot";
  EXPECT_EQ(s.process().stop(), 0);
}

// ---- reset scopes
// --------------------------------------------------------------------------------

TEST(StoreServer, ResetLiveKeepsTheStoreAndResetAllWipesIt) {
  TempDir dir;
  const auto scene = roadScene();
  StoreServer s(storeArgs(dir.path(), 3600.0));
  ASSERT_TRUE(s.ready());
  for (int i = 0; i < 40; ++i) ASSERT_FALSE(s.drive(scene, 2.f * i, 0.f).empty());
  ASSERT_EQ(s.http().Post("/api/v1/map/checkpoint", "", "application/json")->status, 200);
  auto r = s.http().Post("/api/v1/map/reset?scope=live", "", "application/json");
  ASSERT_EQ(r->status, 200);
  EXPECT_TRUE(json::parse(r->body)["store_kept"].get<bool>());
  EXPECT_EQ(json::parse(s.get("/api/v1/terrain/height?x=5&y=0"))["source"], "store");
  EXPECT_EQ(s.http().Post("/api/v1/map/reset?scope=bogus", "", "application/json")->status, 400);
  r = s.http().Post("/api/v1/map/reset?scope=all", "", "application/json");
  ASSERT_EQ(r->status, 200);
  EXPECT_EQ(s.status()["store"]["chunks"].get<std::uint64_t>(), 0u);
  s.get("/api/v1/terrain/height?x=5&y=0", 404);
  EXPECT_EQ(s.process().stop(), 0);
}

// POST /octree/clear with a store: the cleared obstacle regions are deleted from the store (not
// skipped as empty), so they stay cleared after a restart; the rest of the map is untouched.
TEST(StoreServer, AnObstacleClearStaysClearedAfterARestart) {
  TempDir dir;
  const auto scene = roadScene();
  const auto args = storeArgs(dir.path(), 3600.0);
  // Leaf centres (map metres) with x in [x0, x1).
  auto countIn = [](const std::map<std::tuple<long, long, long>, bool>& l, double x0, double x1) {
    std::size_t n = 0;
    for (const auto& [k, occupied] : l) {
      const double x = static_cast<double>(std::get<0>(k)) * 0.1;  // keys are 2·x / 0.2 m
      n += x >= x0 && x < x1;
    }
    return n;
  };
  std::map<std::tuple<long, long, long>, bool> before;
  {
    StoreServer s(args);
    ASSERT_TRUE(s.ready());
    for (int i = 0; i < 40; ++i) ASSERT_FALSE(s.drive(scene, 2.f * i, 0.f).empty());
    s.waitOctree();
    ASSERT_EQ(s.http().Post("/api/v1/map/checkpoint", "", "application/json")->status, 200);
    before = voxels(s.get("/api/v1/octree.bt"));
    ASSERT_GT(countIn(before, -51.2, 0.0), 100u) << "the drive saw nothing behind its start";
    ASSERT_GT(countIn(before, 0.0, 1e9), 100u);
    // Regions (-1, ry) (x in [-51.2, 0)) wholly, at every height.
    auto r = s.http().Post("/api/v1/octree/clear?min=-51.3,-200,-1000&max=-0.05,200,1000", "",
                           "application/json");
    ASSERT_TRUE(r);
    ASSERT_EQ(r->status, 200) << r->body;
    EXPECT_GT(json::parse(r->body)["deleted_leaves"].get<std::size_t>(), 0u);
    EXPECT_EQ(countIn(voxels(s.get("/api/v1/octree.bt")), -51.2, 0.0), 0u);
    EXPECT_EQ(s.process().stop(), 0);  // SIGTERM: the last checkpoint writes the clear
  }
  StoreServer s(args);
  ASSERT_TRUE(s.ready());
  const auto after = voxels(s.get("/api/v1/octree.bt"));
  EXPECT_EQ(countIn(after, -51.2, 0.0), 0u) << "cleared obstacles came back from the store";
  EXPECT_EQ(countIn(after, 0.0, 1e9), countIn(before, 0.0, 1e9));
  EXPECT_EQ(s.process().stop(), 0);
}

// Issue 12, memory on a revisit: stored obstacle regions come back part by part, only the parts
// the rays reach (the worker's reach handler before each update, MapKeeper::reachSquares).
// Out along the road past where the first regions leave the live tree and back. The
// served obstacle map (the whole .ot, a box's .bt) is the one of a store-on server whose live
// tree never lets a region go (keep_radius_m 0) fed the same scans, on the way back (regions
// partly back) and at the end, voxel for voxel with its log-odds (test::canonicalOt: a region
// loaded back has its free space at the clamping minimum merged into wider leaves); a checkpoint
// writing partly-back regions changes nothing served, and a restart serves it all from the store.
TEST(StoreServer, ARevisitedRegionComesBackPartByPartAndIsServedWhole) {
  TempDir dir, dir_all;
  const auto scene = roadScene();
  // Rays of 40 m (regions leave at 52.8 m, parts come back as rays reach them): a shorter drive.
  auto args = storeArgs(dir.path(), 0.5), args_all = storeArgs(dir_all.path(), 0.5);
  args.insert(args.end(), {"--set", "octree.max_range_m=40"});
  args_all.insert(args_all.end(),
                  {"--set", "octree.max_range_m=40", "--set", "octree.keep_radius_m=0"});
  const std::string box = "/api/v1/octree.bt?min=-10,-30,-5&max=90,30,5";
  std::string whole, boxed;
  {
    StoreServer s(args), all(args_all);
    ASSERT_TRUE(s.ready() && all.ready());
    std::size_t partly = 0;
    auto drive = [&](int i) {
      const std::string a = s.drive(scene, 8.f * i, 0.f), b = all.drive(scene, 8.f * i, 0.f);
      ASSERT_FALSE(a.empty());
      ASSERT_EQ(a, b) << "labels differ at x = " << 8 * i;
      s.waitOctree();  // one scan per update in both (merged updates depend on timing)
      all.waitOctree();
      partly = std::max(partly, s.status()["store"]["regions_partly_back"].get<std::size_t>());
    };
    for (int i = 0; i <= 26; ++i) ASSERT_NO_FATAL_FAILURE(drive(i));   // to x = 208 m
    for (int i = 25; i >= 13; --i) ASSERT_NO_FATAL_FAILURE(drive(i));  // back to x = 104 m
    EXPECT_GT(partly, 0u) << "no region came back in parts";
    EXPECT_GT(s.status()["store"]["regions_loaded"].get<std::uint64_t>(), 0u);
    whole = s.get("/api/v1/octree.ot");
    boxed = s.get(box);
    ASSERT_GT(voxels(boxed).size(), 1000u);
    EXPECT_TRUE(test::canonicalOt(all.get("/api/v1/octree.ot")) == test::canonicalOt(whole))
        << "not the tree that kept every region";
    EXPECT_EQ(voxels(all.get(box)), voxels(boxed));
    ASSERT_EQ(s.http().Post("/api/v1/map/checkpoint", "", "application/json")->status, 200);
    EXPECT_TRUE(s.get("/api/v1/octree.ot") == whole) << "a checkpoint changed the served map";
    EXPECT_TRUE(s.get(box) == boxed);
    for (int i = 12; i >= 0; --i) ASSERT_NO_FATAL_FAILURE(drive(i));
    whole = s.get("/api/v1/octree.ot");
    boxed = s.get(box);
    EXPECT_TRUE(test::canonicalOt(all.get("/api/v1/octree.ot")) == test::canonicalOt(whole))
        << "not the tree that kept every region";
    EXPECT_EQ(s.process().stop(), 0);  // SIGTERM: the last checkpoint writes everything
    EXPECT_EQ(all.process().stop(), 0);
  }
  StoreServer s(args);  // nothing live: everything from the store
  ASSERT_TRUE(s.ready());
  EXPECT_TRUE(test::canonicalOt(s.get("/api/v1/octree.ot")) == test::canonicalOt(whole))
      << "the store lost part of a region";
  EXPECT_EQ(voxels(s.get(box)), voxels(boxed));
  EXPECT_EQ(s.process().stop(), 0);
}

// /octree/voxels.bin of a box (or the whole map) and the occupied leaves of the .ot of the same
// box (its X-Map-Origin added), both decoded; X-Voxel-Count must agree with the body.
test::Leaves voxelsBin(StoreServer& s, const std::string& query) {
  auto r = s.http().Get(("/api/v1/octree/voxels.bin" + query).c_str());
  EXPECT_TRUE(r && r->status == 200) << query << ": " << (r ? r->body.substr(0, 200) : "");
  if (!r || r->status != 200) return {};
  EXPECT_EQ(r->get_header_value("X-Voxel-Count"), std::to_string(r->body.size() / 16)) << query;
  return test::leavesOfBytes(r->body);
}
test::Leaves otLeaves(StoreServer& s, const std::string& query) {
  auto r = s.http().Get(("/api/v1/octree.ot" + query).c_str());
  EXPECT_TRUE(r && r->status == 200) << query;
  if (!r || r->status != 200) return {};
  Eigen::Vector3d o = Eigen::Vector3d::Zero();
  EXPECT_EQ(std::sscanf(r->get_header_value("X-Map-Origin").c_str(), "%lf,%lf,%lf", &o.x(), &o.y(),
                        &o.z()),
            3);
  return test::occupiedLeavesOf(r->body, o);
}

// Issue 12 item 4: the viewer's voxels cover the whole map. Along the road and on, past where
// the first regions leave the live tree (rays of 40 m, keep radius 60 m): the obstacles of a
// place more than 100 m behind are in voxels.bin of a box there, leaf for leaf the occupied
// leaves of the .ot of that box, live and after a restart (everything from the store); a
// store-off server fed the same scans has none there, and around the vehicle both give the same
// leaves. Fails when voxels.bin lists the live tree only (the answer before the store was read).
TEST(StoreServer, VoxelsOfAPlaceLeftBehindAreItsStoredObstacles) {
  TempDir dir;
  const auto scene = roadScene();
  const std::vector<std::string> radii = {"--set", "octree.max_range_m=40", "--set",
                                          "octree.keep_radius_m=60"};
  auto args = storeArgs(dir.path(), 0.5);
  args.insert(args.end(), radii.begin(), radii.end());
  std::vector<std::string> off_args = {"--set", "store.enabled=false"};
  off_args.insert(off_args.end(), radii.begin(), radii.end());
  const std::string behind = "?min=-10,-30,-5&max=40,30,5", near = "?min=130,-30,-5&max=180,30,5";
  test::Leaves stored;
  {
    StoreServer s(args), off(off_args);
    ASSERT_TRUE(s.ready() && off.ready());
    for (int i = 0; i <= 20; ++i) {  // to x = 160 m
      ASSERT_EQ(s.drive(scene, 8.f * i, 0.f), off.drive(scene, 8.f * i, 0.f)) << 8 * i;
      s.waitOctree();
      off.waitOctree();
    }
    ASSERT_EQ(s.http().Post("/api/v1/map/checkpoint", "", "application/json")->status, 200);
    stored = voxelsBin(s, behind);
    EXPECT_GT(stored.size(), 200u) << "no obstacles behind";
    EXPECT_EQ(stored, otLeaves(s, behind));
    EXPECT_TRUE(voxelsBin(off, behind).empty()) << "the live tree still holds the place";
    EXPECT_TRUE(otLeaves(off, behind).empty());
    const test::Leaves around = voxelsBin(s, near);
    EXPECT_GT(around.size(), 200u);
    EXPECT_EQ(around, voxelsBin(off, near));
    EXPECT_EQ(voxelsBin(s, ""), otLeaves(s, "")) << "the whole map";
    EXPECT_GT(voxelsBin(s, "").size(), voxelsBin(off, "").size() + stored.size() / 2);
    EXPECT_EQ(s.process().stop(), 0);
    EXPECT_EQ(off.process().stop(), 0);
  }
  StoreServer s(args);  // nothing live: everything from the store
  ASSERT_TRUE(s.ready());
  EXPECT_EQ(voxelsBin(s, behind), stored);
  EXPECT_EQ(voxelsBin(s, behind), otLeaves(s, behind));
  // max_voxels thins the box's answer as it thins the live tree's.
  auto r = s.http().Get(("/api/v1/octree/voxels.bin" + behind + "&max_voxels=50").c_str());
  ASSERT_TRUE(r && r->status == 200);
  EXPECT_LE(r->body.size(), 50u * 16);
  EXPECT_GE(r->body.size(), 25u * 16);
  EXPECT_EQ(s.process().stop(), 0);
}

// Issue 12: no ±6.5 km limit. A straight track whose scans stand at 0, 7 km and 13.2 km from the
// origin (past 6.6 and 13.2 km: the live octree moves its origin twice): the scene's box beside
// the road is in the .bt box download at its map coordinates at every place, live and after a
// restart from the store, and the labels equal a store-off server's for the same scans.
TEST(StoreServer, ObstaclesFarFromTheOriginAreServedAtTheirMapCoordinates) {
  TempDir dir;
  const auto scene = roadScene();
  const auto args = storeArgs(dir.path(), 3600.0);
  const double places[] = {0.0, 7000.0, 13200.0};
  // Occupied leaves of the box download around the box at (D..D+2, 6..8, 0..1.5), counted by
  // their map centres (file centre + X-Map-Origin).
  auto boxQuery = [](double d) {
    char query[120];
    std::snprintf(query, sizeof(query), "?min=%.1f,-20,-5&max=%.1f,20,5", d - 10, d + 10);
    return std::string(query);
  };
  auto boxLeaves = [](StoreServer& s, double d) {
    char query[200];
    std::snprintf(query, sizeof(query), "/api/v1/octree.bt?min=%.1f,-20,-5&max=%.1f,20,5", d - 10,
                  d + 10);
    auto r = s.http().Get(query);
    EXPECT_TRUE(r && r->status == 200) << query;
    if (!r || r->status != 200) return std::size_t{0};
    double ox = 0, oy = 0, oz = 0;
    EXPECT_EQ(
        std::sscanf(r->get_header_value("X-Map-Origin").c_str(), "%lf,%lf,%lf", &ox, &oy, &oz), 3);
    std::istringstream in(r->body);
    octomap::OcTree tree(0.1);
    EXPECT_TRUE(tree.readBinary(in));
    std::size_t n = 0;
    for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
      if (!tree.isNodeOccupied(*it)) continue;
      const double x = it.getX() + ox, y = it.getY() + oy, z = it.getZ() + oz;
      n += x > d - 0.3 && x < d + 2.3 && y > 5.7 && y < 8.3 && z > 0.0 && z < 1.7;
    }
    return n;
  };
  std::vector<std::string> labels;
  std::map<double, std::size_t> live;
  {
    StoreServer s(args);
    ASSERT_TRUE(s.ready());
    for (const double d : places)
      for (int i = 0; i < 3; ++i) {
        labels.push_back(s.driveFar(scene, 2.f * static_cast<float>(i), d));
        ASSERT_FALSE(labels.back().empty()) << d;
      }
    s.waitOctree();
    const json o = s.status()["octree"];
    EXPECT_EQ(o["points_unstored"], 0) << o.dump();
    EXPECT_EQ(o["reanchors"], 2) << o.dump();
    for (const double d : places) {
      live[d] = boxLeaves(s, d);
      EXPECT_GT(live[d], 10u) << "no box at " << d << " m";
      EXPECT_EQ(voxelsBin(s, boxQuery(d)), otLeaves(s, boxQuery(d))) << d;
    }
    // The whole map spans more than one file holds: refused as the .ot refuses it.
    for (const char* route : {"/api/v1/octree/voxels.bin", "/api/v1/octree.ot"})
      EXPECT_EQ(json::parse(s.get(route, 400))["error"]["code"], "box_too_large") << route;
    EXPECT_EQ(s.process().stop(), 0);  // SIGTERM: the last checkpoint writes everything
  }
  {
    StoreServer s(args);  // starts with its tree at the origin: everything from the store
    ASSERT_TRUE(s.ready());
    for (const double d : places) {
      EXPECT_EQ(boxLeaves(s, d), live[d]) << d;
      const test::Leaves v = voxelsBin(s, boxQuery(d));
      EXPECT_GT(v.size(), 10u) << d;
      EXPECT_EQ(v, otLeaves(s, boxQuery(d))) << d;
    }
    EXPECT_EQ(s.process().stop(), 0);
  }
  StoreServer off({"--set", "store.enabled=false"});
  ASSERT_TRUE(off.ready());
  std::size_t k = 0;
  for (const double d : places)
    for (int i = 0; i < 3; ++i, ++k)
      EXPECT_EQ(off.driveFar(scene, 2.f * static_cast<float>(i), d), labels[k]) << d << " " << i;
  off.waitOctree();
  // Without a store the live tree moved too: the last place is there, at its map coordinates.
  EXPECT_EQ(boxLeaves(off, 13200.0), live[13200.0]);
  EXPECT_EQ(off.process().stop(), 0);
}

// Issue 12, what the process holds: /status "memory" and /metrics give the resident set the
// kernel counts, the malloc heap's parts as jemalloc counts them (the server links it) and
// SQLite's heap, read from the live process, not estimated.
std::uint64_t residentBytesOf(int pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::stoull(line.substr(6)) * 1024u;
  return 0;
}

TEST(StoreServer, StatusShowsWhatTheProcessHoldsInMemory) {
  TempDir dir;
  const auto scene = roadScene();
  StoreServer s(storeArgs(dir.path(), 3600.0));
  ASSERT_TRUE(s.ready());
  const json before = s.status()["memory"];
  ASSERT_TRUE(before.is_object());
  for (int i = 0; i < 30; ++i) ASSERT_FALSE(s.drive(scene, 2.f * i, 0.f).empty());
  s.waitOctree();
  ASSERT_EQ(s.http().Post("/api/v1/map/checkpoint", "", "application/json")->status, 200);
  const json st = s.status();
  const json& m = st["memory"];
  const std::uint64_t rss = residentBytesOf(s.process().pid());
  ASSERT_GT(rss, 0u);
  const auto resident = m["resident_bytes"].get<std::uint64_t>();
  EXPECT_GT(resident, rss * 3 / 4) << "not the kernel's resident set";
  EXPECT_LT(resident, rss * 5 / 4) << "not the kernel's resident set";
  EXPECT_GE(m["highest_resident_bytes"].get<std::uint64_t>(), resident);
  // The server's heap is jemalloc's (a build that lost the link says "system" and reads nothing).
  ASSERT_EQ(m["allocator"], "jemalloc");
  const auto in_use = m["heap_in_use_bytes"].get<std::uint64_t>();
  const auto active = m["heap_active_bytes"].get<std::uint64_t>();
  const auto heap_resident = m["heap_resident_bytes"].get<std::uint64_t>();
  const auto system = m["heap_system_bytes"].get<std::uint64_t>();
  const auto dirty = m["heap_dirty_bytes"].get<std::uint64_t>();
  // jemalloc's own order: blocks handed out lie in active pages, which are resident and mapped;
  // the dirty pages are resident beside the active ones.
  EXPECT_LE(in_use, active);
  EXPECT_LT(active, heap_resident);
  EXPECT_LE(active + dirty, heap_resident);
  EXPECT_LE(active, system);
  EXPECT_EQ(m["heap_free_bytes"].get<std::uint64_t>(), system - in_use);
  EXPECT_GT(m["heap_metadata_bytes"].get<std::uint64_t>(), 0u);
  EXPECT_GE(m["heap_arenas"].get<std::uint64_t>(), 1u);
  // The heap is the larger part of the process's resident set, and inside it (code, stacks and
  // the segmenter's own mappings are the rest).
  EXPECT_LE(heap_resident, resident);
  EXPECT_GT(heap_resident, resident / 3);
  // The live octree (30 scans of boxes) is in the heap: more in use than at the start, and more
  // than its node model.
  EXPECT_GT(in_use, before["heap_in_use_bytes"].get<std::uint64_t>());
  EXPECT_GT(in_use, st["octree"]["memory_bytes"].get<std::uint64_t>());
  // The store's SQLite file was written and read: its page caches are in SQLite's heap.
  EXPECT_GT(m["sqlite_bytes"].get<std::int64_t>(), 0);
  EXPECT_GE(m["sqlite_highest_bytes"].get<std::int64_t>(), m["sqlite_bytes"].get<std::int64_t>());
  const std::string metrics = s.get("/metrics");
  for (const char* name : {"terragrid_process_resident_bytes ", "terragrid_heap_in_use_bytes ",
                           "terragrid_heap_active_bytes ", "terragrid_heap_free_bytes ",
                           "terragrid_heap_dirty_bytes ", "terragrid_heap_resident_bytes ",
                           "terragrid_heap_arenas ", "terragrid_sqlite_memory_bytes "})
    EXPECT_NE(metrics.find(std::string("\n") + name), std::string::npos) << name;
  EXPECT_EQ(s.process().stop(), 0);
}

// jemalloc keeps freed pages for reuse until their decay time (server/main.cpp's malloc_conf;
// 1 s here through MALLOC_CONF, which overrides it), but an arena decays only when its own threads
// allocate: the map keeper runs the decay in every arena after each checkpoint, so the pages the
// ingest thread and the octree worker freed go back to the kernel while they sit idle (without
// timed checkpoints, store.checkpoint_interval_s 3600, this fails: 16 MiB dirty stay for 10 s).
TEST(StoreServer, FreedHeapGoesBackAfterItsDecayTimeWhileIdle) {
  TempDir dir;
  const auto scene = roadScene();
  ASSERT_EQ(setenv("MALLOC_CONF", "dirty_decay_ms:1000", 1), 0);
  StoreServer s(storeArgs(dir.path(), 0.5));
  unsetenv("MALLOC_CONF");
  ASSERT_TRUE(s.ready());
  for (int i = 0; i < 30; ++i) ASSERT_FALSE(s.drive(scene, 2.f * i, 0.f).empty());
  s.waitOctree();
  // The whole map's .ot (its tree and its file, freed once answered) leaves pages to decay
  // whatever the checkpoints freed last: since their chunks are encoded one at a time they free
  // less (at load the dirty pages were 0.5 MiB here once without it).
  ASSERT_FALSE(s.get("/api/v1/octree.ot").empty());
  const auto dirtyNow = [&] {
    return s.status()["memory"]["heap_dirty_bytes"].get<std::uint64_t>();
  };
  const std::uint64_t dirty = dirtyNow();
  ASSERT_GT(dirty, 1u << 20) << "nothing freed: the check below would prove nothing";
  std::uint64_t later = dirty;
  for (int i = 0; i < 40 && later > dirty / 4; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(250));
    later = dirtyNow();
  }
  EXPECT_LE(later, dirty / 4) << "dirty pages " << dirty << " -> " << later << " bytes in 10 s";
  EXPECT_EQ(s.process().stop(), 0);
}

// The nice value of each named thread of a process, and of its main thread ("" key), from
// /proc/PID/task/*/stat (field 19).
std::map<std::string, int> threadNices(pid_t pid) {
  std::map<std::string, int> out;
  for (const auto& task : fs::directory_iterator("/proc/" + std::to_string(pid) + "/task")) {
    std::ifstream in(task.path() / "stat");
    std::string stat((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    const std::size_t open = stat.find('('), close = stat.rfind(')');
    if (open == std::string::npos || close == std::string::npos) continue;
    std::istringstream fields(stat.substr(close + 2));
    std::string f;
    for (int i = 3; i <= 19 && fields >> f; ++i) {
    }
    const bool main = task.path().filename() == std::to_string(pid);
    out[main ? "" : stat.substr(open + 1, close - open - 1)] = std::stoi(f);
  }
  return out;
}

TEST(StoreServer, TheBackgroundThreadsRunTheirConfiguredNiceStepsBelowTheProcess) {
  for (const auto& [keeper, worker] : {std::pair{3, 5}, std::pair{0, 0}}) {
    TempDir dir;
    auto args = storeArgs(dir.path(), 5.0);
    for (const std::string& kv : {"store.keeper_nice=" + std::to_string(keeper),
                                  "octree.worker_nice=" + std::to_string(worker)}) {
      args.push_back("--set");
      args.push_back(kv);
    }
    StoreServer s(args);
    ASSERT_TRUE(s.ready());
    // The server answers before every background thread has run far enough to name itself and
    // take its nice step (each does both as it starts): look again for at most 5 s until they
    // have, then check; a thread that never takes its step fails below after the bound.
    const auto settled = [&](const std::map<std::string, int>& n) {
      if (!(n.count("") && n.count("map-keeper") && n.count("octree-worker") &&
            n.count("octree-apply") && n.count("ingest")))
        return false;
      const int base = n.at("");
      return n.at("map-keeper") == std::min(19, base + keeper) &&
             n.at("octree-worker") == std::min(19, base + worker);
    };
    auto nices = threadNices(s.process().pid());
    for (int i = 0; i < 100 && !settled(nices); ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
      nices = threadNices(s.process().pid());
    }
    ASSERT_TRUE(nices.count("") && nices.count("map-keeper") && nices.count("octree-worker") &&
                nices.count("octree-apply") && nices.count("ingest"));
    const int base = nices.at("");
    EXPECT_EQ(nices.at("map-keeper"), std::min(19, base + keeper));
    EXPECT_EQ(nices.at("octree-worker"), std::min(19, base + worker));
    EXPECT_EQ(nices.at("octree-apply"), base) << "the applier holds the tree's lock: not lowered";
    EXPECT_EQ(nices.at("ingest"), base);
  }
}

// The slice each named thread of a process holds (ns), and its main thread's ("" key), from
// /proc/PID/task/*/sched's se.slice (EEVDF kernels; none where the line is missing).
std::map<std::string, long long> threadSlices(pid_t pid) {
  std::map<std::string, long long> out;
  for (const auto& task : fs::directory_iterator("/proc/" + std::to_string(pid) + "/task")) {
    std::ifstream comm(task.path() / "comm"), sched(task.path() / "sched");
    std::string name, line;
    std::getline(comm, name);
    if (task.path().filename() == std::to_string(pid)) name = "";
    while (std::getline(sched, line))
      if (line.rfind("se.slice", 0) == 0) out[name] = std::stoll(line.substr(line.find(':') + 1));
  }
  return out;
}

// The octree worker and the map keeper ask for a 20 ms slice (background_thread.hpp): a thread
// woken with the default slice preempts them. The threads that answer keep the default.
TEST(StoreServer, TheBackgroundThreadsAskForALongSlice) {
  TempDir dir;
  StoreServer s(storeArgs(dir.path(), 5.0));
  ASSERT_TRUE(s.ready());
  const pid_t pid = s.process().pid();
  auto slices = threadSlices(pid);
  if (!slices.count("")) GTEST_SKIP() << "this kernel shows no se.slice (before EEVDF, 6.6)";
  const long long base = slices.at("");
  ASSERT_GT(base, 0);
  // As the nice test above: each thread names itself and asks as it starts; at most 5 s.
  const auto settled = [&](const std::map<std::string, long long>& n) {
    return n.count("map-keeper") && n.count("octree-worker") && n.count("octree-apply") &&
           n.count("ingest") && n.at("map-keeper") == 20'000'000 &&
           n.at("octree-worker") == 20'000'000;
  };
  for (int i = 0; i < 100 && !settled(slices); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    slices = threadSlices(pid);
  }
  ASSERT_TRUE(slices.count("map-keeper") && slices.count("octree-worker") &&
              slices.count("octree-apply") && slices.count("ingest"));
  // A 6.6-6.11 kernel shows se.slice but ignores the request: the threads keep the default.
  utsname u{};
  ASSERT_EQ(uname(&u), 0);
  int major = 0, minor = 0;
  ASSERT_EQ(std::sscanf(u.release, "%d.%d", &major, &minor), 2);
  const bool honoured = major > 6 || (major == 6 && minor >= 12);
  const long long asked = honoured ? 20'000'000 : base;
  EXPECT_EQ(slices.at("map-keeper"), asked);
  EXPECT_EQ(slices.at("octree-worker"), asked);
  EXPECT_EQ(slices.at("octree-apply"), base) << "the applier holds the tree's lock: not behind";
  EXPECT_EQ(slices.at("ingest"), base);
  if (slices.count("http")) {
    EXPECT_EQ(slices.at("http"), base);
  }
}

// ---- conditional GETs of the obstacle map without writing it (RememberedTags) ------------------

struct Download {
  int status = 0;
  std::string etag, origin, cache_control, disposition, body;
};

Download fetch(StoreServer& s, const std::string& path, const std::string& if_none_match = "") {
  httplib::Headers headers;
  if (!if_none_match.empty()) headers.emplace("If-None-Match", if_none_match);
  auto r = s.http().Get(path.c_str(), headers);
  if (!r) {
    ADD_FAILURE() << path << ": no answer";
    return {};
  }
  return {r->status,
          r->get_header_value("ETag"),
          r->get_header_value("X-Map-Origin"),
          r->get_header_value("Cache-Control"),
          r->get_header_value("Content-Disposition"),
          r->body};
}

// The obstacle downloads' counters of /status: written, answered 304 without writing; nothing
// when /status has none.
std::optional<std::pair<std::uint64_t, std::uint64_t>> downloadCounts(StoreServer& s) {
  const json d = s.status()["octree"]["downloads"];
  if (!d.is_object() || !d.contains("written") || !d.contains("not_modified_unwritten"))
    return std::nullopt;
  return std::pair{d["written"].get<std::uint64_t>(),
                   d["not_modified_unwritten"].get<std::uint64_t>()};
}

// GETs `path`, then again with its ETag, until the second is a 304 answered from the tag
// remembered (the file not written: the unwritten count up by one, the written one not) with the
// 200's ETag, X-Map-Origin, Cache-Control and Content-Disposition. Bounded (the map settles once
// the keeper's work after the last scan is done). The 200's tag and body; no tag when it never did.
std::pair<std::string, std::string> rememberedTag(StoreServer& s, const std::string& path) {
  for (int attempt = 0; attempt < 40; ++attempt) {
    const Download d = fetch(s, path);
    if (d.status != 200 || d.etag.empty()) {
      ADD_FAILURE() << path << ": " << d.status;
      return {};
    }
    const auto counts = downloadCounts(s);
    const Download again = fetch(s, path, d.etag);
    const auto counts_after = downloadCounts(s);
    if (!counts || !counts_after) {
      ADD_FAILURE() << "no octree.downloads counters in /status";
      return {};
    }
    const auto [written, unwritten] = *counts;
    const auto [written_after, unwritten_after] = *counts_after;
    EXPECT_EQ(again.status, 304) << path << " (the bytes are the same)";
    if (again.status == 304 && unwritten_after == unwritten + 1 && written_after == written) {
      EXPECT_EQ(again.etag, d.etag) << path;
      EXPECT_EQ(again.origin, d.origin) << path;
      EXPECT_EQ(again.cache_control, "no-cache") << path;
      EXPECT_EQ(again.disposition, d.disposition) << path;
      EXPECT_TRUE(again.body.empty()) << path;
      return {d.etag, d.body};
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ADD_FAILURE() << path << ": never answered 304 without writing the file";
  return {};
}

// With a store: a conditional GET of the whole .ot (and of a box's .bt) whose If-None-Match names
// the tag just written is answered 304 without the file written again (the counters of /status
// and /metrics); once the map changed (scans, a clear), the same If-None-Match gets 200 with
// another ETag and the new bytes. Fails on a server that writes the file for every 304 (no
// counters, or the written count up).
TEST(StoreServer, AConditionalObstacleDownloadIsAnswered304WithoutWritingUntilTheMapChanges) {
  TempDir dir;
  const auto scene = roadScene();
  StoreServer s(storeArgs(dir.path(), 3600.0));
  ASSERT_TRUE(s.ready());
  for (int i = 0; i < 10; ++i) ASSERT_FALSE(s.drive(scene, 2.f * i, 0.f).empty()) << "scan " << i;
  s.waitOctree();
  const std::vector<std::string> paths = {"/api/v1/octree.ot",
                                          "/api/v1/octree.bt?min=-50,-50,-10&max=150,50,10"};
  std::vector<std::pair<std::string, std::string>> tags;
  for (const std::string& path : paths) {
    tags.push_back(rememberedTag(s, path));
    ASSERT_FALSE(tags.back().first.empty()) << path;
  }
  const std::string metrics = s.get("/metrics");
  EXPECT_NE(metrics.find("\nterragrid_octree_downloads_not_modified_unwritten_total "),
            std::string::npos);
  EXPECT_NE(metrics.find("\nterragrid_octree_downloads_written_total "), std::string::npos);
  // New obstacles in both files.
  for (int i = 10; i < 20; ++i) ASSERT_FALSE(s.drive(scene, 2.f * i, 0.f).empty()) << "scan " << i;
  s.waitOctree();
  for (std::size_t k = 0; k < paths.size(); ++k) {
    const Download d = fetch(s, paths[k], tags[k].first);
    EXPECT_EQ(d.status, 200) << paths[k] << ": the map changed";
    EXPECT_NE(d.etag, tags[k].first) << paths[k];
    EXPECT_NE(d.body, tags[k].second) << paths[k];
    EXPECT_EQ(d.etag, fetch(s, paths[k]).etag) << paths[k];
    tags[k] = rememberedTag(s, paths[k]);
    ASSERT_FALSE(tags[k].first.empty()) << paths[k];
  }
  // A clear of the boxes beside the road, in both files.
  auto r = s.http().Post("/api/v1/octree/clear?min=-20,4,-2&max=40,10,3", "", "application/json");
  ASSERT_TRUE(r && r->status == 200);
  ASSERT_GT(json::parse(r->body)["deleted_leaves"].get<std::uint64_t>(), 0u);
  for (std::size_t k = 0; k < paths.size(); ++k) {
    const Download d = fetch(s, paths[k], tags[k].first);
    EXPECT_EQ(d.status, 200) << paths[k] << ": the map changed";
    EXPECT_NE(d.etag, tags[k].first) << paths[k];
    EXPECT_LT(d.body.size(), tags[k].second.size()) << paths[k];
  }
  EXPECT_EQ(s.process().stop(), 0);
}

// Regions leaving the live tree for the store (keep_radius_m 60 m, the vehicle 160 m on) at a
// checkpoint after the tag was remembered: the same If-None-Match is then answered 304 only with
// the bytes the tag names (the whole .ot and a box of the place left behind), or 200 with the
// bytes of now. Fails on a server that writes the file for every 304 (rememberedTag).
TEST(StoreServer, ACheckpointMovingRegionsToTheStoreGivesNoWrongNotModified) {
  TempDir dir;
  const auto scene = roadScene();
  auto args = storeArgs(dir.path(), 3600.0);
  for (const char* a : {"--set", "octree.max_range_m=40", "--set", "octree.keep_radius_m=60"})
    args.emplace_back(a);
  StoreServer s(args);
  ASSERT_TRUE(s.ready());
  for (int i = 0; i <= 20; ++i) {  // to x = 160 m
    ASSERT_FALSE(s.drive(scene, 8.f * i, 0.f).empty()) << 8 * i;
    s.waitOctree();
  }
  const std::vector<std::string> paths = {"/api/v1/octree.ot",
                                          "/api/v1/octree.ot?min=-10,-30,-5&max=40,30,5"};
  for (int round = 0; round < 2; ++round) {
    std::vector<std::pair<std::string, std::string>> tags;
    for (const std::string& path : paths) {
      tags.push_back(rememberedTag(s, path));
      ASSERT_FALSE(tags.back().first.empty()) << path;
    }
    const auto before = s.status()["store"]["regions_written"].get<std::uint64_t>();
    ASSERT_EQ(s.http().Post("/api/v1/map/checkpoint", "", "application/json")->status, 200);
    if (round == 0) {
      EXPECT_GT(s.status()["store"]["regions_written"].get<std::uint64_t>(), before)
          << "no region written";
    }
    for (std::size_t k = 0; k < paths.size(); ++k) {
      const Download d = fetch(s, paths[k], tags[k].first);
      const Download now = fetch(s, paths[k]);
      ASSERT_EQ(now.status, 200) << paths[k];
      std::printf("round %d %s: %d after the checkpoint\n", round, paths[k].c_str(), d.status);
      if (d.status == 304) {
        EXPECT_EQ(d.etag, tags[k].first) << paths[k];
        EXPECT_EQ(now.body, tags[k].second) << paths[k] << ": 304, but the bytes changed";
      } else {
        EXPECT_EQ(d.status, 200) << paths[k];
        EXPECT_EQ(d.etag, now.etag) << paths[k];
        EXPECT_EQ(d.body, now.body) << paths[k];
      }
    }
  }
  // A clear of the place left behind changes regions only the store holds (not the live tree's):
  // both files change.
  std::vector<std::pair<std::string, std::string>> tags;
  for (const std::string& path : paths) {
    tags.push_back(rememberedTag(s, path));
    ASSERT_FALSE(tags.back().first.empty()) << path;
  }
  auto r = s.http().Post("/api/v1/octree/clear?min=-10,4,-2&max=30,10,3", "", "application/json");
  ASSERT_TRUE(r && r->status == 200);
  ASSERT_GT(json::parse(r->body)["deleted_leaves"].get<std::uint64_t>(), 0u);
  for (std::size_t k = 0; k < paths.size(); ++k) {
    const Download d = fetch(s, paths[k], tags[k].first);
    EXPECT_EQ(d.status, 200) << paths[k] << ": the stored regions changed";
    EXPECT_NE(d.etag, tags[k].first) << paths[k];
  }
  EXPECT_EQ(s.process().stop(), 0);
}

// Without a store (the live tree's .bt and .ot in memory, a box's from a temporary file): 304
// without writing while nothing changed; after a scan, a clear or a reset the same If-None-Match
// gets 200 with another ETag. Fails on a server that writes the file for every 304.
TEST(StoreServer, AConditionalObstacleDownloadWithoutAStoreIsAnswered304WithoutWriting) {
  const auto scene = roadScene();
  StoreServer s({"--set", "store.enabled=false"});
  ASSERT_TRUE(s.ready());
  for (int i = 0; i < 8; ++i) ASSERT_FALSE(s.drive(scene, 2.f * i, 0.f).empty()) << "scan " << i;
  s.waitOctree();
  const std::vector<std::string> paths = {"/api/v1/octree.bt", "/api/v1/octree.ot",
                                          "/api/v1/octree.bt?min=-50,-50,-10&max=150,50,10"};
  auto tagsNow = [&] {
    std::vector<std::pair<std::string, std::string>> tags;
    for (const std::string& path : paths) {
      tags.push_back(rememberedTag(s, path));
      EXPECT_FALSE(tags.back().first.empty()) << path;
    }
    return tags;
  };
  auto changed = [&](const std::vector<std::pair<std::string, std::string>>& tags,
                     const char* what) {
    for (std::size_t k = 0; k < paths.size(); ++k) {
      const Download d = fetch(s, paths[k], tags[k].first);
      EXPECT_EQ(d.status, 200) << paths[k] << " after " << what;
      EXPECT_NE(d.etag, tags[k].first) << paths[k] << " after " << what;
      EXPECT_NE(d.body, tags[k].second) << paths[k] << " after " << what;
    }
  };
  auto tags = tagsNow();
  for (int i = 8; i < 16; ++i) ASSERT_FALSE(s.drive(scene, 2.f * i, 0.f).empty()) << "scan " << i;
  s.waitOctree();
  changed(tags, "scans");
  tags = tagsNow();
  auto r = s.http().Post("/api/v1/octree/clear?min=-20,4,-2&max=40,10,3", "", "application/json");
  ASSERT_TRUE(r && r->status == 200);
  ASSERT_GT(json::parse(r->body)["deleted_leaves"].get<std::uint64_t>(), 0u);
  changed(tags, "a clear");
  tags = tagsNow();
  ASSERT_EQ(s.http().Post("/api/v1/map/reset", "", "application/json")->status, 200);
  changed(tags, "a reset");
  EXPECT_EQ(s.process().stop(), 0);
}

}  // namespace
}  // namespace terragrid
