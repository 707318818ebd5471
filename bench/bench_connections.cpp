// bench_connections: the figures of issue 11 for a running terragrid-server (started by
// scripts/bench_connections.sh), on 127.0.0.1 only.
//
// --mode slow: a vehicle posts scans at 10 Hz over one kept-alive connection; phases of
//   --seconds alternate without and with a crowd of --slow connections (half dripping a request
//   head a byte every 0.5 s, half idle kept-alive connections, each reopened when the server
//   closes it). Prints POST→labels p50/p99 unloaded vs loaded (interleaved: the machine's noise
//   hits both), /healthz latency on fresh connections under the crowd, and then, with the crowd
//   still open, sends SIGTERM to --pid and prints how long the process took to exit.
// --mode readers: 3 posters at 10 Hz each (one drive, 30 scans/s together), a tile reader and an
//   octree .bt reader, for 2 × --seconds. Prints tile, .bt and POST p50/p99/max and the octree's
//   lag and dropped scans.
// The scans: KITTI scans 0–9 of --sequence when present, else a synthetic scan (ground, walls).
//
//   bench_connections --url http://127.0.0.1:PORT --mode slow|readers [--pid PID]
//                     [--seconds 10] [--slow 256] [--sequence DIR] [--token T]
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

#include "raw_http_client.hpp"
#include "terragrid/kitti_sequence.hpp"
#include "terragrid/pose.hpp"
// httplib after Eigen.
#include <httplib.h>

#include "../tests/server/loopback_socket.hpp"

namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;

double msSince(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const std::size_t i = std::min(v.size() - 1, static_cast<std::size_t>(q * (v.size() - 1) + 0.5));
  return v[i];
}

std::string stats(const std::vector<double>& v) {
  char buf[160];
  std::snprintf(buf, sizeof buf, "n %4zu  p50 %7.1f ms  p99 %7.1f ms  max %7.1f ms", v.size(),
                percentile(v, 0.5), percentile(v, 0.99),
                v.empty() ? 0.0 : *std::max_element(v.begin(), v.end()));
  return buf;
}

std::string readFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

// ~120k xyzi points in the sensor frame: a ground disc 1.73 m below and a few walls.
std::string syntheticScan(unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> angle(0.f, 6.2831853f), unit(0.f, 1.f);
  std::vector<float> p;
  p.reserve(4 * 120000);
  for (int i = 0; i < 100000; ++i) {
    const float a = angle(rng), r = 3.5f + 60.f * unit(rng) * unit(rng);
    p.insert(p.end(), {r * std::cos(a), r * std::sin(a), -1.73f + 0.02f * unit(rng), 0.3f});
  }
  for (int i = 0; i < 20000; ++i) {
    const float x = (i % 2 ? 12.f : -15.f), y = -30.f + 60.f * unit(rng), z = -1.7f + 3 * unit(rng);
    p.insert(p.end(), {x, y, z, 0.6f});
  }
  return {reinterpret_cast<const char*>(p.data()), p.size() * sizeof(float)};
}

struct Drive {
  std::vector<std::string> bodies;
  std::vector<terragrid::Pose> poses;
  Eigen::Vector3d start = Eigen::Vector3d::Zero();
  bool kitti = false;
  // Scan k of the drive: its body and its pose, `step` m further along x per scan.
  std::pair<const std::string*, std::string> scan(long k, double step) const {
    const std::size_t f = static_cast<std::size_t>(k) % bodies.size();
    terragrid::Pose pose = poses[f];
    pose.translation() = start + Eigen::Vector3d(step * static_cast<double>(k), 0.0, 0.0);
    return {&bodies[f], "/api/v1/scans?pose=" + terragrid::poseToString(pose)};
  }
};

Drive loadDrive(const std::string& sequence) {
  Drive d;
  if (std::filesystem::exists(sequence + "/poses.txt")) {
    const terragrid::KittiSequence seq(sequence);
    for (int f = 0; f < 10 && seq.hasScan(f); ++f) {
      d.bodies.push_back(readFile(seq.scanPath(f)));
      d.poses.push_back(seq.pose(f));
    }
  }
  d.kitti = !d.bodies.empty();
  if (!d.kitti) {
    for (unsigned f = 0; f < 4; ++f) {
      d.bodies.push_back(syntheticScan(f));
      terragrid::Pose pose = terragrid::Pose::Identity();
      pose.translation() = Eigen::Vector3d(0.0, 0.0, 1.73);
      d.poses.push_back(pose);
    }
  }
  d.start = d.poses[0].translation();
  return d;
}

// A vehicle: one kept-alive connection, scans paced at `rate` Hz; scan numbers from `next`.
class Poster {
 public:
  Poster(const std::string& host, int port, const Drive& drive, std::string headers,
         std::atomic<long>& next)
      : raw_(host, port), drive_(drive), headers_(std::move(headers)), next_(next) {}

