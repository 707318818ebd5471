// bench_server_octree: octree insertion alone, synchronous, on the shared KITTI scans placed
// `--step` metres apart along a straight line (labels from the real segmenter). Prints per-scan
// ray casting and apply times, voxels touched, tree size and memory. --out FILE writes the final
// tree as an OctoMap .ot (every node's log-odds, inner nodes too), so two builds' trees of the
// same scans can be compared byte for byte (insertion here is synchronous: no merged updates).
//   bench_server_octree [--scans N] [--step M] [--set key=value]... [--out FILE]
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <iostream>
#include <memory>
#include <numeric>
#include <string>
#include <vector>

#include "terragrid/config.hpp"
#include "terragrid/ground_segmenter.hpp"
#include "terragrid/kitti_sequence.hpp"
#include "terragrid/obstacle_octree.hpp"

namespace {
// This thread's CPU time: the insertion's own cost, apart from what the machine's other work
// adds to its wall time.
double threadCpuMs() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) * 1e3 + static_cast<double>(t.tv_nsec) * 1e-6;
}
}  // namespace

int main(int argc, char** argv) {
  int scans = 100;
  double step = 5.0;
  std::vector<std::string> overrides;
  std::string out_path;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--scans")
      scans = std::stoi(argv[i + 1]);
    else if (a == "--step")
      step = std::stod(argv[i + 1]);
    else if (a == "--set")
      overrides.push_back(argv[i + 1]);
    else if (a == "--out")
      out_path = argv[i + 1];
    else {
      std::cerr << "usage: bench_server_octree [--scans N] [--step M] [--set key=value]... "
                   "[--out FILE]\n";
      return 2;
    }
  }
  const terragrid::Config config =
      terragrid::loadConfig(std::string(TERRAGRID_SOURCE_DIR) + "/config/default.json", overrides);
  const terragrid::KittiSequence seq(std::string(TERRAGRID_SHARED_DIR) +
                                     "/data/semantickitti/sequences/00");
  std::vector<terragrid::PointCloud> clouds;
  for (int f = 0; f < 10; ++f) clouds.push_back(seq.readScan(f));
  const Eigen::Vector3d start = seq.pose(0).translation();
  terragrid::GroundSegmenter segmenter(config);
  terragrid::ObstacleOctree octree(config.octree, false);
  std::vector<std::uint8_t> labels;
  std::vector<double> total, cpu, raycast, apply;
  double free_voxels = 0, rays = 0;
  for (int k = 0; k < scans; ++k) {
    const int f = k % 10;
    terragrid::Pose pose = seq.pose(f);
    pose.translation() = start + Eigen::Vector3d(step * k, 0, 0);
    segmenter.process(clouds[static_cast<std::size_t>(f)], pose, labels);
    auto scan = std::make_shared<terragrid::LabelledScan>();
    scan->origin = segmenter.lastOrigin();
    scan->points = segmenter.mapPoints();
    scan->labels = labels;
    const auto t0 = std::chrono::steady_clock::now();
    const double cpu0 = threadCpuMs();
    octree.submit(scan);
    octree.processPending();
    cpu.push_back(threadCpuMs() - cpu0);
    total.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    const terragrid::OctreeStats s = octree.stats();
    raycast.push_back(s.raycast_ms_last);
    apply.push_back(s.apply_ms_last);
    free_voxels += s.free_voxels_last;
    rays += s.rays_last;
  }
  auto median = [](std::vector<double> v) {
    std::sort(v.begin(), v.end());
    return v.empty() ? 0.0 : v[v.size() / 2];
  };
  const terragrid::OctreeStats s = octree.stats();
  std::printf(
      "octree insertion, %d scans %.2f m apart: median %.1f ms per scan (ray casting %.1f, "
      "apply %.1f), CPU median %.1f mean %.1f ms per scan, %.0f rays and %.0f free voxels per "
      "scan; tree %zu nodes, %.1f MiB\n",
      scans, step, median(total), median(raycast), median(apply), median(cpu),
      std::accumulate(cpu.begin(), cpu.end(), 0.0) / std::max<double>(1.0, cpu.size()),
      rays / scans, free_voxels / scans, s.nodes, s.memory_bytes / 1048576.0);
  if (!out_path.empty()) {
    std::ofstream out(out_path, std::ios::binary);
    out << octree.fullSnapshot();
    if (!out) {
      std::cerr << "cannot write " << out_path << "\n";
      return 1;
    }
  }
  return 0;
}
