// bench_connections: the figures of issue 11 for a running terragrid-server (started by
// scripts/bench_connections.sh), on 127.0.0.1 only.
//
// --mode slow: a vehicle posts scans at 10 Hz over one kept-alive connection; --phases phases of
//   --seconds alternate without and with a crowd of --slow connections (half dripping a request
//   head a byte every 0.5 s, half idle kept-alive connections, each reopened when the server
//   closes it). Prints POST→labels p50/p99 unloaded vs loaded (interleaved: the machine's noise
//   hits both), /healthz latency on fresh connections under the crowd, and then, with the crowd
//   still open, sends SIGTERM to --pid and prints how long the process took to exit.
// --mode readers: 3 posters at 10 Hz each (one drive, 30 scans/s together), a tile reader, an
//   octree .bt reader and a /healthz reader (the floor): posting --seconds, paused --seconds/2,
//   twice. Prints POST p50/p99/max, tile, .bt and /healthz latencies with the posters on and
//   paused (interleaved: what the posters cost a reader, against the machine's own noise), the
//   octree's lag, dropped scans and longest lock hold.
// --mode mixed: everything at once for --seconds (scripts/sanitize_check.sh runs it against the
//   ASan+UBSan server): 3 posters at 10 Hz, tile, .bt, /status and /metrics readers, a sender of
//   bad requests (every input of issue 11: invalid UTF-8, malformed and oversized PCDs, far
//   poses, multipart, deep JSON, header floods, foreign-Origin resets, ...), and --slow
//   slow/idle connections. Every answer is checked (posts 200 with one label per point, bad
//   requests 4xx, readers 200); exits 1 on any other answer, on no answer, or when /healthz does
//   not answer at the end.
// The scans: KITTI scans 0–9 of --sequence when present, else a synthetic scan (ground, walls).
//
//   bench_connections --url http://127.0.0.1:PORT --mode slow|readers|mixed [--pid PID]
//                     [--seconds 10] [--slow 256] [--phases 4] [--sequence DIR] [--token T]
//                     [--samples FILE]   (every latency appended as "SERIES MS", for pooling)
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "load_client.hpp"
#include "raw_http_client.hpp"
// httplib after Eigen.
#include <httplib.h>

#include "../tests/server/loopback_socket.hpp"

namespace {

using nlohmann::json;
using terragrid::bench::Clock;
using terragrid::bench::Drive;
using terragrid::bench::msSince;
using terragrid::bench::percentile;
std::string summary(const std::vector<double>& v) { return terragrid::bench::latencySummary(v); }
// --samples FILE: every latency also appended as "SERIES MS" (terragrid::bench::appendSamples).
std::string g_samples;
void keep(const std::string& series, const std::vector<double>& v) {
  terragrid::bench::appendSamples(g_samples, series, v);
}

// A vehicle: one kept-alive connection, scans paced at `rate` Hz; scan numbers from `next`.
class Poster {
 public:
  Poster(const std::string& host, int port, const Drive& drive, std::string headers,
         std::atomic<long>& next)
      : raw_(host, port), drive_(drive), headers_(std::move(headers)), next_(next) {}

  // Posts until `stop`; latencies of successful posts go to the current phase's vector.
  // While `*paused`, the poster skips its turns (the map stays as it is).
  void run(double rate, const std::atomic<bool>& stop, std::atomic<double>& vehicle_x,
           const std::atomic<bool>* paused = nullptr) {
    const auto begin = Clock::now();
    for (long n = 0; !stop; ++n) {
      std::this_thread::sleep_until(begin + std::chrono::duration_cast<Clock::duration>(
                                                std::chrono::duration<double>(n / rate)));
      if (stop) break;
      if (paused != nullptr && *paused) continue;
      const long k = next_++;
      const std::string& body = drive_.body(k);
      const std::string path = drive_.path(k, kStep);
      vehicle_x = drive_.start.x() + kStep * static_cast<double>(k);
      const auto t0 = Clock::now();
      try {
        const auto r = raw_.post(path, headers_, body, "application/octet-stream");
        const double ms = msSince(t0);
        std::lock_guard lock(mutex_);
        if (r.status == 200 && r.body.size() * 16 == body.size()) {
          (*phase_).push_back(ms);
        } else {
          ++failures_;
        }
      } catch (const std::exception&) {
        std::lock_guard lock(mutex_);
        ++failures_;
      }
    }
  }
  void phase(std::vector<double>* v) {
    std::lock_guard lock(mutex_);
    phase_ = v;
  }
  int failures() const { return failures_; }
  static constexpr double kStep = 1.0;  // m per scan: 10 m/s at 10 Hz

