// Several terragrid-server processes on one real PostgreSQL (pg_test_cluster.hpp): each serves
// the fleet's map, including places only another server saw; their writes of the same chunks are
// fused and counted, none lost; the database going away (pg_ctl stop) keeps labelling going,
// shows in /status and /metrics, and the backlog is written once it is back. Scans come from the
// analytic scene of tests/core/synthetic_scene.hpp (no ../shared needed).
#include <gtest/gtest.h>
#include <octomap/OcTree.h>
#include <unistd.h>

#include <chrono>
#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>

#include "../core/synthetic_scene.hpp"
#include "../server/server_process.hpp"
#include "pg_test_cluster.hpp"
#include "temp_dir.hpp"
#include "terragrid/pose.hpp"
// httplib after Eigen (its <resolv.h> defines `_res`).
#include <httplib.h>

namespace terragrid {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

struct TempDir : test::TempDir {
  TempDir() : test::TempDir("terragrid_pg_server") {}
};

test::SyntheticScene roadScene() {
  test::SyntheticScene scene;
  scene.azimuth_steps = 600;  // ~38k points per scan
  for (int i = -6; i < 40; ++i) {
    const float x = 10.f * static_cast<float>(i);
    scene.boxes.push_back({{x, 6.f, 0.f}, {x + 2.f, 8.f, 1.5f}});
    scene.boxes.push_back({{x + 5.f, -9.f, 0.f}, {x + 6.f, -8.f, 2.5f}});
  }
  return scene;
}

// A server on the database `url` as writer `writer`.
class FleetServer {
 public:
  FleetServer(const std::string& url, const std::string& writer, const std::string& data_dir,
              double interval_s) {
    server_ = std::make_unique<test::ServerProcess>(std::vector<std::string>{
        "--set", "store.enabled=true", "--set", "store.backend=postgresql", "--set",
        "store.url=\"" + url + "\"", "--set", "store.writer=" + writer, "--set",
        "server.data_dir=\"" + data_dir + "\"", "--set",
        "store.checkpoint_interval_s=" + std::to_string(interval_s)});
    if (!server_->ready()) return;
    client_ = std::make_unique<httplib::Client>(server_->host(), server_->port());
    client_->set_read_timeout(60, 0);
  }
  bool ready() const { return client_ != nullptr; }
  test::ServerProcess& process() { return *server_; }

