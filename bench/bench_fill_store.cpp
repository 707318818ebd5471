// bench_fill_store: writes a long synthetic map into an SQLite map store, so that reads far behind
// the vehicle and restarts on a large map can be measured in seconds instead of driving 20 km
// (scripts/bench_store_reads.sh). The map is a straight strip along +x: `--km` long from `--x0`,
// `--width` metres wide around y = 0, every cell observed with confidence 0.8 and a height that
// changes along x and y (so tiles are not flat). The layout is the one a server with `--config`
// writes (grid resolution as a float, store.chunk_cells, store.region_size_m, octree
// resolution), so that server opens the file as its own. Chunks are written in transactions of
// `--batch` chunks, as checkpoints write them.
//
//   bench_fill_store --config config/os1-64.json --out /tmp/x/map.sqlite --km 20 [--x0 1000]
//                    [--width 120] [--batch 500]
// Prints one JSON line: chunks, seconds, bytes.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <string>

#include "terragrid/config.hpp"
#include "terragrid/store/sqlite_map_store.hpp"

using namespace terragrid;
using namespace terragrid::store;

namespace {

[[noreturn]] void usage() {
  std::cerr << "usage: bench_fill_store --config FILE --out PATH [--km 20] [--x0 1000] "
               "[--width 120] [--batch 500]\n";
  std::exit(2);
}

// The synthetic terrain: a gentle climb along the strip with a cross-fall and waves.
float heightAt(double x, double y) {
  return static_cast<float>(0.002 * x + 0.02 * y + 0.3 * std::sin(0.05 * x) * std::cos(0.07 * y));
}

}  // namespace

int main(int argc, char** argv) {
  std::string config_path, out;
  double km = 20.0, x0 = 1000.0, width = 120.0;
  int batch_chunks = 500;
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
    } else {
      usage();
    }
  }
  if (config_path.empty() || out.empty() || !(km > 0 && km <= 200) || !(width > 0) ||
      batch_chunks < 1)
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
  std::size_t written = 0;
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
        TerrainChunk& c = batch.chunks.emplace_back();
        c.key = {cx, cy};
        c.updated_s = 1.7e9;
        c.cells.resize(static_cast<std::size_t>(n) * n);
        for (int lx = 0; lx < n; ++lx)
          for (int ly = 0; ly < n; ++ly) {
            const Eigen::Vector2d p = layout.lattice.centre({cx * n + lx, cy * n + ly});
            c.cells[static_cast<std::size_t>(lx) * n + ly] = {heightAt(p.x(), p.y()), 0.8f, 1.f,
                                                              0.f};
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
  }
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::error_code ec;
  const auto bytes = std::filesystem::file_size(out, ec);
  std::printf("{\"chunks\": %zu, \"seconds\": %.2f, \"bytes\": %llu}\n", written, s,
              static_cast<unsigned long long>(ec ? 0 : bytes));
  return 0;
}