 private:
  terragrid::bench::RawHttpClient raw_;
  const Drive& drive_;
  std::string headers_;
  std::atomic<long>& next_;
  std::mutex mutex_;
  std::vector<double> sink_;
  std::vector<double>* phase_ = &sink_;
  int failures_ = 0;
};

// `count` connections the server must carry without letting them in the way: half drip a
// request head a byte every 0.5 s, half sit idle after one request. Any the server closes (its
// deadlines and keep-alive timeout) is reopened, so the crowd stays at full size.
class SlowCrowd {
 public:
  SlowCrowd(int port, int count) : port_(port), count_(count) {}
  ~SlowCrowd() { stop(); }
  void start() {
    for (int i = 0; i < count_; ++i) open(i);
    thread_ = std::thread([this] { tend(); });
  }
  void stop() {
    running_ = false;
    if (thread_.joinable()) thread_.join();
    conns_.clear();
    running_ = true;
  }
  int reopened() const { return reopened_; }
  int open() const {
    int n = 0;
    for (const auto& c : conns_) n += c && c->connected();
    return n;
  }

 private:
  void open(int i) {
    if (conns_.size() < static_cast<std::size_t>(count_)) conns_.resize(count_);
    conns_[i] = std::make_unique<terragrid::test::LoopbackSocket>(port_);
    if (i % 2 == 0) {
      conns_[i]->send("GET /api/v1/healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ");
    } else {
      conns_[i]->send(terragrid::test::request("GET", "/api/v1/healthz", port_));
      conns_[i]->read(5000);
    }
  }
  void tend() {
    int round = 0;
    while (running_) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      ++round;
      for (int i = 0; i < count_ && running_; ++i) {
        auto& c = conns_[i];
        bool closed = !c->connected();
        if (!closed && i % 2 == 0 && (i / 2 + round) % 5 == 0) closed = !c->send("x");
        if (!closed) closed = c->peerClosedOrAnswered();
        if (closed) {
          open(i);
          ++reopened_;
        }
      }
    }
  }
  int port_, count_;
  std::vector<std::unique_ptr<terragrid::test::LoopbackSocket>> conns_;
  std::atomic<bool> running_{true};
  std::atomic<int> reopened_{0};
  std::thread thread_;
};

// Whether the process has exited (gone, or a zombie waiting for its parent).
bool exited(int pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/stat");
  std::string text;
  if (!std::getline(in, text)) return true;
  const auto paren = text.rfind(')');
  return paren == std::string::npos || text.size() < paren + 3 || text[paren + 2] == 'Z';
}