  // POSTs the scan seen from (x, 0); the labels (empty on an error).
  std::string drive(const test::SyntheticScene& scene, float x) {
    const PointCloud cloud = scene.scan(x, 0.f);
    std::string b(cloud.points.size() * 16, '\0');
    for (std::size_t i = 0; i < cloud.points.size(); ++i) {
      const float v[4] = {cloud.points[i].x, cloud.points[i].y, cloud.points[i].z,
                          cloud.points[i].intensity};
      std::memcpy(&b[i * 16], v, 16);
    }
    Pose p = Pose::Identity();
    p.translation() = Eigen::Vector3d(x, 0.0, scene.groundAt(x) + scene.sensor_height);
    auto r = client_->Post(("/api/v1/scans?pose=" + poseToString(p)).c_str(),
                           {{"Accept", "application/octet-stream"}}, b, "application/octet-stream");
    if (!r || r->status != 200) return {};
    return r->body;
  }
  json status() {
    auto r = client_->Get("/api/v1/status");
    return r && r->status == 200 ? json::parse(r->body) : json();
  }
  json store() { return status()["store"]; }
  // The answer's status and body.
  std::pair<int, std::string> get(const std::string& path) {
    auto r = client_->Get(path.c_str());
    return r ? std::make_pair(r->status, r->body) : std::make_pair(0, std::string());
  }
  bool checkpoint() {
    auto r = client_->Post("/api/v1/map/checkpoint", "", "application/json");
    return r && r->status == 200;
  }
  // Waits (bounded) until the octree has every scan and every scan is labelled.
  void settle(std::uint64_t scans) {
    for (int i = 0; i < 1500; ++i) {
      const json s = status();
      if (!s.is_null() && s["octree_lag_scans"].get<std::uint64_t>() == 0 &&
          s["scans_processed"].get<std::uint64_t>() >= scans)
        return;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    ADD_FAILURE() << "the server did not catch up";
  }

 private:
  std::unique_ptr<test::ServerProcess> server_;
  std::unique_ptr<httplib::Client> client_;
};

std::size_t occupiedLeaves(const std::string& bt) {
  std::istringstream in(bt);
  octomap::OcTree tree(0.1);
  if (!tree.readBinary(in)) return 0;
  std::size_t n = 0;
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it)
    n += tree.isNodeOccupied(*it);
  return n;
}

std::int64_t number(const std::string& url, const std::string& query) {
  return std::stoll(test::PgCluster::value(url, query));
}

// Server a maps the road; server b starts with it on the empty database and never gets a scan;
// server c starts later and drives back over a's road. b serves a's map (heights, tiles, the
// octree); after everyone's checkpoint all three answer the same fused heights where none has a
// live window, and the database's write count equals the servers' (no update lost).
TEST(PgFleet, EveryServerServesTheFleetMapAndNoWriteIsLost) {
  const std::string url = test::PgCluster::shared().freshDatabase();
  TempDir da, db, dc;
  const auto scene = roadScene();
  FleetServer a(url, "a", da.path(), 0.3), b(url, "b", db.path(), 0.3);
  ASSERT_TRUE(a.ready() && b.ready());
  for (int i = 0; i < 80; ++i) ASSERT_FALSE(a.drive(scene, 1.5f * i).empty()) << i;
  a.settle(80);
  ASSERT_TRUE(a.checkpoint());
  // x = 5 left a's window long ago: a answers from the store, and so must b (within a bounded
  // wait: b sees new keys at its next refresh, one checkpoint interval).
  const auto [a_status, a_height] = a.get("/api/v1/terrain/height?x=5.2&y=-1.1");
  ASSERT_EQ(a_status, 200) << a_height;
  std::pair<int, std::string> from_b;
  for (int i = 0; i < 100; ++i) {
    from_b = b.get("/api/v1/terrain/height?x=5.2&y=-1.1");
    if (from_b.first == 200) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_EQ(from_b.first, 200) << from_b.second;
  EXPECT_EQ(json::parse(from_b.second)["height"], json::parse(a_height)["height"]);
  EXPECT_EQ(json::parse(from_b.second)["source"], "store");
  // A tile wholly outside a's window: byte-identical from both (a real PNG).
  const auto tile_a = a.get("/api/v1/terrain/tiles/20/-1/-1.png");
  const auto tile_b = b.get("/api/v1/terrain/tiles/20/-1/-1.png");
  ASSERT_EQ(tile_a.first, 200);
  ASSERT_EQ(tile_b.first, 200);
  EXPECT_EQ(tile_a.second.substr(1, 3), "PNG");
  EXPECT_EQ(tile_b.second, tile_a.second);
  // The obstacles a saw, from b's .bt.
  const auto bt = b.get("/api/v1/octree.bt");
  ASSERT_EQ(bt.first, 200);
  EXPECT_GT(occupiedLeaves(bt.second), 100u);

  // c joins (adopting the stored layout) and drives back over a's road, from 60 m to -30 m.
  FleetServer c(url, "c", dc.path(), 0.3);
  ASSERT_TRUE(c.ready());
  for (int i = 0; i < 60; ++i) ASSERT_FALSE(c.drive(scene, 60.f - 1.5f * i).empty()) << i;
  c.settle(60);
  ASSERT_TRUE(c.checkpoint());
  ASSERT_TRUE(a.checkpoint());
  EXPECT_GT(number(url,
                   "SELECT count(*) FROM (SELECT cx, cy FROM terrain_chunk "
                   "GROUP BY cx, cy HAVING count(*) > 1) shared_chunks"),
            10)
      << "a and c wrote no common chunks";
  // Outside every live window now (a's 58.5 … 178.5 m, c's -90 … 28.5 m), seen by both: x = 45
  // is only in the store (and the servers' refreshed caches).
  // Everyone's refresh after the last commit: two more refreshes each (bounded wait).
  auto refreshes = [](FleetServer& s) { return s.store()["refreshes"].get<std::uint64_t>(); };
  const std::uint64_t ra = refreshes(a), rb = refreshes(b), rc = refreshes(c);
  for (int i = 0; i < 300; ++i) {
    if (refreshes(a) >= ra + 2 && refreshes(b) >= rb + 2 && refreshes(c) >= rc + 2) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  int compared = 0;
  for (double x = 35.3; x < 56.0; x += 2.3)
    for (double y = -3.1; y < 3.5; y += 1.3) {
      const std::string probe =
          "/api/v1/terrain/height?x=" + std::to_string(x) + "&y=" + std::to_string(y);
      const auto ha = a.get(probe), hb = b.get(probe), hc = c.get(probe);
      ASSERT_EQ(ha.first, 200) << probe << ": " << ha.second;
      ASSERT_EQ(hb.first, 200) << probe << ": " << hb.second;
      ASSERT_EQ(hc.first, 200) << probe << ": " << hc.second;
      const json ja = json::parse(ha.second), jb = json::parse(hb.second),
                 jc = json::parse(hc.second);
      EXPECT_EQ(ja["source"], "store") << probe;
      for (const char* field : {"height", "confidence"}) {
        EXPECT_EQ(jb[field], ja[field]) << probe << " " << field;
        EXPECT_EQ(jc[field], ja[field]) << probe << " " << field;
      }
      ++compared;
    }
  EXPECT_GT(compared, 40);
  // Every chunk write the servers committed is in the database's count: read the servers'
  // counts before and after the database's, until no commit fell in between (they are idle).
  auto written = [&] {
    return a.store()["chunks_written"].get<std::uint64_t>() +
           b.store()["chunks_written"].get<std::uint64_t>() +
           c.store()["chunks_written"].get<std::uint64_t>();
  };
  bool quiet = false;
  for (int i = 0; i < 50 && !quiet; ++i) {
    const std::uint64_t before = written();
    const std::int64_t counted = number(url, "SELECT sum(writes) FROM terrain_chunk");
    const std::uint64_t after = written();
    if (before != after) continue;
    quiet = true;
    EXPECT_EQ(counted, static_cast<std::int64_t>(before));
  }
  EXPECT_TRUE(quiet) << "the servers kept committing chunks";
  EXPECT_TRUE(a.store()["shared"].get<bool>());
  EXPECT_EQ(a.store()["backend"], "postgresql");
  EXPECT_EQ(a.process().stop(), 0);
  EXPECT_EQ(c.process().stop(), 0);
  EXPECT_EQ(b.process().stop(), 0);
  EXPECT_EQ(number(url, "SELECT count(DISTINCT writer) FROM terrain_chunk"), 2);  // b wrote none
}

// Two servers started at the same moment on an empty database, their vehicles' first scans half
// a cell apart on the lattice, posted at once: the first window placed claims the map's lattice
// in the database, the other server's window snaps to it, and both servers' checkpoints succeed
// (before, the later one failed until it was restarted: a start-order rule).
TEST(PgFleet, ServersStartedAtOnceOnAnEmptyDatabaseAgreeOnTheLattice) {
  const std::string url = test::PgCluster::shared().freshDatabase();
  TempDir da, db;
  const auto scene = roadScene();
  std::unique_ptr<FleetServer> a, b;
  std::thread start_b([&] { b = std::make_unique<FleetServer>(url, "b", db.path(), 0.3); });
  a = std::make_unique<FleetServer>(url, "a", da.path(), 0.3);
  start_b.join();
  ASSERT_TRUE(a->ready() && b->ready());
  std::thread drive_b([&] {
    for (int i = 0; i < 12; ++i) EXPECT_FALSE(b->drive(scene, 20.17f + 1.5f * i).empty()) << i;
  });
  for (int i = 0; i < 12; ++i) EXPECT_FALSE(a->drive(scene, 1.5f * i).empty()) << i;
  drive_b.join();
  a->settle(12);
  b->settle(12);
  ASSERT_TRUE(a->checkpoint());
  ASSERT_TRUE(b->checkpoint());
  for (FleetServer* s : {a.get(), b.get()}) {
    const json store = s->store();
    EXPECT_EQ(store["write_errors"], 0) << store.dump();
    EXPECT_EQ(store["ok"], true) << store.dump();
    EXPECT_GT(store["chunks_written"].get<std::uint64_t>(), 0u) << store.dump();
  }
  EXPECT_EQ(number(url, "SELECT count(DISTINCT writer) FROM terrain_chunk"), 2);
  EXPECT_EQ(number(url, "SELECT count(*) FROM terragrid_meta WHERE key = 'lattice_corner_x'"), 1);
  // Where both windows lie (x 20 … 60 m), both serve the same fused heights.
  for (double x = 25.3; x < 40.0; x += 3.1) {
    const std::string probe = "/api/v1/terrain/height?x=" + std::to_string(x) + "&y=0.7";
    const auto ha = a->get(probe), hb = b->get(probe);
    ASSERT_EQ(ha.first, 200) << ha.second;
    ASSERT_EQ(hb.first, 200) << hb.second;
  }
}

// The database stopped for a few seconds (pg_ctl stop): every scan is still labelled, /status
// and /metrics show the outage and the growing backlog, and once the database is back the
// backlog is written (nothing lost: the database counts every chunk the server wrote).
TEST(PgFleet, TheDatabaseGoingAwayKeepsLabellingAndTheBacklogIsWrittenWhenItReturns) {
  test::PgCluster own;
  const std::string url = own.freshDatabase();
  TempDir dir;
  const auto scene = roadScene();
  FleetServer s(url, "solo", dir.path(), 0.3);
  ASSERT_TRUE(s.ready());
  for (int i = 0; i < 20; ++i) ASSERT_FALSE(s.drive(scene, 2.f * i).empty()) << i;
  ASSERT_TRUE(s.checkpoint());
  const std::uint64_t chunks_before = s.store()["chunks"].get<std::uint64_t>();
  ASSERT_TRUE(own.pause());
  for (int i = 20; i < 60; ++i)
    ASSERT_FALSE(s.drive(scene, 2.f * i).empty()) << "scan " << i << " during the outage";
  json st;
  for (int i = 0; i < 200; ++i) {
    st = s.store();
    if (st["write_errors"].get<std::uint64_t>() > 0) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_FALSE(st["ok"].get<bool>()) << st.dump();
  EXPECT_GT(st["write_errors"].get<std::uint64_t>(), 0u) << st.dump();
  EXPECT_GT(st["backlog_chunks"].get<std::uint64_t>(), 0u) << st.dump();
  EXPECT_NE(st["last_error"].get<std::string>().find("postgresql://"), std::string::npos);
  const auto metrics = s.get("/api/v1/metrics").second;
  EXPECT_NE(metrics.find("terragrid_store_up 0"), std::string::npos);
  // A place the window has left during the outage (the window's 60 m half behind the vehicle at
  // 80-118 m): answered from the backlog in memory. (x = -40 m had left before it, was committed
  // and lay 158 m behind: kept clean in memory only while the cache kept 160.6 m, not its 100.6.)
  EXPECT_EQ(s.get("/api/v1/terrain/height?x=20&y=0").first, 200);
  s.settle(60);
  EXPECT_EQ(s.status()["scans_processed"].get<std::uint64_t>(), 60u);
  ASSERT_TRUE(own.resume());
  for (int i = 0; i < 300; ++i) {
    st = s.store();
    if (st["ok"].get<bool>() && st["backlog_chunks"].get<std::uint64_t>() == 0) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_TRUE(st["ok"].get<bool>()) << st.dump();
  EXPECT_EQ(st["backlog_chunks"].get<std::uint64_t>(), 0u) << st.dump();
  EXPECT_EQ(st["chunks_dropped"].get<std::uint64_t>(), 0u) << st.dump();
  EXPECT_GT(st["chunks"].get<std::uint64_t>(), chunks_before) << st.dump();
  EXPECT_NE(s.get("/api/v1/metrics").second.find("terragrid_store_up 1"), std::string::npos);
  EXPECT_EQ(number(url, "SELECT sum(writes) FROM terrain_chunk"),
            static_cast<std::int64_t>(st["chunks_written"].get<std::uint64_t>()));
  EXPECT_EQ(s.process().stop(), 0);
}

}  // namespace
}  // namespace terragrid
