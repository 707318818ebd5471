#pragma once
// What the server load clients (bench_server, bench_connections) share: latency percentiles,
// the scans they post (KITTI scans 0–9 of a sequence, or synthetic ones without the data), the
// pose of scan k along a straight drive, the tile around the vehicle a reader asks for, and the
// server's memory from /proc.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "terragrid/kitti_sequence.hpp"
#include "terragrid/pose.hpp"

namespace terragrid::bench {

using Clock = std::chrono::steady_clock;

inline double msSince(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

// The q-quantile (0…1) by the nearest rank; 0 for no samples.
inline double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const std::size_t i = std::min(v.size() - 1, static_cast<std::size_t>(q * (v.size() - 1) + 0.5));
  return v[i];
}

// "n … p50 … p95 … p99 … max …" of latencies in ms.
inline std::string latencySummary(const std::vector<double>& v) {
  char buf[200];
  std::snprintf(buf, sizeof buf, "n %4zu  p50 %7.1f ms  p95 %7.1f ms  p99 %7.1f ms  max %7.1f ms",
                v.size(), percentile(v, 0.5), percentile(v, 0.95), percentile(v, 0.99),
                v.empty() ? 0.0 : *std::max_element(v.begin(), v.end()));
  return buf;
}

// Appends "SERIES MS" lines to `path` (nothing when empty), so that a script can pool the samples
// of several runs (scripts/bench_connections_ab.sh) instead of averaging percentiles.
inline void appendSamples(const std::string& path, const std::string& series,
                          const std::vector<double>& v) {
  if (path.empty()) return;
  std::ofstream out(path, std::ios::app);
  for (const double ms : v) out << series << ' ' << ms << '\n';
}

inline std::string readFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

// A /proc/PID/status value in kB ("VmHWM:", "VmRSS:"), -1 when absent.
inline long procKb(int pid, const char* key) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind(key, 0) == 0) return std::atol(line.c_str() + std::strlen(key));
  }
  return -1;
}

// ~120k xyzi points in the sensor frame: a ground disc 1.73 m below and two walls.
inline std::string syntheticScan(unsigned seed) {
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

// The scans a load client posts, and where: scan k is body k mod n, with its own rotation but
// placed `step` m further along x per scan from the first pose (the map keeps growing).
struct Drive {
  std::vector<std::string> bodies;  // raw xyzi float32
  std::vector<Pose> poses;
  Eigen::Vector3d start = Eigen::Vector3d::Zero();
  bool kitti = false;

  Pose pose(long k, double step) const {
    Pose p = poses[static_cast<std::size_t>(k) % poses.size()];
    p.translation() = start + Eigen::Vector3d(step * static_cast<double>(k), 0.0, 0.0);
    return p;
  }
  const std::string& body(long k) const {
    return bodies[static_cast<std::size_t>(k) % bodies.size()];
  }
  std::string path(long k, double step) const {
    return "/api/v1/scans?pose=" + poseToString(pose(k, step));
  }
};

// KITTI scans 0–9 of `sequence` when it is there; else (when `synthetic_fallback`) four synthetic
// scans at the identity pose 1.73 m up; empty otherwise.
inline Drive loadDrive(const std::string& sequence, bool synthetic_fallback) {
  Drive d;
  if (std::filesystem::exists(sequence + "/poses.txt")) {
    const KittiSequence seq(sequence);
    for (int f = 0; f < 10 && seq.hasScan(f); ++f) {
      d.bodies.push_back(readFile(seq.scanPath(f)));
      d.poses.push_back(seq.pose(f));
    }
  }
  d.kitti = !d.bodies.empty();
  if (!d.kitti && synthetic_fallback) {
    for (unsigned f = 0; f < 4; ++f) {
      d.bodies.push_back(syntheticScan(f));
      Pose pose = Pose::Identity();
      pose.translation() = Eigen::Vector3d(0.0, 0.0, 1.73);
      d.poses.push_back(pose);
    }
  }
  if (!d.poses.empty()) d.start = d.poses[0].translation();
  return d;
}

// The k-th tile a reader asks for: one of the 3 × 3 zoom-20 tiles (256 cells of 0.33 m) around
// the vehicle at (x, y), every other one colour-encoded.
inline std::string tileAround(double x, double y, int k) {
  const double span = 256 * 0.33;
  const long tx = static_cast<long>(std::floor(x / span)) + (k % 3) - 1;
  const long ty = static_cast<long>(std::floor(-y / span)) + (k / 3 % 3) - 1;
  return "/api/v1/terrain/tiles/20/" + std::to_string(tx) + "/" + std::to_string(ty) + ".png" +
         (k % 2 ? "?encoding=color" : "");
}

}  // namespace terragrid::bench
