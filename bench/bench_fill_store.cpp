// bench_fill_store: writes a long synthetic map into an SQLite map store, so that reads far behind
// the vehicle and restarts on a large map can be measured in seconds instead of driving 20 km
// (scripts/bench_store_reads.sh). The map is a straight strip along +x: `--km` long from `--x0`,
// `--width` metres wide around y = 0, every cell observed with confidence 0.8 and a height that
// changes along x and y (so tiles are not flat). The layout is the one a server with `--config`
// writes (grid resolution as a float, store.chunk_cells, store.region_size_m, octree
// resolution), so that server opens the file as its own. Chunks are written in transactions of
// `--batch` chunks, as checkpoints write them. Every obstacle region over the strip holds one
// synthetic region (an octree filled from 6 scans of ground and obstacle points, 345 KB: about
// the size of a region a drive writes, 281 KB on average and 1.3 MB at most on the 21 km
// long_loop drive), so that reads far behind (the occupancy of /terrain/height, .bt boxes) cost
// what they cost on a driven map; `--regions 0` writes terrain only.
//
//   bench_fill_store --config config/os1-64.json --out /tmp/x/map.sqlite --km 20 [--x0 1000]
//                    [--width 120] [--batch 500] [--regions 1] [--vehicles 1]
// `--vehicles N`: N rows per chunk key (one per vehicle, schema 2), so every read fuses N rows.
// Prints one JSON line: chunks, regions, region_bytes (one region's .ot), seconds, bytes.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <memory>
#include <random>
#include <string>

#include "terragrid/config.hpp"
#include "terragrid/label.hpp"
#include "terragrid/obstacle_octree.hpp"
#include "terragrid/store/sqlite_map_store.hpp"

using namespace terragrid;
using namespace terragrid::store;

namespace {

[[noreturn]] void usage() {
  std::cerr << "usage: bench_fill_store --config FILE --out PATH [--km 20] [--x0 1000] "
               "[--width 120] [--batch 500] [--regions 1] [--vehicles 1]\n";
  std::exit(2);
}

// The synthetic terrain: a gentle climb along the strip with a cross-fall and waves.
float heightAt(double x, double y) {
  return static_cast<float>(0.002 * x + 0.02 * y + 0.3 * std::sin(0.05 * x) * std::cos(0.07 * y));
}

// One region's obstacle map (.ot, coordinates relative to the region's corner): 24 scans from
// origins inside the region, each with ground points (free rays) and obstacle points in a few
// car- and wall-sized clusters, as a street scene leaves them.
std::string syntheticRegion(const OctreeConfig& config, double size_m) {
  OctreeConfig c = config;
  c.keep_radius_m = 0.0;
  ObstacleOctree octree(c, false);
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> in(0.f, static_cast<float>(size_m)), unit(0.f, 1.f);
  std::vector<Eigen::Vector3f> centres;
  for (int k = 0; k < 40; ++k) centres.push_back({in(rng), in(rng), 0.f});
  for (int s = 0; s < 6; ++s) {
    auto scan = std::make_shared<LabelledScan>();
    scan->sequence = static_cast<std::uint64_t>(s);
    scan->origin = {8.0 * s + 4.0, 0.5 * size_m, 1.8};
    for (int i = 0; i < 3000; ++i) {
      const bool ground = i % 3 == 0;
      Eigen::Vector3f p;
      if (ground) {
        p = {in(rng), in(rng), 0.f};
      } else {
        const Eigen::Vector3f& centre = centres[static_cast<std::size_t>(i) % centres.size()];
        p = centre + Eigen::Vector3f(4.f * unit(rng), 1.8f * unit(rng), 0.2f + 1.5f * unit(rng));
      }
      scan->points.push_back(p);
      scan->labels.push_back(static_cast<std::uint8_t>(ground ? Label::kGround : Label::kObstacle));
    }
    octree.submit(scan);
    octree.processPending();
  }
  return octree.regionSnapshot(0, 0, size_m);
}

}  // namespace

