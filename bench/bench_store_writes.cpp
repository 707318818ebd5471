// bench_store_writes: terrain chunk writes per second a map store sustains, as checkpoints write
// them (one transaction per batch of a window's chunks, 32 × 32 cells = 16 KiB each).
//
//   bench_store_writes --url postgresql:///db?host=DIR [--writers 4] [--seconds 10] [--batch 144]
//   bench_store_writes --sqlite /tmp/map.sqlite [--seconds 10] [--batch 144]
//
// PostgreSQL: W writers (threads, each its own connection and writer name, as W servers) write
// overlapping windows: writer w's batch is the 12 × 12 chunks at (step + w, 0), moving one chunk
// per batch, so neighbours write the same keys. SQLite: one writer (its lock admits one server).
// Prints one JSON line: chunks/s in total and per writer, MB/s, commit latency percentiles, and
// the rows' write count against the committed chunks (PostgreSQL: sum(writes) must equal it).
#include <libpq-fe.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>
#include <thread>
#include <vector>

#include "terragrid/store/map_store.hpp"
#include "terragrid/store/postgres_map_store.hpp"
#include "terragrid/store/sqlite_map_store.hpp"

using namespace terragrid;
using namespace terragrid::store;
using Clock = std::chrono::steady_clock;

namespace {

MapLayout benchLayout() {
  MapLayout l;
  l.lattice.corner = {-60.06, -60.06};
  l.lattice.resolution = 0.33000001311302185;
  l.chunk_cells = 32;
  l.region_size_m = 51.2;
  l.octree_resolution_m = 0.2;
  return l;
}

TerrainChunk chunkAt(ChunkKey key, float value) {
  TerrainChunk c;
  c.key = key;
  c.updated_s = 1.7e9;
  c.cells.resize(32 * 32);
  for (std::size_t i = 0; i < c.cells.size(); ++i)
    c.cells[i] = {value + 0.001f * static_cast<float>(i), 0.8f, 1.f, 0.f};
  return c;
}

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(p * static_cast<double>(v.size() - 1))];
}

[[noreturn]] void usage() {
  std::cerr << "usage: bench_store_writes (--url POSTGRESQL_URL [--writers N] | --sqlite PATH) "
               "[--seconds S] [--batch CHUNKS]\n";
  std::exit(64);
}

}  // namespace

int main(int argc, char** argv) {
  std::string url, sqlite;
  int writers = 4, batch = 144;
  double seconds = 10.0;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) usage();
      return argv[++i];
    };
    if (a == "--url") {
      url = next();
    } else if (a == "--sqlite") {
      sqlite = next();
    } else if (a == "--writers") {
      writers = std::atoi(next().c_str());
    } else if (a == "--seconds") {
      seconds = std::atof(next().c_str());
    } else if (a == "--batch") {
      batch = std::atoi(next().c_str());
    } else {
      usage();
    }
  }
  if (url.empty() == sqlite.empty() || writers < 1 || writers > 64 || batch < 1 || seconds <= 0)
    usage();
  if (!sqlite.empty()) writers = 1;
  const int side = std::max(1, static_cast<int>(std::lround(std::sqrt(batch))));

  auto open = [&](int w) -> std::unique_ptr<MapStore> {
    if (!sqlite.empty()) return std::make_unique<SqliteMapStore>(sqlite);
    return std::make_unique<PostgresMapStore>(url, "bench-writer-" + std::to_string(w));
  };
  std::vector<std::unique_ptr<MapStore>> stores;
  for (int w = 0; w < writers; ++w) stores.push_back(open(w));
  {
    StoreBatch first;
    first.layout = benchLayout();
    stores[0]->write(first);
  }
  std::atomic<std::uint64_t> chunks{0}, failures{0};
  std::vector<std::vector<double>> latencies(static_cast<std::size_t>(writers));
  const auto start = Clock::now();
  const auto deadline =
      start + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
  std::vector<std::thread> threads;
  for (int w = 0; w < writers; ++w)
    threads.emplace_back([&, w] {
      for (int step = 0; Clock::now() < deadline; ++step) {
        StoreBatch b;
        for (int k = 0; k < batch; ++k)
          b.chunks.push_back(
              chunkAt({step + w + k / side, k % side}, static_cast<float>(w + step % 7)));
        const auto t0 = Clock::now();
        try {
          stores[static_cast<std::size_t>(w)]->write(b);
          chunks += b.chunks.size();
          latencies[static_cast<std::size_t>(w)].push_back(
              std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
        } catch (const StoreError& e) {
          ++failures;
          std::cerr << e.what() << "\n";
        }
      }
    });
  for (auto& t : threads) t.join();
  const double elapsed = std::chrono::duration<double>(Clock::now() - start).count();
  std::vector<double> all;
  for (const auto& l : latencies) all.insert(all.end(), l.begin(), l.end());
  long long counted = -1;
  if (!url.empty()) {
    PGconn* c = PQconnectdb(url.c_str());
    if (PQstatus(c) == CONNECTION_OK) {
      PGresult* r = PQexec(c, "SELECT coalesce(sum(writes), 0) FROM terrain_chunk");
      if (PQresultStatus(r) == PGRES_TUPLES_OK) counted = std::atoll(PQgetvalue(r, 0, 0));
      PQclear(r);
    }
    PQfinish(c);
  }
  const double rate = static_cast<double>(chunks.load()) / elapsed;
  std::printf(
      "{\"backend\": \"%s\", \"writers\": %d, \"batch_chunks\": %d, \"seconds\": %.2f, "
      "\"chunks_committed\": %llu, \"chunks_per_s\": %.0f, \"chunks_per_s_per_writer\": %.0f, "
      "\"mb_per_s\": %.1f, \"commit_ms_p50\": %.1f, \"commit_ms_p95\": %.1f, \"failures\": %llu, "
      "\"rows_write_count\": %lld}\n",
      sqlite.empty() ? "postgresql" : "sqlite", writers, batch, elapsed,
      static_cast<unsigned long long>(chunks.load()), rate, rate / writers, rate * 16384.0 / 1e6,
      percentile(all, 0.5), percentile(all, 0.95), static_cast<unsigned long long>(failures.load()),
      counted);
  return failures.load() == 0 ? 0 : 1;
}
