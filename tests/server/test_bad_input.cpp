// Every bad input of issue 11 (items 1, 2, 3, 4, 6, 7, 8) and the pose rules of issue 14 item 4,
// against a real terragrid-server on a loopback port, with synthetic scans (no KITTI data). Each
// case checks its answer (status, error code, a body that is valid UTF-8 JSON) and then that the
// process is still alive and answers the next request.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

// httplib after Eigen (its <resolv.h> defines `_res`).
#include <httplib.h>

#include "raw_http_client.hpp"
#include "server_process.hpp"

namespace terragrid {
namespace {

using nlohmann::json;

const std::string kToken = "bad-input-token";
constexpr long kBodyLimit = 4000000;

// A flat ground disc around the sensor (1.73 m below it, 4–30 m away) with a 1.5 m box at
// 10 m ahead: ground and obstacle points in any segmenter state. x y z intensity, float32.
std::string syntheticScan() {
  std::vector<float> v;
  for (double r = 4.0; r < 30.0; r += 0.4) {
    for (int a = 0; a < 360; a += 2) {
      const double t = a * M_PI / 180.0;
      v.insert(v.end(), {float(r * std::cos(t)), float(r * std::sin(t)), -1.73f, 0.5f});
    }
  }
  for (double y = -1.0; y <= 1.0; y += 0.1)
    for (double z = -1.7; z <= -0.2; z += 0.1) v.insert(v.end(), {10.f, float(y), float(z), 0.5f});
  return {reinterpret_cast<const char*>(v.data()), v.size() * sizeof(float)};
}

std::string poseAt(double x, double y = 0.0) {
  std::ostringstream s;
  s.precision(17);
  s << "1,0,0," << x << ",0,1,0," << y << ",0,0,1,1.73";
  return s.str();
}

// Valid UTF-8 (nlohmann's parser checks every string it reads).
bool isJson(const std::string& body, json& out) {
  try {
    out = json::parse(body);
    return true;
  } catch (const json::exception&) {
    return false;
  }
}

class BadInput : public ::testing::Test {
 protected:
  void start(std::vector<std::string> extra = {}) {
    std::vector<std::string> args = {"--set", "server.api_token=\"" + kToken + "\"", "--set",
                                     "server.max_body_bytes=" + std::to_string(kBodyLimit)};
    args.insert(args.end(), extra.begin(), extra.end());
    server_ = std::make_unique<test::ServerProcess>(args);
    ASSERT_TRUE(server_->ready()) << "terragrid-server did not print its URL";
    client_ = std::make_unique<httplib::Client>(server_->host(), server_->port());
    client_->set_read_timeout(60, 0);
  }
  void TearDown() override {
    client_.reset();
    if (server_) {
      EXPECT_EQ(server_->stop(), 0) << "SIGTERM must end the server with status 0";
    }
  }
  httplib::Headers auth() const { return {{"Authorization", "Bearer " + kToken}}; }

  // The process is alive and answers the next request.
  void expectAlive(const std::string& after) {
    auto r = client_->Get("/api/v1/healthz");
    ASSERT_TRUE(r) << "no answer after: " << after;
    EXPECT_EQ(r->status, 200) << "after: " << after;
  }

  // One raw request (the bytes exactly as given); the answer, checked to be a JSON error.
  bench::RawResponse raw(const std::string& request) {
    bench::RawHttpClient c(server_->host(), server_->port());
    bench::RawResponse r;
    EXPECT_TRUE(c.sendBytes(request));
    EXPECT_TRUE(c.receive(r)) << "no answer to " << request.substr(0, 80);
    return r;
  }

  // Checks status, error code and a valid UTF-8 JSON body, then that the server lives on.
  void expectError(int status, const std::string& code, int got_status, const std::string& body,
                   const std::string& what) {
    EXPECT_EQ(got_status, status) << what << ": " << body;
    json j;
    ASSERT_TRUE(isJson(body, j)) << what << ": the error body is not valid UTF-8 JSON: " << body;
    ASSERT_TRUE(j.contains("error")) << what << ": " << body;
    EXPECT_EQ(j["error"]["code"], code) << what << ": " << body;
    expectAlive(what);
  }