  // Posts until `stop`; latencies of successful posts go to the current phase's vector.
  void run(double rate, const std::atomic<bool>& stop, std::atomic<double>& vehicle_x) {
    const auto begin = Clock::now();
    for (long n = 0; !stop; ++n) {
      std::this_thread::sleep_until(begin + std::chrono::duration_cast<Clock::duration>(
                                                std::chrono::duration<double>(n / rate)));
      if (stop) break;
      const long k = next_++;
      const auto [body, path] = drive_.scan(k, kStep);
      vehicle_x = drive_.start.x() + kStep * static_cast<double>(k);
      const auto t0 = Clock::now();
      try {
        const auto r = raw_.post(path, headers_, *body, "application/octet-stream");
        const double ms = msSince(t0);
        std::lock_guard lock(mutex_);
        if (r.status == 200 && r.body.size() * 16 == body->size()) {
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
             const std::string& headers, double seconds, int slow) {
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
  // A B A B: unloaded, loaded, unloaded, loaded.
  for (int phase = 0; phase < 4; ++phase) {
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
    if (phase == 1) {  // the crowd stays; the next unloaded phase needs it gone
      crowd.stop();
      crowd_started = false;
    }
  }
  stop = true;
  vehicle.join();
  std::printf("scans: %s, 10 Hz, %d failed posts\n", drive.kitti ? "KITTI 00 (0-9)" : "synthetic",
              poster.failures());
  std::printf("POST->labels without the crowd : %s\n", stats(unloaded).c_str());
  std::printf("POST->labels with %3d slow/idle: %s\n", slow, stats(loaded).c_str());
  std::printf("p99 difference: %+.1f ms (target: within 20 ms)\n",
              percentile(loaded, 0.99) - percentile(unloaded, 0.99));
  std::printf("/healthz (fresh connection) with the crowd: %s\n", stats(health).c_str());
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
  std::atomic<bool> stop{false};
  std::atomic<double> vehicle_x{drive.start.x()};
  std::vector<std::unique_ptr<Poster>> posters;
  std::vector<std::vector<double>> post_ms(3);
  std::vector<std::thread> threads;
  for (int i = 0; i < 3; ++i) {
    posters.push_back(std::make_unique<Poster>(host, port, drive, headers, next));
    posters.back()->phase(&post_ms[i]);
    threads.emplace_back([&, i] {
      std::this_thread::sleep_for(std::chrono::milliseconds(33 * i));  // spread over the period
      posters[i]->run(10.0, stop, vehicle_x);
    });
  }
  std::vector<double> tile_ms, bt_ms;
  std::size_t bt_bytes = 0;
  threads.emplace_back([&] {
    httplib::Client c(host, port);
    c.set_read_timeout(60, 0);
    const double span = 256 * 0.33;
    for (int k = 0; !stop; ++k) {
      const long tx = static_cast<long>(std::floor(vehicle_x / span)) + (k % 3) - 1;
      const long ty = static_cast<long>(std::floor(-drive.start.y() / span)) + (k / 3 % 3) - 1;
      const std::string path = "/api/v1/terrain/tiles/20/" + std::to_string(tx) + "/" +
                               std::to_string(ty) + ".png" + (k % 2 ? "?encoding=color" : "");
      const auto t0 = Clock::now();
      auto r = c.Get(path.c_str());
      if (r && r->status == 200) tile_ms.push_back(msSince(t0));
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  });
  threads.emplace_back([&] {
    httplib::Client c(host, port);
    c.set_read_timeout(60, 0);
    while (!stop) {
      const auto t0 = Clock::now();
      auto r = c.Get("/api/v1/octree.bt");
      if (r && r->status == 200) {
        bt_ms.push_back(msSince(t0));
        bt_bytes = r->body.size();
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
  });
  std::this_thread::sleep_for(std::chrono::duration<double>(2 * seconds));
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
  std::printf("scans: %s, 3 posters at 10 Hz for %.0f s, %d failed posts\n",
              drive.kitti ? "KITTI 00 (0-9)" : "synthetic", 2 * seconds, failures);
  std::printf("POST->labels: %s\n", stats(all_posts).c_str());
  std::printf("tile        : %s (target p99 <= 50 ms)\n", stats(tile_ms).c_str());
  std::printf(".bt         : %s (target p99 <= 500 ms), last %zu bytes\n", stats(bt_ms).c_str(),
              bt_bytes);
  if (st.is_object())
    std::printf("octree: %s scans inserted, %s dropped (merged away), %s updates, lag %s\n",
                st["octree"]["scans_inserted"].dump().c_str(),
                st["octree"]["scans_dropped"].dump().c_str(),
                st["octree"]["updates"].dump().c_str(), st["octree_lag_scans"].dump().c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::string url, token,
      mode = "slow",
      sequence = std::string(TERRAGRID_SHARED_DIR) + "/data/semantickitti/sequences/00";
  int pid = 0, slow = 256;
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
    } else {
      std::cerr << "usage: bench_connections --url http://127.0.0.1:PORT --mode slow|readers "
                   "[--pid PID] [--seconds S] [--slow N] [--sequence DIR] [--token T]\n";
      return 2;
    }
  }
  if (url.rfind("http://127.0.0.1:", 0) != 0 || (mode != "slow" && mode != "readers")) {
    std::cerr << "bench_connections: --url http://127.0.0.1:PORT and --mode slow|readers\n";
    return 2;
  }
  const int port = std::stoi(url.substr(url.rfind(':') + 1));
  const Drive drive = loadDrive(sequence);
  const std::string headers = "Accept: application/octet-stream\r\n" +
                              (token.empty() ? "" : "Authorization: Bearer " + token + "\r\n");
  return mode == "slow" ? slowMode("127.0.0.1", port, pid, drive, headers, seconds, slow)
                        : readersMode("127.0.0.1", port, drive, headers, seconds);
}