int slowMode(const std::string& host, int port, int pid, const Drive& drive,
             const std::string& headers, double seconds, int slow, int phases) {
  std::atomic<long> next{0};
  std::atomic<bool> stop{false};
  std::atomic<double> vehicle_x{0.0};
  Poster poster(host, port, drive, headers, next);
  std::vector<double> unloaded, loaded, health;
  std::thread vehicle([&] { poster.run(10.0, stop, vehicle_x); });
  SlowCrowd crowd(port, slow);
  bool crowd_started = false;
  auto probeHealth = [&](double for_seconds) {
    const auto until = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                          std::chrono::duration<double>(for_seconds));
    while (Clock::now() < until) {
      const auto t0 = Clock::now();
      terragrid::test::LoopbackSocket c(port);
      c.send(terragrid::test::request("GET", "/healthz", port));
      const auto r = c.read(5000);
      health.push_back(r.status == 200 ? msSince(t0) : 5000.0);
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  };
  // A B A B ...: unloaded, loaded, alternating for `phases` phases.
  for (int phase = 0; phase < phases; ++phase) {
    const bool with_crowd = phase % 2 == 1;
    if (with_crowd && !crowd_started) {
      crowd.start();
      crowd_started = true;
    }
    poster.phase(with_crowd ? &loaded : &unloaded);
    if (with_crowd) {
      probeHealth(seconds);
    } else {
      std::this_thread::sleep_for(std::chrono::duration<double>(seconds));
    }
    if (with_crowd) {  // the next unloaded phase needs it gone
      crowd.stop();
      crowd_started = false;
    }
  }
  stop = true;
  vehicle.join();
  std::printf(
      "scans: %s, 10 Hz, %d failed posts; %d phases of %.0f s, without and with the crowd "
      "in turn\n",
      drive.kitti ? "KITTI 00 (0-9)" : "synthetic", poster.failures(), phases, seconds);
  std::printf("POST->labels without the crowd : %s\n", summary(unloaded).c_str());
  std::printf("POST->labels with %3d slow/idle: %s\n", slow, summary(loaded).c_str());
  std::printf("p99 difference: %+.1f ms (target: within 20 ms)\n",
              percentile(loaded, 0.99) - percentile(unloaded, 0.99));
  std::printf("/healthz (fresh connection) with the crowd: %s\n", summary(health).c_str());
  keep("post_unloaded", unloaded);
  keep("post_loaded", loaded);
  keep("healthz_loaded", health);
  if (pid > 0) {
    SlowCrowd last(port, slow);
    last.start();
    std::this_thread::sleep_for(std::chrono::seconds(1));
    const int open = last.open();
    const auto t0 = Clock::now();
    ::kill(pid, SIGTERM);
    while (!exited(pid) && msSince(t0) < 30000)
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    const double ms = msSince(t0);
    last.stop();
    std::printf(
        "SIGTERM with %d slow/idle connections open: exited after %.0f ms (target: <= 2000)\n",
        open, ms);
  }
  return 0;
}