  httplib::Result postScan(const std::string& query, const std::string& body) {
    return client_->Post(("/api/v1/scans" + query).c_str(), auth(), body,
                         "application/octet-stream");
  }
  json postScanOk(const std::string& query, const std::string& body = syntheticScan()) {
    auto r = postScan(query, body);
    EXPECT_TRUE(r && r->status == 200) << query << ": " << (r ? r->body : "no answer");
    json j;
    if (r) {
      EXPECT_TRUE(isJson(r->body, j)) << r->body;
    }
    return j;
  }
  httplib::Result postPose(const std::string& body) {
    return client_->Post("/api/v1/poses", auth(), body, "application/json");
  }
  json status() {
    auto r = client_->Get("/api/v1/status");
    json j;
    EXPECT_TRUE(r && isJson(r->body, j));
    return j;
  }
  // Waits (bounded) until `n` scans are published (the answer comes before that).
  json waitProcessed(int n) {
    json s;
    for (int i = 0; i < 300; ++i) {
      s = status();
      if (s["scans_processed"].get<int>() >= n) return s;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    ADD_FAILURE() << "scans not processed: " << s.dump();
    return s;
  }
  // Waits (bounded) until the octree has taken `n` scans.
  json waitOctree(std::uint64_t n) {
    json s;
    for (int i = 0; i < 500; ++i) {
      s = status();
      const auto& o = s["octree"];
      if (o["scans_inserted"].get<std::uint64_t>() + o["scans_dropped"].get<std::uint64_t>() >= n)
        return s;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    ADD_FAILURE() << "octree did not catch up: " << s.dump();
    return s;
  }
  // Bytes the server has written so far (every write(2): its log on stderr included).
  long bytesWritten() const {
    std::ifstream in("/proc/" + std::to_string(server_->pid()) + "/io");
    std::string line;
    while (std::getline(in, line))
      if (line.rfind("wchar:", 0) == 0) return std::stol(line.substr(6));
    return -1;
  }
  long peakRssKb() const {
    std::ifstream in("/proc/" + std::to_string(server_->pid()) + "/status");
    std::string line;
    while (std::getline(in, line))
      if (line.rfind("VmHWM:", 0) == 0) return std::stol(line.substr(6));
    return -1;
  }

  std::unique_ptr<test::ServerProcess> server_;
  std::unique_ptr<httplib::Client> client_;
};

// ---- item 1: error bodies are valid UTF-8 whatever the input ----------------------------------

TEST_F(BadInput, InvalidUtf8InPathQueryJsonAndHostNeverKillsOrFails) {
  start();
  // The 404 of a path with an invalid byte (percent-encoded and raw) used to abort the process.
  for (const std::string& path :
       std::vector<std::string>{"/%FF", "/api/%C3%28", std::string("/\xff\xfe")}) {
    const auto r = raw("GET " + path + " HTTP/1.1\r\nHost: t\r\n\r\n");
    expectError(404, "not_found", r.status, r.body, "GET " + path);
  }
  auto q = client_->Get("/api/v1/terrain/height?x=%FF&y=1");
  ASSERT_TRUE(q);
  expectError(400, "bad_query", q->status, q->body, "query value %FF");
  auto p = postPose("{\"stamp\": 1, \"matrix\": [\"\xff\"]}");
  ASSERT_TRUE(p);
  expectError(400, "bad_json", p->status, p->body, "JSON body with 0xFF");
  // A Host header with an invalid byte ends up in the TileJSON's URL: replaced, not a 500.
  const auto t = raw("GET /api/v1/terrain/tiles.json HTTP/1.1\r\nHost: a\xff\r\n\r\n");
  EXPECT_EQ(t.status, 200) << t.body;
  json tj;
  EXPECT_TRUE(isJson(t.body, tj)) << t.body;
  expectAlive("Host header with 0xFF");
}

// ---- items 2, 3, 7: PCD bodies -------------------------------------------------------------

TEST_F(BadInput, MalformedPcdBodiesAre400sWithoutCrashOrBigAllocation) {
  start();
  const std::string head = "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\n";
  std::string compressed =
      "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 100000\nPOINTS 100000\n"
      "DATA binary_compressed\n";
  const std::uint32_t sizes[2] = {4, 1200000};
  compressed.append(reinterpret_cast<const char*>(sizes), 8);
  compressed += std::string("\x00\x01\xe0\xff", 4);
  const struct {
    const char* what;
    std::string body;
  } cases[] = {
      {"issue 11 item 2 (PCL SIGSEGV)", "# A N 7\nFIELDS T 0 0 /\nPOINTS 3\nSIZE 4 4 8072 P\n"},
      {"COUNT 1 1 1 -1",
       head + "COUNT 1 1 1 -1\nWIDTH 1\nPOINTS 1\nDATA binary\n" + std::string(16, '\0')},
      {"binary_compressed with POINTS beyond its data", compressed},
      // item 3: 78 bytes that made the server allocate 6.9 GB.
      {"POINTS 1800000000, DATA binary",
       "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1800000000\nPOINTS 1800000000\nDATA binary\n"},
      {"POINTS 1800000000, DATA ascii",
       "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1800000000\nDATA ascii\n1 2 3\n"},
      // item 7: malformed ASCII points (were accepted as points at 0, 0, 0).
      {"ASCII point with words", head + "WIDTH 2\nDATA ascii\n1 2 3 4\nfoo bar\n"},
      {"ASCII point with too few values", head + "WIDTH 2\nDATA ascii\n1 2 3 4\n5 6\n"},
      {"ASCII with fewer points than WIDTH", head + "WIDTH 3\nDATA ascii\n1 2 3 4\n"},
      // item 8: point counts −1 and ≥ 2^31.
      {"WIDTH -1", head + "WIDTH -1\nDATA binary\n"},
      {"POINTS 2147483648", head + "WIDTH 2147483648\nPOINTS 2147483648\nDATA binary\n"},
  };
  const long rss_before = peakRssKb();
  for (const auto& c : cases) {
    auto r = postScan("?format=pcd&pose=" + poseAt(0), c.body);
    ASSERT_TRUE(r) << c.what << ": no answer";
    expectError(400, "bad_body", r->status, r->body, c.what);
  }
  // No request allocated more than a small multiple of the 4 MB body limit.
  const long rss_after = peakRssKb();
  ASSERT_GT(rss_before, 0);
  EXPECT_LT(rss_after - rss_before, 16 * kBodyLimit / 1024)
      << "peak RSS grew by " << (rss_after - rss_before) << " kB";
  EXPECT_EQ(status()["scans_processed"], 0) << "a bad PCD must change nothing";
  // A PCD whose decompressed size is over the body limit is a 413, not an allocation.
  std::string big = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1000000\nDATA binary_compressed\n";
  const std::uint32_t big_sizes[2] = {200000, 12000000};
  big.append(reinterpret_cast<const char*>(big_sizes), 8);
  big += std::string(200000, '\0');
  auto r = postScan("?format=pcd&pose=" + poseAt(0), big);
  ASSERT_TRUE(r);
  expectError(413, "payload_too_large", r->status, r->body, "decompresses over the limit");
  // A good ASCII PCD after all that: every point labelled, none invented.
  std::string good = head + "WIDTH 3\nDATA ascii\n5 0 -1.73 1\n6 0 -1.73 1\n7 0 -1.73 1\n";
  const json ok = postScanOk("?format=pcd&pose=" + poseAt(0), good);
  EXPECT_EQ(ok["points"], 3);
}

// Item 7's second half: PCL logged a line per malformed ASCII point (a 400 KB body wrote 11.4 MB
// to stderr). The answer is one 400 and the log one access line.
TEST_F(BadInput, AMalformedAsciiPcdDoesNotFloodTheLog) {
  start();
  std::string body =
      "FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nWIDTH 50000\nDATA ascii\n";
  for (int i = 0; i < 50000; ++i) body += "1 b 3 4\n";  // 400 KB of points with a word in them
  const long before = bytesWritten();
  ASSERT_GE(before, 0) << "/proc/<pid>/io not readable";
  auto r = postScan("?format=pcd&pose=" + poseAt(0), body);
  ASSERT_TRUE(r);
  expectError(400, "bad_body", r->status, r->body, "400 KB of malformed ASCII points");
  const long written = bytesWritten() - before;
  EXPECT_LT(written, 16 * 1024) << "the server wrote " << written << " bytes for one bad body";
}

// ---- item 8: client mistakes are 4xx, never 500 --------------------------------------------

TEST_F(BadInput, ClientMistakesAreNever500) {
  start();
  // Multipart bodies (a scan as a form upload): 415.
  const std::string boundary = "XyZ";
  const std::string form =
      "--" + boundary +
      "\r\nContent-Disposition: form-data; name=\"scan\"; filename=\"a.bin\"\r\n"
      "Content-Type: application/octet-stream\r\n\r\n" +
      std::string(160, '\0') + "\r\n--" + boundary + "--\r\n";
  auto r = client_->Post("/api/v1/scans", auth(), form,
                         ("multipart/form-data; boundary=" + boundary).c_str());
  ASSERT_TRUE(r);
  expectError(415, "unsupported_media_type", r->status, r->body, "multipart scan");
  // The connection (kept alive) is still in step: the next scan on it is answered.
  postScanOk("?pose=" + poseAt(0));
  // JSON number out of double range, in a pose and in a clear box.
  auto p = postPose(R"({"stamp": 1e400, "matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0]})");
  ASSERT_TRUE(p);
  expectError(400, "bad_json", p->status, p->body, "stamp 1e400");
  auto c = client_->Post("/api/v1/octree/clear", auth(), R"({"min": [0,0,-1e400], "max": [1,1,1]})",
                         "application/json");
  ASSERT_TRUE(c);
  expectError(400, "bad_json", c->status, c->body, "clear box -1e400");
  // Invalid UTF-8 inside a JSON string.
  p = postPose("{\"stamp\": 1, \"matrix\": [1,0,0,0,0,1,0,0,0,0,1,0], \"\xc3\x28\": 1}");
  ASSERT_TRUE(p);
  expectError(400, "bad_json", p->status, p->body, "JSON key with invalid UTF-8");
  // Point counts −1 and 2^31 in queries; obstacle boxes of voxels.bin as the .ot refuses them
  // (one corner alone, non-finite, min > max, two values), and a count that is not a number.
  // The scan above in the octree first: it is published after its answer and inserted after
  // that (waiting for the scans published at the answer waited for none in 4 of 10 runs).
  const std::uint64_t leaves =
      waitOctree(waitProcessed(1)["scans_processed"].get<std::uint64_t>())["octree"]["leaves"]
          .get<std::uint64_t>();
  ASSERT_GT(leaves, 0u) << "the scan put nothing in the tree";
  for (const char* q :
       {"/api/v1/scans/last.bin?max_points=-1", "/api/v1/scans/last.bin?max_points=2147483648",
        "/api/v1/octree/voxels.bin?max_voxels=-1", "/api/v1/octree/voxels.bin?max_voxels=ten",
        "/api/v1/octree/voxels.bin?max_voxels=100000001", "/api/v1/octree/voxels.bin?min=0,0,0",
        "/api/v1/octree/voxels.bin?max=1,1,1&max_voxels=5",
        "/api/v1/octree/voxels.bin?min=nan,0,0&max=1,1,1",
        "/api/v1/octree/voxels.bin?min=0,0,0&max=inf,1,1",
        "/api/v1/octree/voxels.bin?min=0,0,1e400&max=1,1,1",
        "/api/v1/octree/voxels.bin?min=5,0,0&max=1,1,1",
        "/api/v1/octree/voxels.bin?min=0,0&max=1,1",
        "/api/v1/octree/voxels.bin?min=0,0,0&max=1,1,1&max_voxels=-5",
        "/api/v1/terrain/tiles/20/99999999999999999999/0.png"}) {
    auto g = client_->Get(q);
    ASSERT_TRUE(g);
    expectError(400, "bad_query", g->status, g->body, q);
  }
  EXPECT_EQ(status()["octree"]["leaves"].get<std::uint64_t>(), leaves)
      << "a refused read changed the tree";
  // A good box answers.
  auto g = client_->Get("/api/v1/octree/voxels.bin?min=-50,-50,-5&max=50,50,5&max_voxels=10");
  ASSERT_TRUE(g);
  EXPECT_EQ(g->status, 200) << g->body;
}

// ---- item 4: poses bounded -------------------------------------------------------------------

TEST_F(BadInput, FarPosesAre400sAndNeverStopMapping) {
  start();
  for (const std::string& far : {poseAt(7.2e8), poseAt(1e300), poseAt(0, -2e6)}) {
    auto r = postScan("?pose=" + far, syntheticScan());
    ASSERT_TRUE(r);
    expectError(400, "bad_pose", r->status, r->body, "pose " + far);
  }
  auto p = postPose(R"({"stamp": 1, "position": [1e7, 0, 0], "orientation": [0, 0, 0, 1]})");
  ASSERT_TRUE(p);
  expectError(400, "bad_pose", p->status, p->body, "posted pose at 1e7 m");
  // Mapping goes on: a normal scan is classified.
  const json ok = postScanOk("?pose=" + poseAt(0));
  waitProcessed(1);
  EXPECT_GT(ok["ground"].get<int>(), 1000) << ok.dump();
  EXPECT_EQ(status()["poses"], 0);
}

TEST_F(BadInput, InterpolationBetweenExtremeStampsIsFinite) {
  start({"--set", "pose.max_age_s=0"});  // no age limit: the interpolation itself is tested
  ASSERT_EQ(postPose(R"({"stamp": -1.7e308, "matrix": [1,0,0,0, 0,1,0,0, 0,0,1,1.73]})")->status,
            200);
  ASSERT_EQ(postPose(R"({"stamp": 1.7e308, "matrix": [1,0,0,10, 0,1,0,0, 0,0,1,1.73]})")->status,
            200);
  const json a = postScanOk("?stamp=1e308");
  EXPECT_EQ(a["pose"]["source"], "interpolated");
  json s = waitProcessed(1);
  ASSERT_TRUE(s["vehicle"].is_object()) << "the vehicle must not be at null: " << s.dump();
  EXPECT_TRUE(std::isfinite(s["vehicle"]["x"].get<double>()));
  const json b = postScanOk("?stamp=0");
  EXPECT_GT(b["ground"].get<int>(), 1000) << b.dump();
  EXPECT_EQ(b["unclassified"].get<int>() < b["points"].get<int>(), true);
}

TEST_F(BadInput, ATeleportReseatsTheGridWithAWarningAndIsReported) {
  start();
  postScanOk("?pose=" + poseAt(0));
  const json t = postScanOk("?pose=" + poseAt(9e5, -3e5));
  ASSERT_TRUE(t["warnings"].is_array());
  ASSERT_EQ(t["warnings"].size(), 1u) << t.dump();
  EXPECT_NE(t["warnings"][0].get<std::string>().find("teleport"), std::string::npos);
  EXPECT_GT(t["ground"].get<int>(), 1000) << "the re-seated grid classifies: " << t.dump();
  const json next = postScanOk("?pose=" + poseAt(9e5 + 1, -3e5));
  EXPECT_TRUE(next["warnings"].empty());
  EXPECT_GT(next["ground"].get<int>(), 1000) << next.dump();
  const json s = waitProcessed(3);
  EXPECT_EQ(s["teleports"]["count"], 1);
  EXPECT_NEAR(s["teleports"]["last"]["jump_m"].get<double>(), std::hypot(9e5, 3e5), 1.0);
  EXPECT_NEAR(s["grid"]["position"][0].get<double>(), 9e5 + 1, 0.33);
  auto m = client_->Get("/metrics");
  ASSERT_TRUE(m);
  EXPECT_NE(m->body.find("terragrid_teleports_total 1"), std::string::npos);
}

// ---- item 6: maps never lost without a word -------------------------------------------------

TEST_F(BadInput, OctreeCountsUnstoredPointsAndWhatTheWindowDeleted) {
  start();
  postScanOk("?pose=" + poseAt(0));
  json s = waitOctree(1);
  const auto leaves = s["octree"]["leaves"].get<std::uint64_t>();
  ASSERT_GT(leaves, 0u);
  EXPECT_EQ(s["octree"]["points_unstored"], 0);
  EXPECT_EQ(s["octree"]["window_deleted_leaves"], 0);
  // 8 km out, beyond the ±6553.6 m OctoMap's keys hold around one origin: the live tree moved
  // its origin with the vehicle and stored the scan; what it left behind (beyond
  // octree.keep_radius_m anyway) is reported, not silently gone.
  postScanOk("?pose=" + poseAt(8000));
  s = waitOctree(2);
  EXPECT_EQ(s["octree"]["points_unstored"], 0) << s["octree"].dump();
  EXPECT_EQ(s["octree"]["reanchors"], 1) << s["octree"].dump();
  EXPECT_EQ(s["octree"]["anchor"], json::array({8192.0, 0.0})) << s["octree"].dump();
  EXPECT_GT(s["octree"]["leaves"].get<std::uint64_t>(), 0u);
  EXPECT_GE(s["octree"]["window_deleted_leaves"].get<std::uint64_t>() +
                s["octree"]["reanchor_dropped_leaves"].get<std::uint64_t>(),
            leaves)
      << s["octree"].dump();
  EXPECT_EQ(s["teleports"]["count"], 1);
  // A second vehicle 20 km from the first: farther than one tree holds. The tree stays with the
  // first (default) vehicle; the other's points are counted as unstored.
  postScanOk("?vehicle=far&pose=" + poseAt(28000));
  s = waitOctree(3);
  EXPECT_GT(s["octree"]["points_unstored"].get<std::uint64_t>(), 1000u) << s["octree"].dump();
  EXPECT_EQ(s["octree"]["points_unstored"], s["octree"]["points_unstored_last"]);
  EXPECT_EQ(s["octree"]["reanchors"], 1) << s["octree"].dump();
  auto m = client_->Get("/metrics");
  ASSERT_TRUE(m);
  EXPECT_NE(m->body.find("terragrid_octree_points_unstored_total"), std::string::npos);
  EXPECT_NE(m->body.find("terragrid_octree_window_deleted_leaves_total"), std::string::npos);
  EXPECT_NE(m->body.find("terragrid_octree_reanchors_total 1\n"), std::string::npos);
  EXPECT_EQ(m->body.find("terragrid_octree_points_unstored_total 0\n"), std::string::npos);
}

// Item 9 against a real server: while the octree is filled, box-cleared and reset, `.bt` and
// /status readers on their own connection are answered every time; the longest exclusive hold
// is reported (the timing itself is a benchmark: scripts/bench_connections.sh).
TEST_F(BadInput, OctreeReadersAreAnsweredWhileItIsFilledClearedAndReset) {
  start();
  std::atomic<bool> stop{false};
  int reads = 0, bad_reads = 0;
  std::thread reader([&] {
    httplib::Client c(server_->host(), server_->port());
    c.set_read_timeout(60, 0);
    for (int k = 0; !stop && k < 5000; ++k) {
      auto r = c.Get(k % 2 ? "/api/v1/octree.bt" : "/api/v1/status", auth());
      ++reads;
      if (!r || r->status != 200) ++bad_reads;
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
  });
  for (int i = 0; i < 6; ++i) postScanOk("?pose=" + poseAt(3.0 * i));
  waitOctree(6);
  auto clear = client_->Post("/api/v1/octree/clear?min=-100,-100,-100&max=6,100,100", auth(), "",
                             "text/plain");
  ASSERT_TRUE(clear);
  EXPECT_EQ(clear->status, 200) << clear->body;
  auto reset = client_->Post("/api/v1/map/reset", auth(), "", "text/plain");
  ASSERT_TRUE(reset);
  EXPECT_EQ(reset->status, 200) << reset->body;
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  stop = true;
  reader.join();
  EXPECT_GT(reads, 4);
  EXPECT_EQ(bad_reads, 0);
  const json s = status();
  EXPECT_EQ(s["octree"]["leaves"], 0) << s["octree"].dump();
  ASSERT_TRUE(s["octree"]["lock_hold_max_ms"].is_number()) << s["octree"].dump();
  EXPECT_GT(s["octree"]["lock_hold_max_ms"].get<double>(), 0.0);
  EXPECT_TRUE(s["octree"]["lock_holds_over_50ms"].is_number_unsigned());
  auto m = client_->Get("/metrics");
  ASSERT_TRUE(m);
  EXPECT_NE(m->body.find("terragrid_octree_lock_hold_max_seconds "), std::string::npos);
  expectAlive("octree fill, clear and reset with readers");
}

// ---- issue 14 item 4: poses that cannot corrupt the map silently -----------------------------

TEST_F(BadInput, TheAnswerSaysWhichPoseWasUsedAndStalePosesAreRefused) {
  start();
  json a = postScanOk("");
  EXPECT_EQ(a["pose"]["source"], "identity");
  EXPECT_TRUE(a["pose"]["age_s"].is_null());
  a = postScanOk("?pose=" + poseAt(1));
  EXPECT_EQ(a["pose"]["source"], "query");
  EXPECT_EQ(a["pose"]["age_s"], 0.0);
  ASSERT_EQ(postPose(R"({"stamp": 10, "matrix": [1,0,0,0, 0,1,0,0, 0,0,1,1.73]})")->status, 200);
  ASSERT_EQ(postPose(R"({"stamp": 11, "position": [4,0,1.73], "orientation": [0,0,0,1]})")->status,
            200);
  a = postScanOk("?stamp=10.25");
  EXPECT_EQ(a["pose"]["source"], "interpolated");
  EXPECT_NEAR(a["pose"]["age_s"].get<double>(), 0.25, 1e-9);
  a = postScanOk("?stamp=11.5");
  EXPECT_EQ(a["pose"]["source"], "nearest");
  EXPECT_NEAR(a["pose"]["age_s"].get<double>(), 0.5, 1e-9);
  a = postScanOk("");
  EXPECT_EQ(a["pose"]["source"], "latest");
  // 3,999 s after the last pose: refused (pose.max_age_s = 1 s), nothing changes.
  const auto before = waitProcessed(5)["scans_processed"];
  auto r = postScan("?stamp=4010", syntheticScan());
  ASSERT_TRUE(r);
  expectError(400, "stale_pose", r->status, r->body, "stamp 3,999 s after the last pose");
  // Poses 10 s apart do not interpolate a scan 5 s from both.
  ASSERT_EQ(postPose(R"({"stamp": 21, "matrix": [1,0,0,8, 0,1,0,0, 0,0,1,1.73]})")->status, 200);
  r = postScan("?stamp=16", syntheticScan());
  ASSERT_TRUE(r);
  expectError(400, "stale_pose", r->status, r->body, "stamp 5 s from its poses");
  EXPECT_EQ(status()["scans_processed"], before);
  // Non-unit quaternions and unknown keys are errors.
  for (const char* bad : {R"({"stamp": 12, "position": [0,0,0], "orientation": [0,0,0,2]})",
                          R"({"stamp": 12, "position": [0,0,0], "orientation": [0.1,0,0,0.9]})",
                          R"({"stamp": 12, "matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0], "frame": "x"})",
                          R"({"stamp": 12, "matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0],
                              "position": [0,0,0], "orientation": [0,0,0,1]})"}) {
    auto p = postPose(bad);
    ASSERT_TRUE(p);
    expectError(400, "bad_pose", p->status, p->body, bad);
  }
  EXPECT_EQ(status()["poses"], 3);
  // A reset clears the posted poses: a stamped scan after it uses identity.
  ASSERT_EQ(client_->Post("/api/v1/map/reset", auth(), "", "application/json")->status, 200);
  EXPECT_EQ(status()["poses"], 0);
  a = postScanOk("?stamp=10.25");
  EXPECT_EQ(a["pose"]["source"], "identity");
  // With Accept: application/octet-stream the pose is in the headers.
  httplib::Headers h = auth();
  h.emplace("Accept", "application/octet-stream");
  auto o = client_->Post(("/api/v1/scans?pose=" + poseAt(2)).c_str(), h, syntheticScan(),
                         "application/octet-stream");
  ASSERT_TRUE(o && o->status == 200);
  EXPECT_EQ(o->get_header_value("X-Pose-Source"), "query");
}

// Issue 11 item 1 with a token configured and requests without it: still no crash.
TEST_F(BadInput, UnauthenticatedBadBytesDoNotKillEither) {
  start();
  const auto r = raw("POST /%FF HTTP/1.1\r\nHost: t\r\nContent-Length: 0\r\n\r\n");
  EXPECT_GE(r.status, 400);
  EXPECT_LT(r.status, 500);
  json j;
  EXPECT_TRUE(isJson(r.body, j)) << r.body;
  expectAlive("POST /%FF without a token");
}

}  // namespace
}  // namespace terragrid