int main(int argc, char** argv) {
  std::string config_path, out;
  double km = 20.0, x0 = 1000.0, width = 120.0;
  int batch_chunks = 500;
  int vehicles = 1;  // rows per chunk key: a fleet's map, fused on every read
  bool regions = true;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) usage();
      return argv[++i];
    };
    if (a == "--config") {
      config_path = value();
    } else if (a == "--out") {
      out = value();
    } else if (a == "--km") {
      km = std::stod(value());
    } else if (a == "--x0") {
      x0 = std::stod(value());
    } else if (a == "--width") {
      width = std::stod(value());
    } else if (a == "--batch") {
      batch_chunks = std::stoi(value());
    } else if (a == "--regions") {
      regions = std::stoi(value()) != 0;
    } else if (a == "--vehicles") {
      vehicles = std::stoi(value());
    } else {
      usage();
    }
  }
  if (config_path.empty() || out.empty() || !(km > 0 && km <= 200) || !(width > 0) ||
      batch_chunks < 1 || vehicles < 1 || vehicles > 64)
    usage();
  const Config config = loadConfig(config_path);
  MapLayout layout;
  layout.lattice.resolution = static_cast<double>(static_cast<float>(config.grid.resolution_m));
  layout.lattice.corner = {0.0, 0.0};
  layout.chunk_cells = config.store.chunk_cells;
  layout.region_size_m = config.store.region_size_m;
  layout.octree_resolution_m = config.octree.resolution_m;
  std::filesystem::remove(out);
  std::filesystem::remove(out + "-wal");
  std::filesystem::remove(out + "-shm");
  const auto start = std::chrono::steady_clock::now();
  std::size_t written = 0, regions_written = 0;
  std::string region_bytes;
  {
    SqliteMapStore store(out);
    const int n = layout.chunk_cells;
    const double side = n * layout.lattice.resolution;
    const auto cx0 = static_cast<std::int64_t>(std::floor(x0 / side));
    const auto cx1 = static_cast<std::int64_t>(std::floor((x0 + km * 1000.0) / side));
    const auto cy0 = static_cast<std::int64_t>(std::floor(-0.5 * width / side));
    const auto cy1 = static_cast<std::int64_t>(std::floor(0.5 * width / side));
    StoreBatch batch;
    batch.layout = layout;
    for (std::int64_t cx = cx0; cx <= cx1; ++cx) {
      for (std::int64_t cy = cy0; cy <= cy1; ++cy) {
        for (int v = 0; v < vehicles; ++v) {
          // Vehicle 0 is a server's default vehicle (""), the others "v1", "v2", …, each 1 cm
          // higher than the one before.
          TerrainChunk& c = batch.chunks.emplace_back();
          c.key = {cx, cy};
          char id[16] = "";
          if (v > 0) std::snprintf(id, sizeof(id), "v%d", v);
          c.vehicle = id;
          c.updated_s = 1.7e9;
          c.cells.resize(static_cast<std::size_t>(n) * n);
          for (int lx = 0; lx < n; ++lx)
            for (int ly = 0; ly < n; ++ly) {
              const Eigen::Vector2d p = layout.lattice.centre({cx * n + lx, cy * n + ly});
              c.cells[static_cast<std::size_t>(lx) * n + ly] = {
                  heightAt(p.x(), p.y()) + 0.01f * static_cast<float>(v), 0.8f, 1.f, 0.f};
            }
        }
        if (batch.chunks.size() >= static_cast<std::size_t>(batch_chunks)) {
          store.write(batch);
          written += batch.chunks.size();
          batch = StoreBatch{};
        }
      }
    }
    store.write(batch);
    written += batch.chunks.size();
    if (regions) {
      region_bytes = syntheticRegion(config.octree, layout.region_size_m);
      const double r = layout.region_size_m;
      const auto rx0 = static_cast<std::int64_t>(std::floor(x0 / r));
      const auto rx1 = static_cast<std::int64_t>(std::floor((x0 + km * 1000.0) / r));
      const auto ry0 = static_cast<std::int64_t>(std::floor(-0.5 * width / r));
      const auto ry1 = static_cast<std::int64_t>(std::floor(0.5 * width / r));
      batch = StoreBatch{};
      for (std::int64_t rx = rx0; rx <= rx1; ++rx)
        for (std::int64_t ry = ry0; ry <= ry1; ++ry) {
          ObstacleRegion& region = batch.regions.emplace_back();
          region.key = {rx, ry};
          region.updated_s = 1.7e9;
          region.origin = {static_cast<double>(rx) * r, static_cast<double>(ry) * r, 0.0};
          region.octree = region_bytes;
          if (batch.regions.size() >= 200) {
            store.write(batch);
            regions_written += batch.regions.size();
            batch = StoreBatch{};
          }
        }
      store.write(batch);
      regions_written += batch.regions.size();
    }
  }
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::error_code ec;
  const auto bytes = std::filesystem::file_size(out, ec);
  std::printf(
      "{\"chunks\": %zu, \"regions\": %zu, \"region_bytes\": %zu, \"seconds\": %.2f, "
      "\"bytes\": %llu}\n",
      written, regions_written, region_bytes.size(), s,
      static_cast<unsigned long long>(ec ? 0 : bytes));
  return 0;
}