int readersMode(const std::string& host, int port, const Drive& drive, const std::string& headers,
                double seconds) {
  std::atomic<long> next{0};
  std::atomic<bool> stop{false}, paused{false};
  std::atomic<double> vehicle_x{drive.start.x()};
  std::vector<std::unique_ptr<Poster>> posters;
  std::vector<std::vector<double>> post_ms(3);
  std::vector<std::thread> threads;
  for (int i = 0; i < 3; ++i) {
    posters.push_back(std::make_unique<Poster>(host, port, drive, headers, next));
    posters.back()->phase(&post_ms[i]);
    threads.emplace_back([&, i] {
      std::this_thread::sleep_for(std::chrono::milliseconds(33 * i));  // spread over the period
      posters[i]->run(10.0, stop, vehicle_x, &paused);
    });
  }
  // Readers' latencies while the posters post (index 1) and while they pause (index 0): the
  // same map, the same machine, interleaved, so the posters' share of a reader's wait shows.
  std::vector<double> tile_ms[2], bt_ms[2], health_ms[2];
  std::size_t bt_bytes = 0;
  threads.emplace_back([&] {
    httplib::Client c(host, port);
    c.set_read_timeout(60, 0);
    for (int k = 0; !stop; ++k) {
      const std::string path = terragrid::bench::tileAround(vehicle_x, drive.start.y(), k);
      const bool posting = !paused;
      const auto t0 = Clock::now();
      auto r = c.Get(path.c_str());
      if (r && r->status == 200 && posting == !paused) tile_ms[posting].push_back(msSince(t0));
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  });
  threads.emplace_back([&] {
    httplib::Client c(host, port);
    c.set_read_timeout(60, 0);
    while (!stop) {
      const bool posting = !paused;
      const auto t0 = Clock::now();
      auto r = c.Get("/api/v1/octree.bt");
      if (r && r->status == 200 && posting == !paused) {
        bt_ms[posting].push_back(msSince(t0));
        bt_bytes = r->body.size();
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
  });
  // The floor: /healthz (no work at all) at the tile reader's pace on its own connection. What
  // a tile takes beyond it is the tile's own; what healthz takes is the machine's scheduling.
  threads.emplace_back([&] {
    httplib::Client c(host, port);
    c.set_read_timeout(60, 0);
    while (!stop) {
      const bool posting = !paused;
      const auto t0 = Clock::now();
      auto r = c.Get("/api/v1/healthz");
      if (r && r->status == 200 && posting == !paused) health_ms[posting].push_back(msSince(t0));
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  });
  // Posting, paused, posting, paused: 2 × seconds of posting in all.
  for (int phase = 0; phase < 4; ++phase) {
    paused = phase % 2 == 1;
    std::this_thread::sleep_for(std::chrono::duration<double>(phase % 2 ? seconds / 2 : seconds));
  }
  stop = true;
  for (auto& t : threads) t.join();
  std::vector<double> all_posts;
  int failures = 0;
  for (int i = 0; i < 3; ++i) {
    all_posts.insert(all_posts.end(), post_ms[i].begin(), post_ms[i].end());
    failures += posters[i]->failures();
  }
  httplib::Client c(host, port);
  json st;
  if (auto r = c.Get("/api/v1/status")) st = json::parse(r->body, nullptr, false);
  std::printf(
      "scans: %s, 3 posters at 10 Hz for 2 x %.0f s (paused 2 x %.0f s between), %d "
      "failed posts\n",
      drive.kitti ? "KITTI 00 (0-9)" : "synthetic", seconds, seconds / 2, failures);
  std::printf("POST->labels        : %s\n", summary(all_posts).c_str());
  std::printf("tile, posters on    : %s (target p99 <= 50 ms)\n", summary(tile_ms[1]).c_str());
  std::printf("tile, posters paused: %s\n", summary(tile_ms[0]).c_str());
  std::printf("healthz, posters on : %s (the floor: a request that does nothing)\n",
              summary(health_ms[1]).c_str());
  std::printf("healthz, paused     : %s\n", summary(health_ms[0]).c_str());
  std::printf(".bt, posters on     : %s (target p99 <= 500 ms), last %zu bytes\n",
              summary(bt_ms[1]).c_str(), bt_bytes);
  std::printf(".bt, posters paused : %s\n", summary(bt_ms[0]).c_str());
  keep("post", all_posts);
  keep("tile_posting", tile_ms[1]);
  keep("tile_paused", tile_ms[0]);
  keep("healthz_posting", health_ms[1]);
  keep("healthz_paused", health_ms[0]);
  keep("bt_posting", bt_ms[1]);
  keep("bt_paused", bt_ms[0]);
  if (st.is_object()) {
    const json& o = st["octree"];
    std::printf(
        "octree: %s scans inserted, %s dropped (merged away), %s updates, lag %s; longest "
        "exclusive lock hold %s ms, %s holds over 50 ms\n",
        o["scans_inserted"].dump().c_str(), o["scans_dropped"].dump().c_str(),
        o["updates"].dump().c_str(), st["octree_lag_scans"].dump().c_str(),
        o.value("lock_hold_max_ms", json()).dump().c_str(),
        o.value("lock_holds_over_50ms", json()).dump().c_str());
  }
  return 0;
}

// The bad requests of the mixed load: each must get a 4xx and change nothing (the posters' map
// goes on). `what` names it in the summary.
struct BadRequest {
  std::string what;
  std::string bytes;  // the whole request, as sent
};

std::vector<BadRequest> badRequests(int port, const std::string& auth) {
  using terragrid::test::request;
  const std::string host = "Host: 127.0.0.1:" + std::to_string(port) + "\r\n";
  auto post = [&](const std::string& path, const std::string& type, const std::string& body,
                  const std::string& extra = "") {
    return "POST " + path + " HTTP/1.1\r\n" + host + auth + extra + "Content-Type: " + type +
           "\r\nContent-Length: " + std::to_string(body.size()) + "\r\nConnection: close\r\n\r\n" +
           body;
  };
  auto get = [&](const std::string& path, const std::string& extra = "") {
    return "GET " + path + " HTTP/1.1\r\n" + host + auth + extra + "Connection: close\r\n\r\n";
  };
  const std::string octets = "application/octet-stream";
  const std::string scan16(16 * 100, '\0');  // 100 points at the origin
  std::string many_headers;
  for (int i = 0; i < 400; ++i) many_headers += "X-H" + std::to_string(i) + ": v\r\n";
  std::string deep(5000, '[');
  deep += std::string(5000, ']');
  return {
      {"invalid UTF-8 path", get("/%FF")},
      {"invalid UTF-8 query", get("/api/v1/terrain/height?x=%FF%FE&y=1")},
      {"PCD garbage header", post("/api/v1/scans?format=pcd", octets,
                                  "# A N 7\nFIELDS T 0 0 /\nPOINTS 3\nSIZE 4 4 8072 P\n")},
      {"PCD COUNT -1", post("/api/v1/scans?format=pcd", octets,
                            "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 -1\n"
                            "WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA binary\n" +
                                std::string(12, '\0'))},
      {"PCD 1.8e9 points", post("/api/v1/scans?format=pcd", octets,
                                "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                                "WIDTH 1800000000\nHEIGHT 1\nPOINTS 1800000000\nDATA binary\n")},
      {"PCD compressed short",
       post("/api/v1/scans?format=pcd", octets,
            "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1000\n"
            "HEIGHT 1\nPOINTS 1000\nDATA binary_compressed\n" +
                std::string("\x10\x00\x00\x00\xe0\x2e\x00\x00", 8) + std::string(16, 'a'))},
      {"PCD ascii word", post("/api/v1/scans?format=pcd", octets,
                              "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                              "WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3\n1 two 3\n")},
      {"pose 1e300 m", post("/api/v1/scans?pose=1,0,0,1e300,0,1,0,0,0,0,1,0", octets, scan16)},
      {"pose 7.2e8 m", post("/api/v1/scans?pose=1,0,0,7.2e8,0,1,0,0,0,0,1,0", octets, scan16)},
      {"pose not rigid", post("/api/v1/scans?pose=2,0,0,0,0,1,0,0,0,0,1,0", octets, scan16)},
      {"posted pose 1e400", post("/api/v1/poses", "application/json",
                                 R"({"stamp": 1e400, "position": [0, 0, 0], )"
                                 R"("orientation": [0, 0, 0, 1]})")},
      {"posted pose far", post("/api/v1/poses", "application/json",
                               R"({"stamp": 5, "position": [1e9, 0, 0], )"
                               R"("orientation": [0, 0, 0, 1]})")},
      {"JSON invalid UTF-8",
       post("/api/v1/poses", "application/json", "{\"stamp\": 1, \"x\": \"\xff\xfe\"}")},
      {"JSON 10k deep", post("/api/v1/poses", "application/json", deep)},
      {"multipart scan", post("/api/v1/scans", "multipart/form-data; boundary=zz",
                              "--zz\r\nContent-Disposition: form-data; name=\"f\"\r\n\r\n" +
                                  scan16 + "\r\n--zz--\r\n")},
      {"scan of 15 bytes", post("/api/v1/scans", octets, std::string(15, '\1'))},
      {"PCD POINTS -1", post("/api/v1/scans?format=pcd", octets,
                             "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                             "WIDTH -1\nHEIGHT 1\nPOINTS -1\nDATA binary\n")},
      {"PCD POINTS 2^31", post("/api/v1/scans?format=pcd", octets,
                               "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                               "WIDTH 2147483648\nHEIGHT 1\nPOINTS 2147483648\nDATA ascii\n")},
      {"foreign Origin reset",
       post("/api/v1/map/reset", "text/plain", "", "Origin: http://evil.example\r\n")},
      {"foreign Origin clear", post("/api/v1/octree/clear?min=-1e4,-1e4,-1e4&max=1e4,1e4,1e4",
                                    "text/plain", "", "Origin: http://evil.example\r\n")},
      {"400 headers", get("/api/v1/healthz", many_headers)},
      {"wrong method", get("/api/v1/octree/clear")},
      {"dotfile", get("/.git/config")},
      {"path escape", get("/../../../../etc/passwd")},
      {"node_modules", get("/node_modules/playwright-core/package.json")},
      {"tile out of range", get("/api/v1/terrain/tiles/99/1/1.png")},
  };
}

int mixedMode(const std::string& host, int port, const Drive& drive, const std::string& headers,
              const std::string& auth, double seconds, int slow) {
  std::atomic<long> next{0};
  std::atomic<bool> stop{false};
  std::atomic<double> vehicle_x{drive.start.x()};
  std::vector<std::unique_ptr<Poster>> posters;
  std::vector<std::vector<double>> post_ms(3);
  std::vector<std::thread> threads;
  for (int i = 0; i < 3; ++i) {
    posters.push_back(std::make_unique<Poster>(host, port, drive, headers, next));
    posters.back()->phase(&post_ms[i]);
    threads.emplace_back([&, i] {
      std::this_thread::sleep_for(std::chrono::milliseconds(33 * i));
      posters[i]->run(10.0, stop, vehicle_x);
    });
  }
  // Readers: every answer must be a 200.
  struct Reader {
    std::string name;
    int period_ms;
    std::vector<double> ms;
    int bad = 0;
    std::string last_bad;
  };
  std::vector<Reader> readers = {{"tile", 50, {}, 0, {}},
                                 {".bt", 200, {}, 0, {}},
                                 {"status", 100, {}, 0, {}},
                                 {"metrics", 250, {}, 0, {}},
                                 {"height", 100, {}, 0, {}}};
  for (Reader& rd : readers) {
    threads.emplace_back([&] {
      httplib::Client c(host, port);
      c.set_read_timeout(60, 0);
      for (int k = 0; !stop; ++k) {
        std::string path = rd.name == "tile"     ? terragrid::bench::tileAround(vehicle_x, 0.0, k)
                           : rd.name == ".bt"    ? "/api/v1/octree.bt"
                           : rd.name == "status" ? "/api/v1/status"
                           : rd.name == "metrics"
                               ? "/api/v1/metrics"
                               : "/api/v1/terrain/height?x=" + std::to_string(vehicle_x.load()) +
                                     "&y=" + std::to_string(k % 20 - 10);
        const auto t0 = Clock::now();
        auto r = c.Get(path.c_str());
        // /terrain/height answers 404 where the map has no height yet: a valid answer too.
        const bool ok = r && (r->status == 200 || (rd.name == "height" && r->status == 404));
        if (ok) {
          rd.ms.push_back(msSince(t0));
        } else {
          ++rd.bad;
          rd.last_bad = path + " -> " + (r ? std::to_string(r->status) : "no answer");
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(rd.period_ms));
      }
    });
  }
  // Bad requests, one after the other on fresh connections.
  const std::vector<BadRequest> bad = badRequests(port, auth);
  std::vector<int> sent(bad.size(), 0), wrong(bad.size(), 0);
  std::vector<std::string> wrong_answer(bad.size());
  threads.emplace_back([&] {
    for (std::size_t k = 0; !stop; ++k) {
      const std::size_t i = k % bad.size();
      terragrid::test::LoopbackSocket c(port);
      c.send(bad[i].bytes);
      const auto r = c.read(10000);
      ++sent[i];
      if (r.status < 400 || r.status > 499) {
        ++wrong[i];
        wrong_answer[i] = r.status == 0 ? "no answer" : std::to_string(r.status);
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  });
  SlowCrowd crowd(port, slow);
  if (slow > 0) crowd.start();
  std::this_thread::sleep_for(std::chrono::duration<double>(seconds));
  stop = true;
  for (auto& t : threads) t.join();
  const int crowd_open = crowd.open(), crowd_reopened = crowd.reopened();
  crowd.stop();

  int failures = 0;
  std::vector<double> all_posts;
  for (int i = 0; i < 3; ++i) {
    all_posts.insert(all_posts.end(), post_ms[i].begin(), post_ms[i].end());
    failures += posters[i]->failures();
  }
  std::printf(
      "mixed load for %.0f s: scans %s, 3 posters at 10 Hz, %d slow/idle connections "
      "(%d open at the end, %d reopened after the server closed them)\n",
      seconds, drive.kitti ? "KITTI 00 (0-9)" : "synthetic", slow, crowd_open, crowd_reopened);
  std::printf("POST->labels   : %s, %d failed\n", summary(all_posts).c_str(), failures);
  for (const Reader& rd : readers) {
    std::printf("%-15s: %s, %d not answered 200%s%s\n", rd.name.c_str(), summary(rd.ms).c_str(),
                rd.bad, rd.bad ? ", last: " : "", rd.last_bad.c_str());
    failures += rd.bad;
    keep(rd.name == ".bt" ? "bt" : rd.name, rd.ms);
  }
  keep("post", all_posts);
  int bad_total = 0, bad_wrong = 0;
  for (std::size_t i = 0; i < bad.size(); ++i) {
    bad_total += sent[i];
    bad_wrong += wrong[i];
    if (wrong[i] > 0)
      std::printf("bad request '%s': %d of %d not answered 4xx (last: %s)\n", bad[i].what.c_str(),
                  wrong[i], sent[i], wrong_answer[i].c_str());
  }
  failures += bad_wrong;
  std::printf("bad requests   : %d sent (%zu kinds), %d not answered 4xx\n", bad_total, bad.size(),
              bad_wrong);
  terragrid::test::LoopbackSocket h(port);
  h.send(terragrid::test::request("GET", "/api/v1/healthz", port));
  const bool alive = h.read(5000).status == 200;
  std::printf("/healthz after the load: %s\n", alive ? "200" : "NO ANSWER");
  const bool ok = failures == 0 && alive && !all_posts.empty();
  std::printf("mixed load: %s\n", ok ? "ok" : "FAILED");
  return ok ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  std::string url, token,
      mode = "slow",
      sequence = std::string(TERRAGRID_SHARED_DIR) + "/data/semantickitti/sequences/00";
  int pid = 0, slow = 256, phases = 4;
  double seconds = 10.0;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::cerr << a << " needs a value\n";
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--url") {
      url = next();
    } else if (a == "--mode") {
      mode = next();
    } else if (a == "--pid") {
      pid = std::stoi(next());
    } else if (a == "--seconds") {
      seconds = std::stod(next());
    } else if (a == "--slow") {
      slow = std::stoi(next());
    } else if (a == "--sequence") {
      sequence = next();
    } else if (a == "--token") {
      token = next();
    } else if (a == "--phases") {
      phases = std::stoi(next());
    } else if (a == "--samples") {
      g_samples = next();
    } else {
      std::cerr << "usage: bench_connections --url http://127.0.0.1:PORT --mode slow|readers|mixed "
                   "[--pid PID] [--seconds S] [--slow N] [--phases N] [--sequence DIR] [--token T] "
                   "[--samples FILE]\n";
      return 2;
    }
  }
  if (url.rfind("http://127.0.0.1:", 0) != 0 ||
      (mode != "slow" && mode != "readers" && mode != "mixed")) {
    std::cerr << "bench_connections: --url http://127.0.0.1:PORT and --mode slow|readers|mixed\n";
    return 2;
  }
  const int port = std::stoi(url.substr(url.rfind(':') + 1));
  const Drive drive = terragrid::bench::loadDrive(sequence, true);
  const std::string headers = "Accept: application/octet-stream\r\n" +
                              (token.empty() ? "" : "Authorization: Bearer " + token + "\r\n");
  if (mode == "mixed") {
    const std::string auth = token.empty() ? "" : "Authorization: Bearer " + token + "\r\n";
    return mixedMode("127.0.0.1", port, drive, headers, auth, seconds, slow);
  }
  return mode == "slow"
             ? slowMode("127.0.0.1", port, pid, drive, headers, seconds, slow, std::max(2, phases))
             : readersMode("127.0.0.1", port, drive, headers, seconds);
}
