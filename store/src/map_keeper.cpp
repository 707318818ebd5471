#include "terragrid/store/map_keeper.hpp"

#include "fleet_link.hpp"
#include "terragrid/activity_spans.hpp"
#include "terragrid/background_thread.hpp"
#include "terragrid/octree_file_origin.hpp"
#include "terragrid/store/chunk_cell_buffers.hpp"
#include "terragrid/store/writer_fusion.hpp"
#include "terragrid/wait_account.hpp"

#ifdef __GLIBC__
#include <malloc.h>
#endif
#if defined(__SSE2__)
#include <xmmintrin.h>
#endif

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>

// jemalloc's mallctl where the process links jemalloc (terragrid-server), null otherwise.
extern "C" int mallctl(const char* name, void* oldp, std::size_t* oldlenp, void* newp,
                       std::size_t newlen) __attribute__((weak));

namespace terragrid::store {

namespace {
// A writer's hold of the regions lock (the region sets change only under it): the obstacle
// version (MapKeeper::obstacleVersion) is raised as it ends, after the change and before the lock
// is let go, so a reader that read the version before it looked finds it changed.
class RegionsWrite {
 public:
  // `raise` false: a hold that changes no region set (a commit of chunks alone).
  RegionsWrite(std::mutex& mutex, std::atomic<std::uint64_t>& version, bool raise = true)
      : lock_(mutex), version_(version), raise_(raise) {}
  ~RegionsWrite() {
    if (raise_) version_.fetch_add(1);
  }
  RegionsWrite(const RegionsWrite&) = delete;
  RegionsWrite& operator=(const RegionsWrite&) = delete;

 private:
  std::lock_guard<std::mutex> lock_;
  std::atomic<std::uint64_t>& version_;
  bool raise_;
};
}  // namespace
namespace {

// A stored obstacle region comes back into the live tree in kPartsPerSide × kPartsPerSide parts
// (MapKeeper::partRadius).
constexpr unsigned kPartsPerSide = 4;
// A streamed region file's pieces (RegionSource::stream): 16 SQLite pages of 4 KiB.
constexpr std::size_t kRegionPieceBytes = 64 * 1024;
constexpr std::uint64_t kAllParts = (std::uint64_t{1} << (kPartsPerSide * kPartsPerSide)) - 1;

using Clock = std::chrono::steady_clock;

double msSince(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

bool knownCell(const TerrainCell& c) { return c.observed > 0.f && c.confidence >= 1e-4f; }

// `count` cells into four layers' runs, the cells read backwards from `last` (a tile's column
// runs north to south, its cells' iy south to north): a 4 x 4 transpose of four cells at a time
// on SSE lanes, their order reversed (moves only: the same bits as one field at a time).
void copyCellRowBackwards(const TerrainCell* last, int count, float* height, float* confidence,
                          float* observed, float* obstacles) {
  int i = 0;
#if defined(__SSE2__)
  static_assert(sizeof(TerrainCell) == 4 * sizeof(float));
  constexpr int kReverse = _MM_SHUFFLE(0, 1, 2, 3);
  for (; i + 4 <= count; i += 4) {
    const float* in = &(last - i - 3)->height;  // cells last-i-3 .. last-i, ascending
    __m128 a = _mm_loadu_ps(in), b = _mm_loadu_ps(in + 4);
    __m128 c = _mm_loadu_ps(in + 8), d = _mm_loadu_ps(in + 12);
    _MM_TRANSPOSE4_PS(a, b, c, d);
    _mm_storeu_ps(height + i, _mm_shuffle_ps(a, a, kReverse));
    _mm_storeu_ps(confidence + i, _mm_shuffle_ps(b, b, kReverse));
    _mm_storeu_ps(observed + i, _mm_shuffle_ps(c, c, kReverse));
    _mm_storeu_ps(obstacles + i, _mm_shuffle_ps(d, d, kReverse));
  }
#endif
  for (; i < count; ++i) {
    const TerrainCell& cell = *(last - i);
    height[i] = cell.height;
    confidence[i] = cell.confidence;
    observed[i] = cell.observed;
    obstacles[i] = cell.obstacles;
  }
}

// A stored row merged into a vehicle's cache (ChunkCache::merge copies its cells) gives its cell
// array back to the next chunk decode. The decode took it from ChunkCellBuffers; freed here
// instead, every prefetch over stored ground drained the arrays a far tile's 64 decodes reuse,
// and those decodes then took fresh memory (after the keeper's trim ~4 page faults each).
void lendBack(TerrainChunk& merged) { ChunkCellBuffers::shared().give(std::move(merged.cells)); }

std::string layoutText(const MapLayout& l) {
  char buf[256];
  std::snprintf(buf, sizeof(buf),
                "grid resolution %.9g m, chunk %d cells, region %.9g m, octree resolution %.9g m",
                l.lattice.resolution, l.chunk_cells, l.region_size_m, l.octree_resolution_m);
  return buf;
}

// The layout this configuration writes; the lattice's corner is the first window's.
MapLayout configuredLayout(const Config& config, const KeeperOptions& options) {
  MapLayout l;
  // The grid keeps its cell size as a float (GroundSegmenter): so does the layout.
  l.lattice.resolution = static_cast<double>(static_cast<float>(config.grid.resolution_m));
  l.chunk_cells = options.chunk_cells;
  l.region_size_m = options.region_size_m;
  l.octree_resolution_m = config.octree.resolution_m;
  return l;
}

}  // namespace

MapKeeper::MapKeeper(MapStore& store, TerrainMapper& mapper, const KeeperOptions& options)
    : store_(store),
      mapper_(mapper),
      options_(options),
      own_(std::make_shared<ChunkCache>(options.chunk_cells)),
      cache_(*own_),
      read_cache_(options.read_cache_chunks) {
  const Config& config = mapper.config();
  const MapLayout wanted = configuredLayout(config, options);
  if (const auto stored = store.layout()) {
    MapLayout same = wanted;
    same.lattice.corner = stored->lattice.corner;
    if (!(same == *stored))
      throw StoreError(StoreError::Kind::kSchema,
                       "map store " + store.location() + " was written with " +
                           layoutText(*stored) + "; this configuration has " + layoutText(wanted) +
                           " (use the same settings, another store.path, or reset it)");
    layout_ = *stored;
    layout_written_ = true;
    mapper.setLattice(stored->lattice);
  }
  {
    std::lock_guard lock(cache_.mutex());
    for (const ChunkKey& k : store.chunkKeys()) cache_.storedKeys().insert(k);
  }
  for (const RegionKey& k : store.regionKeys()) stored_regions_.insert(k);
  status_.location = store.location();
  status_.extent = store.extent();
  if (config.octree.enabled && config.octree.keep_radius_m > 0.0)
    mapper.octree().setRadiusTrim(false);  // whole regions move to the store instead
  if (config.octree.enabled) {
    // The checkpoint writes only the live regions changed since their last write.
    mapper.octree().trackRegionChanges(options_.region_size_m);
    // The live tree's origin follows the vehicles; what it can no longer hold becomes regions.
    mapper.octree().setAnchorHandler(
        [this](const Eigen::Vector2d& anchor, bool urgent) { return moveAnchor(anchor, urgent); });
    if (partRadius() > 0.0)
      mapper.octree().setReachHandler(
          [this](const std::vector<std::pair<std::int64_t, std::int64_t>>& squares) {
            return reachSquares(squares);
          },
          options_.region_size_m / kPartsPerSide);
  }
  mapper.setLink(this);
  last_commit_ = Clock::now();
  thread_ = std::thread([this] { run(); });
}

MapKeeper::~MapKeeper() { stop(); }

std::optional<MapLayout> MapKeeper::currentLayout() const {
  TimedLock lock(layout_mutex_, "layout");
  return layout_;
}

double MapKeeper::nowSeconds() const {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// ---- MapLink (ingest thread) --------------------------------------------------------------------

void MapKeeper::windowPlaced(double x, double y, double half_size_m) {
  {
    std::lock_guard lock(cache_.mutex());
    window_position_ = {x, y};
    window_half_ = half_size_m;
    window_placed_ = true;
    // The vehicle is there now (its scan is not published yet): a checkpoint's trim between this
    // load and the scan's look-up would keep the cache near where it was and drop these chunks
    // (after a teleport, under load, the new window then started cold).
    vehicle_ = {x, y};
  }
  const auto layout = currentLayout();
  if (!layout) return;  // an empty store: nothing to read
  const TerrainLattice& l = layout->lattice;
  loadChunks(cache_, "", cache_.keyOf(l.cellOf(x - half_size_m, y - half_size_m)),
             cache_.keyOf(l.cellOf(x + half_size_m, y + half_size_m)));
}

// A shared store: the first window placed by any server of the fleet fixes the map's lattice.
// Written at once (one short transaction, INSERT … ON CONFLICT DO NOTHING) instead of with the
// first checkpoint, so that two servers started at the same moment on an empty database cannot
// both place windows on lattices of their own: the database takes the first, the other server
// snaps to it. The database unreachable: the proposed lattice (the window's own; the first
// checkpoint writes it, or fails naming the other layout if another server's came first).
std::optional<TerrainLattice> MapKeeper::claimLattice(const TerrainLattice& proposed) {
  if (!store_.shared()) return std::nullopt;  // one server: its first checkpoint writes it
  if (const auto l = currentLayout()) return l->lattice;
  MapLayout mine = configuredLayout(mapper_.config(), options_);
  mine.lattice = proposed;
  std::lock_guard work(work_mutex_);
  std::optional<MapLayout> adopted;
  try {
    StoreBatch claim;
    claim.layout = mine;
    store_.write(claim);  // refused (kSchema) when another layout is stored
    adopted = mine;
  } catch (const StoreError& e) {
    try {
      if (e.kind() == StoreError::Kind::kSchema) adopted = store_.layout();
    } catch (const StoreError&) {
    }
    if (!adopted) {
      std::lock_guard lock(status_mutex_);
      status_.write_errors += 1;
      status_.last_error = e.what();
    }
  }
  // Another configuration's layout is not adopted: this server's checkpoints then fail naming it.
  if (!adopted || adopted->chunk_cells != mine.chunk_cells ||
      adopted->lattice.resolution != mine.lattice.resolution)
    return std::nullopt;
  std::lock_guard lock(layout_mutex_);
  layout_ = *adopted;
  layout_written_ = true;
  return adopted->lattice;
}

bool MapKeeper::storedCell(const CellIndex& index, TerrainCell& out) {
  return storedCellIn(cache_, index, out);
}

// The vehicle's own row only: another vehicle's data would make what this vehicle writes depend
// on what the other had committed (and this server had read) when the cell entered the window.
// A key only others hold is read like any (ownChunk() finds nothing): a miss until then and a
// confirmed absence after both leave the cell to its base plane, so timing changes no label.
bool MapKeeper::storedCellIn(ChunkCache& cache, const CellIndex& index, TerrainCell& out) {
  const ChunkKey k = cache.keyOf(index);
  std::lock_guard lock(cache.mutex());
  if (CachedChunk* chunk = cache.find(k)) {
    const std::size_t i = cache.slotOf(index, k);
    // Only an observed cell is a prior. A stored chunk also holds the cells no window ever
    // covered (zeros) and those a window covered without a point (that window's base plane):
    // taken, they replaced the new window's own base plane, and whether they were in the cache
    // yet (a shared store re-reads clean chunks each interval) decided the labels.
    if (chunk->have[i]) {
      if (!(chunk->cells[i].observed > 0.f)) return false;
      out = chunk->cells[i];
      prior_cells_.fetch_add(1, std::memory_order_relaxed);
      return true;
    }
    if (chunk->loaded) return false;
  }
  if (cache.storedKeys().count(k)) prior_misses_.fetch_add(1, std::memory_order_relaxed);
  return false;
}

void MapKeeper::storedCells(const std::vector<CellIndex>& cells, std::vector<TerrainCell>& out,
                            std::vector<std::uint8_t>& found) {
  storedCellsIn(cache_, cells, out, found);
}

// storedCellIn's rule for a scan's entering cells under one hold of the cache's mutex (cell by
// cell it was a lock, a hash look-up and often a second one in the stored keys per cell, ~1100
// cells per scan on the labelling path); the chunk looked up last is reused while the cells stay
// in it (a column of the move runs along 32 cells of one chunk).
void MapKeeper::storedCellsIn(ChunkCache& cache, const std::vector<CellIndex>& cells,
                              std::vector<TerrainCell>& out, std::vector<std::uint8_t>& found) {
  out.resize(cells.size());
  found.assign(cells.size(), 0);
  std::uint64_t taken = 0, misses = 0;
  {
    std::lock_guard lock(cache.mutex());
    bool have_last = false;
    ChunkKey last{};
    CachedChunk* chunk = nullptr;
    bool stored = false;  // the store holds a row of `last`
    for (std::size_t j = 0; j < cells.size(); ++j) {
      const ChunkKey k = cache.keyOf(cells[j]);
      if (!have_last || !(k == last)) {
        last = k;
        have_last = true;
        chunk = cache.find(k);
        stored = cache.storedKeys().count(k) != 0;
      }
      if (chunk != nullptr) {
        const std::size_t i = cache.slotOf(cells[j], k);
        if (chunk->have[i]) {
          if (!(chunk->cells[i].observed > 0.f)) continue;
          out[j] = chunk->cells[i];
          found[j] = 1;
          ++taken;
          continue;
        }
        if (chunk->loaded) continue;
      }
      if (stored) ++misses;
    }
  }
  if (taken) prior_cells_.fetch_add(taken, std::memory_order_relaxed);
  if (misses) prior_misses_.fetch_add(misses, std::memory_order_relaxed);
}

void MapKeeper::cellsLeft(std::vector<DepartedCell>& cells, std::uint64_t scan,
                          const Eigen::Vector2d& window_position) {
  const double now = nowSeconds();
  std::lock_guard lock(cache_.mutex());
  for (const DepartedCell& d : cells) cache_.put(d.index, d.value, now);
  window_position_ = window_position;
  last_scan_ = scan;
}

void MapKeeper::scanPublished(std::uint64_t scan, const Eigen::Vector3d& vehicle) {
  {
    std::lock_guard lock(cache_.mutex());
    vehicle_ = vehicle.head<2>();
    last_scan_ = scan;
    any_scan_ = true;
  }
  {
    std::lock_guard lock(wake_mutex_);
    wake_ = true;
  }
  wake_cv_.notify_one();
}

// ---- the thread
// -----------------------------------------------------------------------------------

void MapKeeper::run() {
  becomeBackgroundThread("map-keeper", options_.keeper_nice);  // bench_store_reads' CPU per thread
  store_.markLoaderThread();  // its reads are loads: the store need not keep their pages
  const auto interval = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(options_.checkpoint_interval_s));
  auto next_checkpoint = Clock::now() + interval;
  Eigen::Vector2d last_prefetch = Eigen::Vector2d::Constant(1e300);
  const double chunk_m =
      options_.chunk_cells *
      static_cast<double>(static_cast<float>(mapper_.config().grid.resolution_m));
  for (;;) {
    {
      std::unique_lock lock(wake_mutex_);
      wake_cv_.wait_until(lock, next_checkpoint, [&] { return wake_ || stopping_; });
      if (stopping_) return;
      wake_ = false;
    }
    Eigen::Vector2d at;
    bool moving = false;
    double half = 0.0;
    // Every further vehicle that has scanned: where it is, its window, where it last read ahead.
    struct Spot {
      FleetLink* link;  // compared only, never dereferenced outside fleet_mutex_
      std::shared_ptr<ChunkCache> cache;
      std::string vehicle;
      Eigen::Vector2d at;
      double half;
      Eigen::Vector2d last_prefetch;
    };
    std::vector<Spot> spots;
    {
      std::lock_guard fleet(fleet_mutex_);
      std::lock_guard lock(cache_.mutex());
      at = vehicle_;
      moving = any_scan_;
      half = window_half_;
      for (const auto& link : fleet_)
        if (link->any_scan)
          spots.push_back({link.get(), link->cache, link->id, link->vehicle, link->window_half,
                           link->last_prefetch});
    }
    std::vector<Eigen::Vector2d> everyone;
    if (moving) everyone.push_back(at);
    for (const Spot& spot : spots) everyone.push_back(spot.at);
    try {
      if (moving && (at - last_prefetch).norm() >= 0.5 * chunk_m) {
        const ActivitySpan busy(Activity::kPrefetch);
        prefetch(cache_, "", at, half);
        last_prefetch = at;
      }
      bool prefetched = false;
      for (Spot& spot : spots) {
        if ((spot.at - spot.last_prefetch).norm() < 0.5 * chunk_m) continue;
        prefetch(*spot.cache, spot.vehicle, spot.at, spot.half);
        spot.last_prefetch = spot.at;
        prefetched = true;
      }
      if (prefetched) {
        std::lock_guard fleet(fleet_mutex_);
        for (const Spot& spot : spots)
          for (const auto& link : fleet_)
            if (link.get() == spot.link) link->last_prefetch = spot.last_prefetch;
      }
      bool region_check =
          regions_moved_.exchange(false) || everyone.size() != last_region_check_.size();
      for (std::size_t i = 0; !region_check && i < everyone.size(); ++i)
        region_check = (everyone[i] - last_region_check_[i]).norm() >= regionCheckStep();
      if (!everyone.empty() && region_check) {
        std::lock_guard work(work_mutex_);
        const ActivitySpan busy(Activity::kRegions);
        maintainRegions(everyone, nullptr);
        last_region_check_ = everyone;
      }
    } catch (const StoreError& e) {
      std::lock_guard lock(status_mutex_);
      status_.read_errors += 1;
      status_.last_error = e.what();
    }
    if (Clock::now() >= next_checkpoint) {
      checkpoint(false);
      if (store_.shared()) {
        try {
          refreshFromStore();
        } catch (const StoreError& e) {
          std::lock_guard lock(status_mutex_);
          status_.read_errors += 1;
          status_.last_error = e.what();
        }
      }
      releaseFreedMemory();
      next_checkpoint = Clock::now() + interval;
    }
  }
}

void MapKeeper::loadChunks(ChunkCache& cache, const std::string& vehicle, const ChunkKey& lo,
                           const ChunkKey& hi) {
  std::vector<ChunkKey> wanted;
  {
    std::lock_guard lock(cache.mutex());
    for (std::int64_t cx = lo.cx; cx <= hi.cx; ++cx)
      for (std::int64_t cy = lo.cy; cy <= hi.cy; ++cy) {
        const ChunkKey k{cx, cy};
        if (!cache.storedKeys().count(k)) continue;
        const CachedChunk* c = cache.find(k);
        if (c == nullptr || !c->loaded) wanted.push_back(k);
      }
  }
  for (const ChunkKey& k : wanted) {
    // Outside the lock: the ingest thread never waits on I/O. The vehicle's own row only.
    auto stored = store_.ownChunk(k, vehicle);
    chunks_read_.fetch_add(1, std::memory_order_relaxed);
    std::lock_guard lock(cache.mutex());
    if (stored) {
      cache.merge(*stored);
      lendBack(*stored);
    } else {
      cache.get(k).loaded = true;  // nothing of its own there: known, not a miss
    }
  }
}

void MapKeeper::prefetch(ChunkCache& cache, const std::string& vehicle, const Eigen::Vector2d& at,
                         double half) {
  const auto layout = currentLayout();
  if (!layout) return;
  if (half <= 0.0) half = 0.5 * mapper_.config().grid.size_m;
  const double reach = half + options_.prefetch_margin_m;
  const TerrainLattice& l = layout->lattice;
  loadChunks(cache, vehicle, cache.keyOf(l.cellOf(at.x() - reach, at.y() - reach)),
             cache_.keyOf(l.cellOf(at.x() + reach, at.y() + reach)));
}

// Stored regions come back into the live tree once a vehicle's rays could reach them: within
// octree.max_range_m (no voxel farther from the sensor is updated) plus half a region (the
// regions are checked every quarter region of travel, with room for the keeper's thread being
// late), and never beyond the keep radius, where they leave. Loaded back at the keep radius (150 m
// against 80 m of rays), a revisit held the regions ahead as well as those behind: the live
// octree at twice the first pass's size (small_loop, lap 2: 48-51 against 20-22 MiB, the RSS
// 60 MiB higher). A region between the two radii stays where it is (in the tree, or stored), so
// the tree does not load and drop it at every check. No range limit: the keep radius.
double MapKeeper::loadRadius() const {
  const OctreeConfig& o = mapper_.config().octree;
  if (o.keep_radius_m <= 0.0 || o.max_range_m <= 0.0) return o.keep_radius_m;
  return std::min(o.keep_radius_m, o.max_range_m + 0.5 * options_.region_size_m);
}

// A live region leaves the tree once no vehicle's ray can reach it: wholly beyond
// octree.max_range_m plus one part (92.8 m by default: rays from anywhere within a part's travel
// of the vehicle's last check cannot reach it, which covers the worker's lag behind the ingest),
// and never later than at the keep radius. It comes back only when a ray reaches it again
// (reachSquares), so it does not go and come back at every check; an update in flight that
// reaches it refuses its take (ObstacleOctree::regionSnapshot). The store holds it, and every
// read of the obstacle map (.bt/.ot, boxes, occupancy, /terrain/height, navigation tiles:
// octreeFile) takes stored and taken regions besides the live tree, so what is served does not
// change. Until the eleventh session regions left at 118.4 m (the load radius plus a quarter
// region, for the parts that came back at 92.8 m whether a ray reached them or not), and before
// the sixth at the keep radius (150 m). Without parts (no range limit or keep radius): the load
// radius plus a quarter region.
double MapKeeper::leaveRadius() const {
  const OctreeConfig& o = mapper_.config().octree;
  if (o.keep_radius_m <= 0.0 || o.max_range_m <= 0.0) return o.keep_radius_m;
  if (partRadius() > 0.0) return partRadius();
  return std::min(o.keep_radius_m, loadRadius() + 0.25 * options_.region_size_m);
}

// Stored regions come back part by part (kPartsPerSide² squares, 12.8 m at the default 51.2 m
// region), each when an update's rays or hits first reach it (reachSquares). Until the eleventh
// session a part came back once a vehicle was within octree.max_range_m plus one part (this
// radius, now the leave radius), reached or not; whole, before the seventh, a region ahead came
// back at 105.6 m full of the first pass's voxels out to its far edge (up to ~180 m ahead):
// docs/benchmarks.md, sixth, seventh and eleventh sessions. 0 (no keep radius or no range
// limit): whole regions at the load radius.
double MapKeeper::partRadius() const {
  const OctreeConfig& o = mapper_.config().octree;
  if (o.keep_radius_m <= 0.0 || o.max_range_m <= 0.0) return 0.0;
  return std::min(o.keep_radius_m, o.max_range_m + options_.region_size_m / kPartsPerSide);
}

double MapKeeper::regionCheckStep() const {
  const double s = options_.region_size_m;
  return partRadius() > 0.0 ? 0.25 * s / kPartsPerSide : 0.25 * s;
}

// Beyond the radius of every vehicle.
bool MapKeeper::regionFar(const RegionKey& k, const std::vector<Eigen::Vector2d>& at,
                          double radius) const {
  const double keep = mapper_.config().octree.keep_radius_m;
  if (keep <= 0.0) return false;  // the live tree keeps everything
  if (radius < 0.0) radius = keep;
  const double s = options_.region_size_m;
  return squareFar(static_cast<double>(k.rx) * s, static_cast<double>(k.ry) * s, s, at, radius);
}

bool MapKeeper::squareFar(double x0, double y0, double s, const std::vector<Eigen::Vector2d>& at,
                          double radius) {
  for (const Eigen::Vector2d& p : at) {
    const double dx = std::max({x0 - p.x(), 0.0, p.x() - (x0 + s)});
    const double dy = std::max({y0 - p.y(), 0.0, p.y() - (y0 + s)});
    if (std::hypot(dx, dy) <= radius) return false;
  }
  return true;
}

std::vector<Eigen::Vector2d> MapKeeper::vehiclePositions(bool* any_scan) {
  std::vector<Eigen::Vector2d> out;
  std::lock_guard fleet(fleet_mutex_);
  std::lock_guard lock(cache_.mutex());
  bool scanned = any_scan_;
  if (any_scan_ || window_placed_) out.push_back(vehicle_);
  for (const auto& link : fleet_) {
    scanned = scanned || link->any_scan;
    if (link->any_scan || link->window_placed) out.push_back(link->vehicle);
  }
  if (any_scan) *any_scan = scanned;
  if (out.empty()) out.push_back(vehicle_);
  return out;
}

// Caller holds work_mutex_.
void MapKeeper::maintainRegions(const std::vector<Eigen::Vector2d>& at, StoreBatch* batch) {
  if (!mapper_.config().octree.enabled) return;
  ObstacleOctree& octree = mapper_.octree();
  const double s = options_.region_size_m;
  const double now = nowSeconds();
  auto loadStored = [&](const RegionKey& k) { loadRegionBack(k); };
  // Out: regions wholly beyond the radius (a stored one merged first, so nothing is overwritten;
  // one partly back taken with the rest of its stored copy under the live leaves, not loaded
  // whole to leave at once).
  const double leave = leaveRadius();
  const std::vector<std::pair<std::int64_t, std::int64_t>> live_before = octree.liveRegions(s);
  for (const auto& [rx, ry] : live_before) {
    const RegionKey k{rx, ry};
    if (!regionFar(k, at, leave)) continue;
    forgetPresent(k);
    const bool partly = loaded_parts_.count(k) > 0;
    std::optional<ObstacleRegion> under;
    if (partly) {
      under = store_.region(k);
    } else {
      loadStored(k);
    }
    ObstacleRegion r;
    r.key = k;
    r.updated_s = now;
    r.origin = {static_cast<double>(rx) * s, static_cast<double>(ry) * s, 0.0};
    // The copy becomes the readers' before the live tree loses the region (regions_mutex_ only
    // for the set change, not for the tree's copy and deletion: a far /terrain/height, whose
    // occupancy reads octreeFile(), waited for whole region moves). Unchanged since its last
    // committed write (the stamp read under the take's write exclusion, with no update in flight
    // there: those refuse the take), the store holds it as it is: no copy to write, the readers
    // take the stored one.
    bool taken = false, refused = false;
    octree.regionSnapshot(
        rx, ry, s, true,
        [&](const std::string& data) {
          const auto w = region_written_.find(k);
          const bool unchanged = stored_regions_.count(k) && !taken_regions_.count(k) &&
                                 w != region_written_.end() &&
                                 w->second == octree.regionStamp(rx, ry);
          RegionsWrite regions(regions_mutex_, obstacle_version_);
          loaded_regions_.erase(k);
          if (!unchanged) {
            r.octree = data;
            taken_regions_[k] = std::move(r);
          }
          taken = true;
        },
        under ? &under->octree : nullptr, &refused);
    if (refused) continue;  // an update in flight writes there: it leaves at a later check
    loaded_parts_.erase(k);
    if (!taken) {
      RegionsWrite regions(regions_mutex_, obstacle_version_);
      loaded_regions_.erase(k);
    }
  }
  // Partly back with nothing live left there (its parts were empty): its stored copy is whole.
  const std::set<std::pair<std::int64_t, std::int64_t>> live_before_set(live_before.begin(),
                                                                        live_before.end());
  for (auto it = loaded_parts_.begin(); it != loaded_parts_.end();) {
    const bool gone =
        !live_before_set.count({it->first.rx, it->first.ry}) && regionFar(it->first, at, leave);
    if (gone) forgetPresent(it->first);
    it = gone ? loaded_parts_.erase(it) : std::next(it);
  }
  // In, without parts (no range limit): stored and taken regions back whole within the load
  // radius. With parts, what the rays reach comes back part by part when the octree worker is
  // about to update it (reachSquares), and the parts just inside the rays' reach before that,
  // here (prefetchReach), so that the worker seldom waits for a store read.
  if (partRadius() > 0.0) {
    prefetchReach(at);
  } else {
    const double load = loadRadius();
    std::vector<RegionKey> near;
    for (const RegionKey& k : stored_regions_)
      if (!regionFar(k, at, load) && !loaded_regions_.count(k)) near.push_back(k);
    for (const auto& [k, r] : taken_regions_)
      if (!regionFar(k, at, load) && !loaded_regions_.count(k)) near.push_back(k);
    for (const RegionKey& k : near) loadStored(k);
  }
  {
    std::lock_guard lock(status_mutex_);
    status_.regions_partly_back = loaded_parts_.size();
  }
  if (!batch) return;
  const std::vector<std::pair<std::int64_t, std::int64_t>> live = octree.liveRegions(s);
  // A stored region merged into the live tree that holds nothing there now was cleared
  // (POST /octree/clear): its stored copy goes, or it would come back after a restart.
  const std::set<std::pair<std::int64_t, std::int64_t>> live_set(live.begin(), live.end());
  for (const RegionKey& k : loaded_regions_)
    if (stored_regions_.count(k) && !taken_regions_.count(k) && !live_set.count({k.rx, k.ry}))
      batch->deleted_regions.push_back(k);
  for (const auto& [rx, ry] : live) {
    const RegionKey k{rx, ry};
    const bool partly = loaded_parts_.count(k) > 0;
    if (!partly) loadStored(k);  // a stored region the live tree grew into before it was loaded
    // Unchanged since its last committed write (the stamp read before the copy; a change after
    // it raises the stamp): the store holds it as it is. Rewriting every live region at every
    // checkpoint was ~50 regions of ~300 KB every 5 s.
    const std::uint64_t stamp = octree.regionStamp(rx, ry);
    const auto w = region_written_.find(k);
    if (w != region_written_.end() && w->second == stamp && stored_regions_.count(k)) continue;
    // Serialized while the store writes, into its one buffer (RegionSource): at most one region's
    // copy (its tree and its .ot) alive, where the batch held every changed region's .ot until
    // the commit (up to ~16 MiB on a revisit). This thread holds work_mutex_ meanwhile, as it
    // did for the copies before the write. Partly back: the file is the whole region, the stored
    // copy under the live parts. Nothing live there: nothing written, no stamp recorded.
    const Eigen::Vector3d origin(static_cast<double>(rx) * s, static_cast<double>(ry) * s, 0.0);
    batch->region_sources.push_back(
        {k, now, origin, [this, k, stamp, partly, now](std::string& buffer) -> const std::string& {
           std::optional<ObstacleRegion> under;
           if (partly) {
             try {
               under = store_.region(k);
             } catch (const StoreError& e) {
               batch_read_failed_ = true;
               std::lock_guard lock(status_mutex_);
               status_.read_errors += 1;
               status_.last_error = e.what();
               return buffer;  // empty: written at a later checkpoint
             }
           }
           mapper_.octree().regionSnapshotInto(buffer, k.rx, k.ry, options_.region_size_m, false,
                                               {}, under ? &under->octree : nullptr);
           if (!buffer.empty()) {
             batch_stamps_.emplace_back(k, stamp);
             batch_regions_.emplace_back(k, now);
           }
           return buffer;
         }});
    // Not partly back: a backend that takes pieces gets the file streamed from the live nodes
    // (ObstacleOctree::streamRegionFile), a piece at a time, instead of whole in the buffer.
    if (!partly)
      batch->region_sources.back().stream = [this, k, stamp, now](RegionFileSink& sink) {
        bool any = false;
        const bool streamed = mapper_.octree().streamRegionFile(
            k.rx, k.ry, options_.region_size_m, kRegionPieceBytes,
            [&](std::size_t size) {
              sink.begin(size);
              any = true;
            },
            [&](std::size_t offset, const char* data, std::size_t n) {
              sink.write(offset, data, n);
            });
        if (any) {
          batch_stamps_.emplace_back(k, stamp);
          batch_regions_.emplace_back(k, now);
        }
        return streamed;
      };
  }
  for (const auto& [k, r] : taken_regions_) {
    // Empty: cleared where it lay (clearObstacles); the stored copy goes. Lent to the write, not
    // copied into the batch (taken_regions_ changes only under work_mutex_, held until then).
    if (!r.octree.empty()) {
      batch->region_sources.push_back(
          {k, r.updated_s, r.origin, [this, &r](std::string&) -> const std::string& {
             batch_regions_.emplace_back(r.key, r.updated_s);
             return r.octree;
           }});
    } else if (stored_regions_.count(k)) {
      batch->deleted_regions.push_back(k);
    }
  }
}

// The octree worker's anchor handler (ObstacleOctree::setAnchorHandler): the live tree moves its
// origin to `anchor`; what it can no longer hold leaves it as regions to be written (taken), with
// their stored copies merged in first, so nothing observed is lost and readers always find every
// region in the live tree, the taken ones or the store. Busy (a checkpoint writing): not now,
// unless `urgent`; the worker asks again at its next update.
bool MapKeeper::moveAnchor(const Eigen::Vector2d& anchor, bool urgent) {
  std::unique_lock work(work_mutex_, std::defer_lock);
  if (urgent) {
    work.lock();
  } else if (!work.try_lock()) {
    return false;
  }
  ObstacleOctree& octree = mapper_.octree();
  const double s = options_.region_size_m;
  for (const auto& [rx, ry] : octree.liveRegions(s)) {
    if (octree.holdsRegion(rx, ry, s, anchor)) continue;
    try {
      loadRegionBack({rx, ry});
    } catch (const StoreError& e) {
      // Its stored copy unreadable: the live part still leaves whole and is written over it.
      std::lock_guard lock(status_mutex_);
      status_.read_errors += 1;
      status_.last_error = e.what();
    }
  }
  const double now = nowSeconds();
  // The regions the moved tree cannot hold become the readers' (taken) before the swap, under
  // regions_mutex_ only for the set change (as a region move): meanwhile a reader finds them in
  // both places (the live voxels win: the same voxels), never in neither.
  octree.reanchor(anchor, s, [&](const std::vector<ObstacleOctree::RegionFile>& spilled) {
    RegionsWrite regions(regions_mutex_, obstacle_version_);
    for (const ObstacleOctree::RegionFile& f : spilled) {
      const RegionKey k{f.rx, f.ry};
      loaded_regions_.erase(k);
      ObstacleRegion r;
      r.key = k;
      r.updated_s = now;
      r.origin = {static_cast<double>(f.rx) * s, static_cast<double>(f.ry) * s, 0.0};
      r.octree = f.data;
      taken_regions_[k] = std::move(r);
    }
    // Merged regions the moved tree will not hold that left nothing in it were cleared: their
    // stored copies go with the next checkpoint (an empty taken region).
    for (auto it = loaded_regions_.begin(); it != loaded_regions_.end();) {
      if (octree.holdsRegion(it->rx, it->ry, s, anchor)) {
        ++it;
        continue;
      }
      if (stored_regions_.count(*it) && !taken_regions_.count(*it)) {
        ObstacleRegion r;
        r.key = *it;
        r.updated_s = now;
        taken_regions_[*it] = std::move(r);
      }
      it = loaded_regions_.erase(it);
    }
  });
  forgetAllPresent();  // the moved tree holds other regions
  // Partly back with nothing live (the live ones came back whole above): outside the moved
  // tree, their stored copies are whole.
  for (auto it = loaded_parts_.begin(); it != loaded_parts_.end();)
    it =
        octree.holdsRegion(it->first.rx, it->first.ry, s) ? std::next(it) : loaded_parts_.erase(it);
  regions_moved_.store(true);  // the keeper loads the stored regions now in range
  {
    std::lock_guard lock(wake_mutex_);
    wake_ = true;
  }
  wake_cv_.notify_one();
  return true;
}

// A stored (or taken) region back into the live tree, merged under what the tree knows; caller
// holds work_mutex_.
void MapKeeper::loadRegionBack(const RegionKey& k) {
  ObstacleOctree& octree = mapper_.octree();
  const double s = options_.region_size_m;
  // The region sets change under regions_mutex_ (octreeFile() reads them so, without waiting
  // for a checkpoint's write), but the tree fills in without it: until the set says "loaded", a
  // reader takes the region from its copy (taken or stored) as well as from the live tree, which
  // holds a part of it meanwhile (the live voxels win, the copy fills the rest: the same voxels).
  if (loaded_regions_.count(k)) return;
  // Outside the live tree's key range (the anchor is elsewhere): it stays where it is.
  if (!octree.holdsRegion(k.rx, k.ry, s)) return;
  if (const auto t = taken_regions_.find(k); t != taken_regions_.end()) {
    octree.loadRegion(k.rx, k.ry, s, t->second.octree);
    RegionsWrite regions(regions_mutex_, obstacle_version_);
    taken_regions_.erase(t);  // back in the tree: the next checkpoint writes it from there
    loaded_regions_.insert(k);
    return;
  }
  std::optional<ObstacleRegion> r;
  if (stored_regions_.count(k)) r = store_.region(k);
  if (r) {
    try {
      octree.loadRegion(k.rx, k.ry, s, r->octree);
    } catch (const std::invalid_argument& e) {
      throw StoreError(StoreError::Kind::kCorrupt,
                       "map store " + store_.location() + ": obstacle region (" +
                           std::to_string(k.rx) + ", " + std::to_string(k.ry) + "): " + e.what());
    }
    if (!loaded_parts_.count(k)) {
      std::lock_guard lock(status_mutex_);
      status_.regions_loaded += 1;
    }
  }
  loaded_parts_.erase(k);  // the rest of a region partly back: fills only what the tree lacks
  RegionsWrite regions(regions_mutex_, obstacle_version_);
  loaded_regions_.insert(k);
}

// Parts `want` of stored region k into the live tree (ObstacleOctree::loadRegionParts reads only
// their leaves from the stored bytes; they fill only voxels the live tree does not know). A
// region all of whose parts are back is loaded. Caller holds work_mutex_.
bool MapKeeper::loadParts(const RegionKey& k, std::uint64_t want) {
  ObstacleOctree& octree = mapper_.octree();
  const double s = options_.region_size_m;
  const auto had = loaded_parts_.find(k);
  const std::uint64_t have = had == loaded_parts_.end() ? 0 : had->second;
  want &= ~have;
  if (want == 0 || !octree.holdsRegion(k.rx, k.ry, s)) return false;
  std::optional<ObstacleRegion> r = store_.region(k);
  if (r) {
    try {
      octree.loadRegionParts(k.rx, k.ry, s, r->octree, kPartsPerSide, want);
    } catch (const std::invalid_argument& e) {
      throw StoreError(StoreError::Kind::kCorrupt,
                       "map store " + store_.location() + ": obstacle region (" +
                           std::to_string(k.rx) + ", " + std::to_string(k.ry) + "): " + e.what());
    }
    if (have == 0) {
      std::lock_guard lock(status_mutex_);
      status_.regions_loaded += 1;
    }
  }
  if (!r || (have | want) == kAllParts) {
    loaded_parts_.erase(k);
    RegionsWrite regions(regions_mutex_, obstacle_version_);
    loaded_regions_.insert(k);
  } else {
    loaded_parts_[k] = have | want;
  }
  return true;
}

// The octree worker's reach handler (ObstacleOctree::setReachHandler), before every update, with
// the squares (parts) its rays and hits reach: the stored voxels there must be in the tree
// before the update reads or writes them (a voxel updated without its stored value under it
// would hold the new observations alone, and the stored copy then only fills around it). Only
// those parts come back: the seventh session's parts came back once a vehicle was within
// octree.max_range_m plus a part (92.8 m), whether or not a ray ever reached them. A taken
// region a ray reaches comes back whole. Asks whose parts are all known to be there answer from
// reach_present_ without work_mutex_.
bool MapKeeper::reachSquares(const std::vector<std::pair<std::int64_t, std::int64_t>>& squares) {
  const auto n = static_cast<std::int64_t>(kPartsPerSide);
  auto floorDiv = [](std::int64_t a, std::int64_t b) {
    return a >= 0 ? a / b : -((-a + b - 1) / b);
  };
  std::map<RegionKey, std::uint64_t> want;
  for (const auto& [px, py] : squares) {
    const RegionKey k{floorDiv(px, n), floorDiv(py, n)};
    want[k] |= std::uint64_t{1} << ((py - k.ry * n) * n + (px - k.rx * n));
  }
  {
    std::lock_guard reach(reach_mutex_);
    for (auto it = want.begin(); it != want.end();) {
      const auto p = reach_present_.find(it->first);
      it = p != reach_present_.end() && (it->second & ~p->second) == 0 ? want.erase(it)
                                                                       : std::next(it);
    }
    if (want.empty()) return false;
  }
  std::lock_guard work(work_mutex_);
  ObstacleOctree& octree = mapper_.octree();
  const double s = options_.region_size_m;
  bool changed = false;
  try {
    for (const auto& [k, bits] : want)
      if (octree.holdsRegion(k.rx, k.ry, s))  // else nothing can be written there
        changed |= putBack(k, bits);
  } catch (const StoreError& e) {
    std::lock_guard lock(status_mutex_);
    status_.read_errors += 1;
    status_.last_error = e.what();
    return changed;
  }
  if (changed) {
    std::lock_guard lock(status_mutex_);
    status_.late_region_loads += 1;
  }
  return changed;
}

// The parts within octree.max_range_m + 1 m (a voxel's half diagonal and the rays' float error)
// + one region check's travel of a vehicle back into the live tree on the keeper's thread, a taken
// region there whole, and every region there known to need nothing more noted for the worker's
// reach handler (reach_present_), which then answers without work_mutex_. Nearly every part
// there is reached by a ray before it leaves at the leave radius (docs/benchmarks.md, eleventh
// session: of the parts loaded within 92.8 m and never reached, 306 of 1193, 55 leaves in all),
// so this loads about what the worker would, a few metres of travel earlier. Caller holds
// work_mutex_.
void MapKeeper::prefetchReach(const std::vector<Eigen::Vector2d>& at) {
  ObstacleOctree& octree = mapper_.octree();
  const double s = options_.region_size_m, p = s / kPartsPerSide;
  const auto n = static_cast<std::int64_t>(kPartsPerSide);
  const double r =
      std::min(partRadius(), mapper_.config().octree.max_range_m + 1.0 + regionCheckStep());
  std::set<RegionKey> near;
  for (const Eigen::Vector2d& a : at)
    for (auto rx = static_cast<std::int64_t>(std::floor((a.x() - r) / s));
         static_cast<double>(rx) * s <= a.x() + r; ++rx)
      for (auto ry = static_cast<std::int64_t>(std::floor((a.y() - r) / s));
           static_cast<double>(ry) * s <= a.y() + r; ++ry)
        if (!regionFar({rx, ry}, at, r)) near.insert({rx, ry});
  for (const RegionKey& k : near) {
    if (!octree.holdsRegion(k.rx, k.ry, s)) continue;
    std::uint64_t want = 0;
    for (std::int64_t j = 0; j < n; ++j)
      for (std::int64_t i = 0; i < n; ++i)
        if (!squareFar(static_cast<double>(k.rx * n + i) * p, static_cast<double>(k.ry * n + j) * p,
                       p, at, r))
          want |= std::uint64_t{1} << (j * n + i);
    putBack(k, want);
  }
}

// Region k's parts `want` back into the live tree (a taken region whole) unless it is loaded,
// and what of it is now known to be there noted for the reach handler (reach_present_).
// Returns whether the live tree changed. Caller holds work_mutex_.
bool MapKeeper::putBack(const RegionKey& k, std::uint64_t want) {
  bool changed = false;
  std::uint64_t present = kAllParts;  // loaded, or nothing stored or taken to put back
  if (!loaded_regions_.count(k)) {
    if (taken_regions_.count(k)) {
      loadRegionBack(k);
      changed = true;
    } else if (stored_regions_.count(k)) {
      changed = loadParts(k, want);
      if (!loaded_regions_.count(k)) {
        const auto partly = loaded_parts_.find(k);
        present = partly != loaded_parts_.end() ? partly->second : 0;
      }
    }
  }
  std::lock_guard reach(reach_mutex_);
  reach_present_[k] = present;
  return changed;
}

void MapKeeper::forgetPresent(const RegionKey& k) {
  std::lock_guard reach(reach_mutex_);
  reach_present_.erase(k);
}

void MapKeeper::forgetAllPresent() {
  std::lock_guard reach(reach_mutex_);
  reach_present_.clear();
}

std::size_t MapKeeper::clearObstacles(const Eigen::Vector3d& min, const Eigen::Vector3d& max) {
  std::lock_guard work(work_mutex_);
  std::size_t deleted = 0;
  if (mapper_.config().octree.enabled) {
    // Regions of the box that only the store (or the keeper) holds are cleared where they lie,
    // without the live tree (which may not even hold them: its anchor is near the vehicles). What
    // is left of each waits as a taken region for the next checkpoint; one left empty is deleted
    // from the store there, so it does not come back after a restart.
    ObstacleOctree& octree = mapper_.octree();
    const double s = options_.region_size_m;
    auto touches = [&](const RegionKey& k) {
      const double x0 = static_cast<double>(k.rx) * s, y0 = static_cast<double>(k.ry) * s;
      return x0 <= max.x() && x0 + s >= min.x() && y0 <= max.y() && y0 + s >= min.y();
    };
    // A region partly back comes back whole first (its stored copy and the tree both hold
    // parts of what is cleared).
    std::vector<RegionKey> partly;
    for (const auto& [k, bits] : loaded_parts_)
      if (touches(k)) partly.push_back(k);
    for (const RegionKey& k : partly) loadRegionBack(k);
    forgetAllPresent();  // stored and taken regions of the box change
    std::set<RegionKey> apart;
    for (const RegionKey& k : stored_regions_)
      if (touches(k) && !loaded_regions_.count(k)) apart.insert(k);
    for (const auto& [k, r] : taken_regions_)
      if (touches(k) && !loaded_regions_.count(k)) apart.insert(k);
    // Everything read and cleared first, then put in place: a region that cannot be read
    // (StoreError) leaves the whole map as it was.
    struct Cleared {
      RegionKey key;
      std::string left;
    };
    std::vector<Cleared> cleared;
    for (const RegionKey& k : apart) {
      std::string data;
      const auto t = taken_regions_.find(k);
      if (t != taken_regions_.end()) {
        data = t->second.octree;               // newer than the stored copy
      } else if (auto r = store_.region(k)) {  // outside the lock: I/O
        data = std::move(r->octree);
      }
      std::size_t gone = 0;
      std::string left;
      try {
        left = octree.clearRegionBox(k.rx, k.ry, s, data, min, max, gone);
      } catch (const std::invalid_argument& e) {
        throw StoreError(StoreError::Kind::kCorrupt,
                         "map store " + store_.location() + ": obstacle region (" +
                             std::to_string(k.rx) + ", " + std::to_string(k.ry) + "): " + e.what());
      }
      if (gone == 0) continue;
      deleted += gone;
      cleared.push_back({k, std::move(left)});
    }
    const double now = nowSeconds();
    RegionsWrite regions(regions_mutex_, obstacle_version_);
    for (Cleared& c : cleared) {
      if (c.left.empty() && !stored_regions_.count(c.key)) {
        taken_regions_.erase(c.key);
        continue;
      }
      ObstacleRegion r;
      r.key = c.key;
      r.updated_s = now;
      r.origin = {static_cast<double>(c.key.rx) * s, static_cast<double>(c.key.ry) * s, 0.0};
      r.octree = std::move(c.left);
      taken_regions_[c.key] = std::move(r);
    }
  }
  return deleted + mapper_.octree().clearBox(min, max);
}

// Other servers' commits: new keys, and the readers' decoded copies dropped (they are fused over
// every writer's rows). The vehicles' caches hold their own rows only: nothing to re-read there.
void MapKeeper::refreshFromStore() {
  if (!currentLayout()) {
    // Another server wrote the first layout since this one started: its readers adopt it. The
    // live grid keeps the lattice it has (it cannot change under the ingest thread); a window
    // placed before the layout existed fails its checkpoints (see checkpoint()).
    if (auto stored = store_.layout()) {
      std::lock_guard work(work_mutex_);
      std::lock_guard lock(layout_mutex_);
      if (!layout_) {
        layout_ = *stored;
        layout_written_ = true;
      }
    }
  }
  const std::vector<ChunkKey> chunk_keys = store_.chunkKeys();
  const std::vector<RegionKey> region_keys = store_.regionKeys();
  {
    std::lock_guard lock(cache_.mutex());
    for (const ChunkKey& k : chunk_keys) cache_.storedKeys().insert(k);
  }
  {
    std::lock_guard work(work_mutex_);
    RegionsWrite regions(regions_mutex_, obstacle_version_);
    for (const RegionKey& k : region_keys) stored_regions_.insert(k);
  }
  forgetAllPresent();  // other servers' regions may lie within reach
  // Other servers' commits may have changed any chunk the readers hold: they read it again.
  read_cache_.clear();
  std::lock_guard lock(status_mutex_);
  status_.refreshes += 1;
}

std::vector<MapKeeper::VehicleRows> MapKeeper::everyCache() {
  std::vector<VehicleRows> out;
  out.push_back({own_, ""});
  for (const auto& link : fleet_) out.push_back({link->cache, link->id});
  for (const auto& [id, cache] : retired_) out.push_back({cache, id});
  return out;
}

template <class F>
bool MapKeeper::eachDirty(const std::vector<VehicleRows>& caches, const std::vector<ChunkKey>& keys,
                          F&& f) {
  for (const VehicleRows& v : caches) {
    if (v.cache->chunks().empty()) continue;
    for (const ChunkKey& k : keys)
      if (const CachedChunk* c = v.cache->find(k); c && c->dirty && !f(v, k, *c)) return false;
  }
  return true;
}

// Regions moved out of the live tree free their nodes, and the allocator keeps freed pages for
// reuse. terragrid-server runs on jemalloc (server/CMakeLists.txt), which gives a freed page back
// once it has been unused for its decay time (server/main.cpp's malloc_conf) — but only when the
// arena's own threads allocate again: this runs that decay in every arena, so RSS follows the
// octree down also where a thread went idle. Unlike glibc's malloc_trim, pages freed less than the
// decay time ago stay (the seventh session's page faults of the first far tile after a trim).
// A process on glibc (a tool linking the store) still trims: there freed pages inside an arena
// are otherwise kept for ever (measured on small_loop: 333 MiB held after the octree shrank from
// 56 to 30 MiB on the revisit). Once per checkpoint interval, off the labelling path.
void MapKeeper::releaseFreedMemory() {
  const ActivitySpan busy(Activity::kTrim);
  if (mallctl != nullptr) {
    mallctl("arena.4096.decay", nullptr, nullptr, nullptr, 0);  // 4096: MALLCTL_ARENAS_ALL
    return;
  }
#ifdef __GLIBC__
  malloc_trim(0);
#endif
}

bool MapKeeper::checkpointNow() { return checkpoint(false); }

// The window's cells, except those the vehicle has left since this copy (their departure values,
// already in the cache, are newer than the copy). Chunk by chunk: the whole window under one hold
// was 132 k hashed puts during which the ingest thread's grid move (storedCells) and cellsLeft
// waited; now they wait for one chunk's cells at most. A cell centre's x depends on its row only
// and its y on its column only (GridSnapshot::cellCentre), so a chunk is a block of rows and
// columns, and the lattice index and window test are those of the cell-by-cell loop.
void MapKeeper::putWindow(ChunkCache& cache, const TerrainView& view, const TerrainLattice& l,
                          const std::function<void(Eigen::Vector2d&, double&)>& window, double now,
                          bool caller_holds) {
  const GridSnapshot& g = view.grid;
  const int n = g.cells;
  std::vector<double> xs(static_cast<std::size_t>(n)), ys(static_cast<std::size_t>(n));
  std::vector<std::int64_t> ixs(static_cast<std::size_t>(n)), iys(static_cast<std::size_t>(n));
  for (int r = 0; r < n; ++r) {
    const Eigen::Vector2d centre = g.cellCentre(r, 0);
    xs[r] = centre.x();
    ixs[r] = l.cellOfCentre(centre.x(), centre.y()).ix;
  }
  for (int c = 0; c < n; ++c) {
    const Eigen::Vector2d centre = g.cellCentre(0, c);
    ys[c] = centre.y();
    iys[c] = l.cellOfCentre(centre.x(), centre.y()).iy;
  }
  const std::int64_t side = cache.chunkCells();
  for (int r0 = 0; r0 < n;) {
    int r1 = r0 + 1;
    while (r1 < n && floorDiv(ixs[r1], side) == floorDiv(ixs[r0], side)) ++r1;
    for (int c0 = 0; c0 < n;) {
      int c1 = c0 + 1;
      while (c1 < n && floorDiv(iys[c1], side) == floorDiv(iys[c0], side)) ++c1;
      const ChunkKey k{floorDiv(ixs[r0], side), floorDiv(iys[c0], side)};
      std::unique_lock lock(cache.mutex(), std::defer_lock);
      if (!caller_holds) lock.lock();
      Eigen::Vector2d p;
      double half = 0.0;
      window(p, half);
      CachedChunk* chunk = nullptr;
      for (int r = r0; r < r1; ++r) {
        if (std::abs(xs[r] - p.x()) >= half) continue;
        for (int c = c0; c < c1; ++c) {
          if (std::abs(ys[c] - p.y()) >= half) continue;
          const std::size_t i = static_cast<std::size_t>(r) * n + c;
          const TerrainCell cell{g.height[i], g.confidence[i],
                                 g.observed.empty() ? 1.f : g.observed[i],
                                 g.obstacles.empty() ? 0.f : g.obstacles[i]};
          if (chunk == nullptr) chunk = &cache.get(k);
          ChunkCache::putAt(*chunk, cache.slotOf({ixs[r], iys[c]}, k), cell, now);
        }
      }
      c0 = c1;
    }
    r0 = r1;
  }
}

bool MapKeeper::checkpoint(bool final) {
  std::lock_guard work(work_mutex_);
  const ActivitySpan busy(Activity::kCheckpoint);
  const auto start = Clock::now();
  const auto view = mapper_.terrain();
  StoreBatch batch;
  std::uint64_t scan = 0;
  bool any = false;
  const std::vector<Eigen::Vector2d> at = vehiclePositions(&any);
  {
    std::lock_guard lock(cache_.mutex());
    scan = last_scan_;
  }
  // The further vehicles' windows (their mappers outlive their links: detach() comes first), and
  // every vehicle's cache (detached ones' too: their rows not committed yet).
  struct Window {
    std::shared_ptr<ChunkCache> cache;
    std::shared_ptr<const TerrainView> view;
    Eigen::Vector2d position;
    double half;
  };
  std::vector<Window> fleet_windows;
  std::vector<VehicleRows> caches;
  {
    std::lock_guard fleet(fleet_mutex_);
    caches = everyCache();
    for (const auto& link : fleet_) {
      auto v = link->mapper().terrain();
      if (!v->grid.initialized) continue;
      std::lock_guard lock(cache_.mutex());
      fleet_windows.push_back(
          {link->cache, std::move(v), link->window_position, link->window_half});
    }
  }
  const GridSnapshot& g = view->grid;
  // The layout comes from the first window placed (the first vehicle's, else another's: every
  // vehicle's grid snaps to the same lattice, see MapService).
  const TerrainView* first = g.initialized           ? view.get()
                             : fleet_windows.empty() ? nullptr
                                                     : fleet_windows.front().view.get();
  if (!layout_ && first) {
    MapLayout l;
    l.lattice = first->lattice;
    l.chunk_cells = options_.chunk_cells;
    l.region_size_m = options_.region_size_m;
    l.octree_resolution_m = mapper_.config().octree.resolution_m;
    std::lock_guard lock(layout_mutex_);
    layout_ = l;
  }
  if (layout_ && !layout_written_) batch.layout = layout_;
  if (layout_ && g.initialized && !(view->lattice == layout_->lattice)) {
    // Only on a shared store: this window was placed on its own lattice before another server's
    // first layout arrived. Its cells do not lie on the stored ones: write nothing of them.
    const std::string error = "map store " + store_.location() +
                              ": another server wrote the map layout after this server placed "
                              "its window on another lattice; restart this server to adopt it";
    std::lock_guard lock(status_mutex_);
    status_.write_errors += 1;
    status_.last_error = error;
    return false;
  }
  // Each live window over its own vehicle's cache, except cells the vehicle has left since this
  // copy (their departure values are newer than the copy).
  std::vector<std::pair<std::size_t, ChunkKey>> partial;  // (index in caches, key)
  if (layout_) {
    const double now = nowSeconds();
    if (g.initialized)
      putWindow(
          cache_, *view, layout_->lattice,
          [&](Eigen::Vector2d& p, double& half) {
            p = window_position_;
            half = window_half_ > 0.0 ? window_half_ : 0.5 * g.length();
          },
          now);
    for (const Window& w : fleet_windows)
      putWindow(
          *w.cache, *w.view, layout_->lattice,
          [&](Eigen::Vector2d& p, double& half) {
            p = w.position;
            half = w.half > 0.0 ? w.half : 0.5 * w.view->grid.length();
          },
          now);
    std::lock_guard lock(cache_.mutex());
    for (std::size_t i = 0; i < caches.size(); ++i)
      for (auto& [k, chunk] : caches[i].cache->chunks())
        if (chunk.dirty && !chunk.loaded) partial.emplace_back(i, k);
  }
  // A partial chunk needs the vehicle's stored row under it before it may be written.
  bool read_failed = false;
  try {
    for (const auto& [i, k] : partial) {
      auto stored = store_.ownChunk(k, caches[i].vehicle);
      chunks_read_.fetch_add(1, std::memory_order_relaxed);
      std::lock_guard lock(cache_.mutex());
      if (stored) {
        caches[i].cache->merge(*stored);
        lendBack(*stored);
      } else if (CachedChunk* c = caches[i].cache->find(k)) {
        c->loaded = true;
      }
    }
  } catch (const StoreError& e) {
    read_failed = true;
    std::lock_guard lock(status_mutex_);
    status_.read_errors += 1;
    status_.last_error = e.what();
  }
  struct Written {
    std::size_t cache;
    ChunkKey key;
    std::uint64_t version = 0;  // of the cells the write took
    bool copied = false;
  };
  std::vector<Written> written;
  {
    std::lock_guard lock(cache_.mutex());
    for (std::size_t i = 0; i < caches.size(); ++i)
      for (auto& [k, chunk] : caches[i].cache->chunks()) {
        if (!chunk.dirty || !chunk.loaded) continue;
        written.push_back({i, k});
      }
  }
  // Each dirty chunk's cells are encoded while the transaction writes, one chunk at a time under
  // the cache mutex (ChunkSource): the batch held a copy of every one of them until the commit.
  // A chunk changed since the list above is written as it is then (its version is the one a
  // commit compares).
  batch.chunk_sources.reserve(written.size());
  for (Written& w : written)
    batch.chunk_sources.push_back(
        {w.key, caches[w.cache].vehicle, [&](std::string& blob, double& updated_s) {
           std::lock_guard lock(cache_.mutex());
           const CachedChunk* c = caches[w.cache].cache->find(w.key);
           if (c == nullptr || !c->loaded) return false;
           encodeChunkCellsInto(c->cells, blob);
           updated_s = c->updated_s;
           w.version = c->version;
           w.copied = true;
           return true;
         }});
  batch_stamps_.clear();
  batch_regions_.clear();
  batch_read_failed_ = false;
  try {
    if (any) maintainRegions(at, &batch);
  } catch (const StoreError& e) {
    read_failed = true;
    std::lock_guard lock(status_mutex_);
    status_.read_errors += 1;
    status_.last_error = e.what();
  }
  bool ok = true;
  std::string error;
  StoreError::Kind kind = StoreError::Kind::kWrite;
  // Region rows written or deleted: the obstacle map's files change (obstacleVersion); a commit
  // of chunks alone leaves them as they were.
  const bool region_rows = !batch.regions.empty() || !batch.deleted_regions.empty() ||
                           !batch.region_sources.empty() || !batch_regions_.empty();
  try {
    const ActivitySpan commit(Activity::kCommit);
    store_.write(batch);
  } catch (const StoreError& e) {
    ok = false;
    error = e.what();
    kind = e.kind();
  }
  if (region_rows) obstacle_version_.fetch_add(1);
  read_failed |= batch_read_failed_;
  (void)kind;
  const double ms = msSince(start);
  if (ok) {
    if (batch.layout) layout_written_ = true;
    std::vector<ChunkKey> written_keys;
    for (const Written& w : written)
      if (w.copied) written_keys.push_back(w.key);
    read_cache_.dropWritten(written_keys);
    {
      std::lock_guard lock(cache_.mutex());
      for (const Written& w : written) {
        if (!w.copied) continue;  // gone before its turn: nothing of it written
        CachedChunk* c = caches[w.cache].cache->find(w.key);
        if (c && c->version == w.version) c->dirty = false;
        cache_.storedKeys().insert(w.key);
      }
    }
    {
      // A detached vehicle whose rows are all committed is forgotten.
      std::lock_guard fleet(fleet_mutex_);
      std::lock_guard lock(cache_.mutex());
      for (auto it = retired_.begin(); it != retired_.end();) {
        bool dirty = false;
        for (const auto& [k, c] : it->second->chunks()) dirty |= c.dirty;
        it = dirty ? std::next(it) : retired_.erase(it);
      }
    }
    for (const auto& [k, stamp] : batch_stamps_) region_written_[k] = stamp;
    RegionsWrite regions(regions_mutex_, obstacle_version_, region_rows);
    for (const RegionKey& k : batch.deleted_regions) {
      region_written_.erase(k);
      stored_regions_.erase(k);
      const auto t = taken_regions_.find(k);
      if (t != taken_regions_.end() && t->second.octree.empty()) taken_regions_.erase(t);
    }
    for (const auto& [key, updated_s] : batch_regions_) {
      stored_regions_.insert(key);
      const auto t = taken_regions_.find(key);
      if (t == taken_regions_.end()) {
        // A live region written now is the stored version: nothing to merge when it comes back
        // (one partly back is still partly back: the rest of it is in the file, not the tree).
        if (!loaded_parts_.count(key)) loaded_regions_.insert(key);
      } else if (t->second.updated_s == updated_s) {
        taken_regions_.erase(t);  // out of the tree and now in the store
      }
    }
  }
  trimBacklog(at);
  StoreExtent extent;
  bool have_extent = false;
  if (ok) {
    try {
      extent = store_.extent();
      have_extent = true;
    } catch (const StoreError&) {
    }
  }
  std::size_t backlog = 0, cached = 0;
  {
    std::lock_guard lock(cache_.mutex());
    for (const VehicleRows& v : caches) {
      cached += v.cache->chunks().size();
      for (const auto& [k, c] : v.cache->chunks()) backlog += c.dirty;
    }
  }
  std::lock_guard lock(status_mutex_);
  status_.backlog_chunks = backlog;
  status_.backlog_regions = taken_regions_.size();
  status_.cached_chunks = cached;
  if (ok) {
    status_.checkpoints += 1;
    for (const Written& w : written) status_.chunks_written += w.copied;
    status_.regions_written += batch_regions_.size();
    status_.last_checkpoint_scan = any ? static_cast<std::int64_t>(scan) : -1;
    status_.last_checkpoint_ms = ms;
    if (!read_failed) status_.last_error.clear();
    if (have_extent) status_.extent = extent;
    last_commit_ = Clock::now();
  } else {
    status_.write_errors += 1;
    status_.last_error = error;
  }
  (void) final;
  return ok && !read_failed;
}

// Keeps the cache near the vehicle: clean chunks far away go (the store has them); past the
// backlog bound, the dirty chunks farthest away are dropped and counted.
void MapKeeper::trimBacklog(const std::vector<Eigen::Vector2d>& at) {
  const auto layout = currentLayout();
  if (!layout) return;
  const TerrainLattice& l = layout->lattice;
  const double n = options_.chunk_cells * l.resolution;
  double half = 0.5 * mapper_.config().grid.size_m;
  std::lock_guard fleet(fleet_mutex_);
  const std::vector<VehicleRows> caches = everyCache();
  std::lock_guard lock(cache_.mutex());
  if (window_half_ > 0.0) half = window_half_;
  // The read-ahead's reach (prefetch) and a chunk: a chunk it reads stays while the vehicle is
  // near, one behind goes once no read-ahead from here would read it. Kept to half +
  // 3 · prefetch_margin_m + a chunk until the thirteenth session (160.6 m against the reach's
  // 90 m: ~2 MiB more at a U-turn, docs/benchmarks.md, thirteenth session, `heap`).
  const double keep = half + options_.prefetch_margin_m + n;
  auto distance = [&](const ChunkKey& k) {
    const double cx = l.corner.x() + (static_cast<double>(k.cx) + 0.5) * n;
    const double cy = l.corner.y() + (static_cast<double>(k.cy) + 0.5) * n;
    double nearest = std::numeric_limits<double>::infinity();
    for (const Eigen::Vector2d& p : at)
      nearest = std::min(nearest, std::max(std::abs(cx - p.x()), std::abs(cy - p.y())));
    return nearest;
  };
  struct Dirty {
    double distance;
    std::size_t cache;
    ChunkKey key;
  };
  std::vector<Dirty> dirty;
  for (std::size_t i = 0; i < caches.size(); ++i) {
    auto& chunks = caches[i].cache->chunks();
    for (auto it = chunks.begin(); it != chunks.end();) {
      const double d = distance(it->first);
      if (!it->second.dirty && d > keep) {
        it = chunks.erase(it);
        continue;
      }
      if (it->second.dirty) dirty.push_back({d, i, it->first});
      ++it;
    }
  }
  if (dirty.size() <= options_.max_backlog_chunks) return;
  std::sort(dirty.begin(), dirty.end(),
            [](const Dirty& a, const Dirty& b) { return a.distance > b.distance; });
  const std::size_t drop = dirty.size() - options_.max_backlog_chunks;
  for (std::size_t i = 0; i < drop; ++i) caches[dirty[i].cache].cache->chunks().erase(dirty[i].key);
  std::lock_guard s(status_mutex_);
  status_.chunks_dropped += drop;
}

bool MapKeeper::stop() {
  {
    std::lock_guard lock(wake_mutex_);
    if (stopped_) return true;
    stopping_ = true;
  }
  // Waits for a move under way (never under work_mutex_: the handler takes it). Afterwards the
  // octree moves alone, dropping what it cannot hold: the last checkpoint has it.
  mapper_.octree().setAnchorHandler(nullptr);
  mapper_.octree().setReachHandler(nullptr);
  wake_cv_.notify_all();
  if (thread_.joinable()) thread_.join();
  bool ok = false;
  for (int attempt = 0; attempt < 3 && !ok; ++attempt) ok = checkpoint(true);
  mapper_.setLink(nullptr);
  {
    std::lock_guard fleet(fleet_mutex_);
    for (const auto& link : fleet_) link->mapper().setLink(nullptr);
    fleet_.clear();
  }
  std::lock_guard lock(wake_mutex_);
  stopped_ = true;
  return ok;
}

void MapKeeper::onReset(bool all, const std::function<void()>& reset_live) {
  std::lock_guard work(work_mutex_);
  if (all) store_.clear();  // throws StoreError: then nothing is reset
  RegionsWrite regions(regions_mutex_, obstacle_version_);
  reset_live();
  loaded_regions_.clear();  // the live tree is empty now
  loaded_parts_.clear();
  forgetAllPresent();
  region_written_.clear();
  last_region_check_.clear();
  {
    std::lock_guard lock(cache_.mutex());
    window_placed_ = false;
    any_scan_ = false;
  }
  if (!all) return;
  taken_regions_.clear();
  stored_regions_.clear();
  {
    std::lock_guard lock(layout_mutex_);
    layout_.reset();
  }
  layout_written_ = false;
  {
    std::lock_guard fleet(fleet_mutex_);
    std::lock_guard lock(cache_.mutex());
    for (const VehicleRows& v : everyCache()) v.cache->chunks().clear();
    retired_.clear();
    cache_.storedKeys().clear();
  }
  read_cache_.clear();
  std::lock_guard lock(status_mutex_);
  status_.extent = StoreExtent{};
  status_.backlog_chunks = 0;
  status_.backlog_regions = 0;
  status_.regions_partly_back = 0;
}

KeeperStatus MapKeeper::status() const {
  std::lock_guard lock(status_mutex_);
  KeeperStatus s = status_;
  s.prior_cells = prior_cells_.load();
  s.prior_misses = prior_misses_.load();
  s.chunks_read = chunks_read_.load();
  if (s.checkpoints > 0)
    s.last_checkpoint_age_s = std::chrono::duration<double>(Clock::now() - last_commit_).count();
  return s;
}

// ---- readers ------------------------------------------------------------------------------------

namespace {

// Cells of the live window by lattice index.
bool liveCell(const TerrainView& view, const TerrainLattice& l, const CellIndex& i,
              TerrainCell& out) {
  const GridSnapshot& g = view.grid;
  if (!g.initialized) return false;
  const Eigen::Vector2d c = l.centre(i);
  int r = 0, col = 0;
  if (!g.cellOf(c.x(), c.y(), r, col)) return false;
  const std::size_t k = static_cast<std::size_t>(r) * g.cells + col;
  out = {g.height[k], g.confidence[k], g.observed.empty() ? 1.f : g.observed[k],
         g.obstacles.empty() ? 0.f : g.obstacles[k]};
  return true;
}

}  // namespace

bool MapKeeper::cellAt(double x, double y, TerrainCell& out, bool* from_live) {
  const auto view = mapper_.terrain();
  if (from_live) *from_live = false;
  int r = 0, c = 0;
  if (view->grid.initialized && view->grid.cellOf(x, y, r, c)) {
    const std::size_t k = static_cast<std::size_t>(r) * view->grid.cells + c;
    const GridSnapshot& g = view->grid;
    out = {g.height[k], g.confidence[k], g.observed.empty() ? 1.f : g.observed[k],
           g.obstacles.empty() ? 0.f : g.obstacles[k]};
    if (from_live) *from_live = true;
    return true;
  }
  const auto layout = currentLayout();
  if (!layout) return false;
  const TerrainLattice l = layout->lattice;
  const CellIndex i = l.cellOf(x, y);
  std::vector<ChunkKey> keys{cache_.keyOf(i)};
  bool found = false;
  mapChunks(keys, [&](const TerrainChunk& c, const std::vector<std::uint8_t>* known) {
    const std::size_t s = cache_.slotOf(i, c.key);
    if (known && !(*known)[s]) return;
    out = c.cells[s];
    found = true;
  });
  return found;
}

void MapKeeper::mapChunks(
    std::vector<ChunkKey>& keys,
    const std::function<void(const TerrainChunk&, const std::vector<std::uint8_t>*)>& use,
    bool* pending_rows) {
  // Rows not committed yet: a copy of every vehicle's dirty chunk of these keys (the rest of its
  // rows is what the store holds).
  struct Pending {
    std::string vehicle;
    CachedChunk chunk;
  };
  std::map<ChunkKey, std::vector<Pending>> pending;
  std::vector<ChunkKey> committed;
  std::set<ChunkKey> stored;  // of the pending keys, those the store holds a row of
  {
    TimedLock fleet(fleet_mutex_, "keeper_fleet");
    const std::vector<VehicleRows> caches = everyCache();
    TimedLock lock(cache_.mutex(), "keeper_cache");
    eachDirty(caches, keys, [&](const VehicleRows& v, const ChunkKey& k, const CachedChunk& c) {
      pending[k].push_back({v.vehicle, c});
      return true;
    });
    for (const ChunkKey& k : keys) {
      if (!cache_.storedKeys().count(k)) continue;
      if (pending.count(k)) {
        stored.insert(k);
      } else {
        committed.push_back(k);
      }
    }
  }
  if (!committed.empty()) {
    std::set<ChunkKey> delivered;
    try {
      storedChunks(committed, [&](const TerrainChunk& c) {
        delivered.insert(c.key);
        use(c, nullptr);
      });
    } catch (const StoreError&) {
      // The store unreachable: what the vehicles' caches hold of these keys (their own rows,
      // committed before), fused; anything else fails the read.
      std::map<ChunkKey, std::vector<Pending>> held;
      {
        std::lock_guard fleet(fleet_mutex_);
        const std::vector<VehicleRows> caches = everyCache();
        std::lock_guard lock(cache_.mutex());
        for (const ChunkKey& k : committed) {
          if (delivered.count(k)) continue;
          for (const VehicleRows& v : caches)
            if (const CachedChunk* c = v.cache->find(k); c && c->loaded)
              held[k].push_back({v.vehicle, *c});
          if (!held.count(k)) throw;
        }
      }
      for (auto& [k, mine] : held) pending[k] = std::move(mine);
    }
  }
  if (pending_rows) *pending_rows = !pending.empty();
  const std::size_t n = static_cast<std::size_t>(cache_.chunkCells()) * cache_.chunkCells();
  for (auto& [k, mine] : pending) {
    std::vector<WriterChunk> rows;
    try {
      if (stored.count(k)) {
        SleepSection io("store_read");
        rows = store_.chunkRows(k);
      }
    } catch (const StoreError&) {
      // The store unreachable: the rows in memory alone (other vehicles' rows unknown until it
      // is back), so a place the window left during an outage is still answered.
      rows.clear();
    }
    // Only rows in memory: the cells some vehicle's cache knows (as the store would after the
    // commit: the rest of the chunk is unknown, not zero height).
    std::vector<std::uint8_t> known;
    const bool memory_only = rows.empty();
    if (memory_only) known.assign(n, 0);
    for (Pending& p : mine) {
      const std::string name = store_.rowName(p.vehicle);
      auto row = std::find_if(rows.begin(), rows.end(),
                              [&](const WriterChunk& w) { return w.writer == name; });
      if (row == rows.end()) {
        rows.push_back({name, TerrainChunk{k, 0.0, std::vector<TerrainCell>(n), p.vehicle}});
        row = rows.end() - 1;
      }
      TerrainChunk& own = row->chunk;
      if (own.cells.size() != n) own.cells.assign(n, TerrainCell{});
      const CachedChunk& c = p.chunk;
      for (std::size_t i = 0; i < n && i < c.cells.size(); ++i) {
        // Loaded: the cache holds the whole row. Else its cells over the stored row, by
        // ChunkCache::merge's rule (an observed stored cell is not replaced by an unobserved one).
        const bool take =
            c.loaded ||
            (c.have[i] && !(own.cells[i].observed > 0.f && !(c.cells[i].observed > 0.f)));
        if (take) own.cells[i] = c.cells[i];
        if (memory_only && c.have[i]) known[i] = 1;
      }
      own.updated_s = std::max(own.updated_s, c.updated_s);
    }
    if (rows.size() == 1) {
      use(rows.front().chunk, memory_only ? &known : nullptr);
    } else {
      use(fuseWriterChunks(std::move(rows)), memory_only ? &known : nullptr);
    }
  }
}

std::shared_ptr<const TerrainChunk> MapKeeper::storedChunk(const ChunkKey& k) {
  if (auto held = read_cache_.find(k)) return held;
  const std::uint64_t generation = read_cache_.generation();
  std::optional<TerrainChunk> stored;
  {
    SleepSection io("store_read");
    stored = store_.chunk(k);
  }
  if (!stored) return nullptr;
  auto chunk = std::make_shared<TerrainChunk>(std::move(*stored));
  read_cache_.insert(chunk, generation);
  return chunk;
}

void MapKeeper::storedChunks(std::vector<ChunkKey>& keys,
                             const std::function<void(const TerrainChunk&)>& use) {
  std::sort(keys.begin(), keys.end());
  std::vector<ChunkKey> missing;
  for (const ChunkKey& k : keys) {
    if (const auto held = read_cache_.find(k)) {
      use(*held);
    } else {
      missing.push_back(k);
    }
  }
  if (missing.empty()) return;
  ChunkKey lo = missing.front(), hi = missing.front();
  for (const ChunkKey& k : missing) {
    lo = {std::min(lo.cx, k.cx), std::min(lo.cy, k.cy)};
    hi = {std::max(hi.cx, k.cx), std::max(hi.cy, k.cy)};
  }
  const std::uint64_t generation = read_cache_.generation();
  const double box =
      static_cast<double>(hi.cx - lo.cx + 1) * static_cast<double>(hi.cy - lo.cy + 1);
  // One query for the box when most of it is wanted (one statement, one pass over the index),
  // else one per chunk.
  if (static_cast<double>(missing.size()) * 2.0 >= box) {
    std::vector<TerrainChunk> read;
    {
      SleepSection io("store_read");
      read = store_.chunks(lo, hi);
    }
    for (TerrainChunk& c : read) {
      if (!std::binary_search(missing.begin(), missing.end(), c.key)) continue;
      auto chunk = std::make_shared<TerrainChunk>(std::move(c));
      use(*chunk);
      read_cache_.insert(std::move(chunk), generation);
    }
  } else {
    for (const ChunkKey& k : missing)
      if (auto c = [&] {
            SleepSection io("store_read");
            return store_.chunk(k);
          }()) {
        auto chunk = std::make_shared<TerrainChunk>(std::move(*c));
        use(*chunk);
        read_cache_.insert(std::move(chunk), generation);
      }
  }
}

TerrainRaster MapKeeper::raster(double min_x, double min_y, double max_x, double max_y,
                                std::size_t max_cells) {
  TerrainRaster out;
  const auto view = mapper_.terrain();
  const auto layout = currentLayout();
  if (layout) {
    out.lattice = layout->lattice;
  } else if (view->grid.initialized) {
    out.lattice = view->lattice;
  } else {
    return out;
  }
  const TerrainLattice& l = out.lattice;
  const CellIndex lo = l.cellOf(min_x, min_y), hi = l.cellOf(max_x, max_y);
  const double columns = static_cast<double>(hi.ix - lo.ix + 1);
  const double rows = static_cast<double>(hi.iy - lo.iy + 1);
  if (!(columns > 0 && rows > 0)) return out;
  if (columns * rows > static_cast<double>(max_cells))
    throw std::length_error("the box holds " +
                            std::to_string(static_cast<long long>(columns * rows)) +
                            " cells, more than " + std::to_string(max_cells));
  out.ix0 = lo.ix;
  out.iy1 = hi.iy;
  out.columns = static_cast<int>(columns);
  out.rows = static_cast<int>(rows);
  const std::size_t total = static_cast<std::size_t>(out.columns) * out.rows;
  out.cells.assign(total, TerrainCell{});
  out.known.assign(total, 0);
  std::vector<std::uint8_t> have(total, 0);
  for (int row = 0; row < out.rows; ++row)
    for (int col = 0; col < out.columns; ++col) {
      const std::size_t k = static_cast<std::size_t>(row) * out.columns + col;
      have[k] = liveCell(*view, l, {out.ix0 + col, out.iy1 - row}, out.cells[k]);
    }
  if (!layout) {
    for (std::size_t k = 0; k < total; ++k) out.known[k] = have[k] && knownCell(out.cells[k]);
    return out;
  }
  const ChunkKey klo = cache_.keyOf(lo), khi = cache_.keyOf(hi);
  const int n = cache_.chunkCells();
  auto fill = [&](const ChunkKey& key, const std::vector<TerrainCell>& cells,
                  const std::vector<std::uint8_t>* known_here) {
    const std::int64_t x0 = std::max(key.cx * n, lo.ix), x1 = std::min(key.cx * n + n - 1, hi.ix);
    const std::int64_t y0 = std::max(key.cy * n, lo.iy), y1 = std::min(key.cy * n + n - 1, hi.iy);
    for (std::int64_t ix = x0; ix <= x1; ++ix)
      for (std::int64_t iy = y0; iy <= y1; ++iy) {
        const std::size_t k = static_cast<std::size_t>(out.iy1 - iy) * out.columns +
                              static_cast<std::size_t>(ix - out.ix0);
        if (have[k]) continue;
        const std::size_t s = cache_.slotOf({ix, iy}, key);
        if (known_here && !(*known_here)[s]) continue;
        out.cells[k] = cells[s];
        have[k] = 1;
      }
  };
  // Chunks some row may hold: every key of the box, or for a huge box over a small map the keys
  // that exist.
  std::vector<ChunkKey> wanted;
  {
    TimedLock fleet(fleet_mutex_, "keeper_fleet");
    const std::vector<VehicleRows> caches = everyCache();
    TimedLock lock(cache_.mutex(), "keeper_cache");
    std::size_t held = cache_.storedKeys().size();
    for (const VehicleRows& v : caches) held += v.cache->chunks().size();
    const double box_chunks =
        static_cast<double>(khi.cx - klo.cx + 1) * static_cast<double>(khi.cy - klo.cy + 1);
    auto inBox = [&](const ChunkKey& k) {
      return k.cx >= klo.cx && k.cx <= khi.cx && k.cy >= klo.cy && k.cy <= khi.cy;
    };
    if (box_chunks <= 4.0 * static_cast<double>(held)) {
      for (std::int64_t cx = klo.cx; cx <= khi.cx; ++cx)
        for (std::int64_t cy = klo.cy; cy <= khi.cy; ++cy) wanted.push_back({cx, cy});
    } else {
      std::set<ChunkKey> keys;
      for (const VehicleRows& v : caches)
        for (const auto& [k, c] : v.cache->chunks())
          if (c.dirty && inBox(k)) keys.insert(k);
      for (const ChunkKey& k : cache_.storedKeys())
        if (inBox(k)) keys.insert(k);
      wanted.assign(keys.begin(), keys.end());
    }
  }
  mapChunks(wanted, [&](const TerrainChunk& c, const std::vector<std::uint8_t>* known) {
    fill(c.key, c.cells, known);
  });
  for (std::size_t k = 0; k < total; ++k) out.known[k] = have[k] && knownCell(out.cells[k]);
  return out;
}

// The lattice cells under a sampled square's pixel centres. A pixel centre's x depends on its row
// alone and its y on its column alone (GridSnapshot::cellCentre), so the cell of pixel (r, c) is
// (ix[r], iy[c]): two look-ups of `size` each instead of one per pixel (same arithmetic). The
// cells are monotone in r and in c, so each chunk covers one run of rows times one run of
// columns: the square's chunks are the products of those runs (8 x 8 for a native-zoom tile).
struct MapKeeper::SampledFootprint {
  struct Run {
    std::int64_t chunk;  // cx for row runs, cy for column runs
    int begin, end;      // [begin, end) of the rows or columns
  };
  std::vector<std::int64_t> ix, iy;
  bool near_live = false;  // some pixel may lie in the live window
  std::vector<ChunkKey> keys;
  std::vector<std::pair<const Run*, const Run*>> blocks;  // of keys[i]
  std::vector<Run> rows, columns;
};

MapKeeper::SampledFootprint MapKeeper::footprint(const TerrainView& live, const TerrainLattice& l,
                                                 double west, double north, double pixel,
                                                 int size) const {
  SampledFootprint f;
  GridSnapshot g;
  g.cells = size;
  g.resolution = pixel;
  g.position = {west + 0.5 * size * pixel, north - 0.5 * size * pixel};
  f.ix.resize(static_cast<std::size_t>(size));
  f.iy.resize(static_cast<std::size_t>(size));
  for (int i = 0; i < size; ++i) {
    f.ix[static_cast<std::size_t>(i)] = l.cellOf(g.cellCentre(i, 0).x(), 0.0).ix;
    f.iy[static_cast<std::size_t>(i)] = l.cellOf(0.0, g.cellCentre(0, i).y()).iy;
  }
  // A square away from the live window (a place behind the vehicle) has no pixel in it. A
  // pixel's lattice cell centre lies within one cell of the square's box.
  if (live.grid.initialized) {
    const GridSnapshot& lg = live.grid;
    const double half = 0.5 * lg.length(), m = l.resolution;
    const double east = west + size * pixel, south = north - size * pixel;
    f.near_live = west - m <= lg.position.x() + half && east + m >= lg.position.x() - half &&
                  south - m <= lg.position.y() + half && north + m >= lg.position.y() - half;
  }
  const int n = cache_.chunkCells();
  auto runsOf = [&](const std::vector<std::int64_t>& cells,
                    std::vector<SampledFootprint::Run>& runs) {
    for (int i = 0; i < size; ++i) {
      const std::int64_t chunk = floorDiv(cells[static_cast<std::size_t>(i)], n);
      if (runs.empty() || runs.back().chunk != chunk) {
        runs.push_back({chunk, i, i + 1});
      } else {
        runs.back().end = i + 1;
      }
    }
  };
  runsOf(f.ix, f.rows);
  runsOf(f.iy, f.columns);
  for (const SampledFootprint::Run& rr : f.rows)
    for (const SampledFootprint::Run& cr : f.columns) {
      f.keys.push_back({rr.chunk, cr.chunk});
      f.blocks.emplace_back(&rr, &cr);
    }
  return f;
}

bool MapKeeper::anyPending(const std::vector<ChunkKey>& keys) {
  TimedLock fleet(fleet_mutex_, "keeper_fleet");
  const std::vector<VehicleRows> caches = everyCache();
  TimedLock lock(cache_.mutex(), "keeper_cache");
  return !eachDirty(caches, keys, [](const VehicleRows&, const ChunkKey&, const CachedChunk&) {
    return false;  // one is enough
  });
}

std::optional<std::uint64_t> MapKeeper::storeOnlyGeneration(double west, double north, double pixel,
                                                            int size, std::uint64_t* scans) {
  const auto view = mapper_.terrain();
  if (scans) *scans = view->grid.scan_count;
  const auto layout = currentLayout();
  if (!layout) return std::nullopt;
  const SampledFootprint f = footprint(*view, layout->lattice, west, north, pixel, size);
  if (f.near_live) return std::nullopt;
  // Taken before the rows pending are looked at: a commit of the square's rows after it changes
  // the square's generation, so a stale answer is never matched.
  const std::uint64_t generation = read_cache_.lastWriteOf(f.keys);
  if (anyPending(f.keys)) return std::nullopt;
  return generation;
}

std::shared_ptr<const TerrainView> MapKeeper::sampledView(double west, double north, double pixel,
                                                          int size, SampledSource* source) {
  if (source) *source = {};
  const auto view = mapper_.terrain();
  const auto layout = currentLayout();
  TerrainLattice l;
  if (layout) {
    l = layout->lattice;
  } else if (view->grid.initialized) {
    l = view->lattice;
  } else {
    return nullptr;
  }
  // Every field is set here; the kept vectors keep their capacity (assign reuses it).
  const std::shared_ptr<SampledScratch> scratch =
      size <= kKeptScratchSize ? sampled_scratch_.take() : std::make_shared<SampledScratch>();
  const std::shared_ptr<TerrainView> out(scratch, &scratch->view);
  out->map_extent.reset();
  GridSnapshot& g = out->grid;
  g.cells = size;
  g.resolution = pixel;
  g.position = {west + 0.5 * size * pixel, north - 0.5 * size * pixel};
  g.initialized = true;
  g.scan_count = view->grid.scan_count;
  out->lattice = l;
  const std::size_t total = static_cast<std::size_t>(size) * size;
  g.height.assign(total, 0.f);
  g.confidence.assign(total, 0.f);
  g.obstacles.assign(total, 0.f);
  g.observed.assign(total, 0.f);
  const SampledFootprint f = footprint(*view, l, west, north, pixel, size);
  // Before any read of the square's chunks: a commit of one of them after this changes the
  // square's generation (see SampledSource).
  const std::uint64_t generation = read_cache_.lastWriteOf(f.keys);
  const std::vector<std::int64_t>&ix = f.ix, &iy = f.iy;
  std::vector<std::uint8_t>& have = scratch->have;
  have.assign(total, 0);
  for (int r = 0; f.near_live && r < size; ++r)
    for (int c = 0; c < size; ++c) {
      const std::size_t k = static_cast<std::size_t>(r) * size + c;
      TerrainCell cell;
      if (liveCell(*view, l, {ix[static_cast<std::size_t>(r)], iy[static_cast<std::size_t>(c)]},
                   cell)) {
        g.height[k] = cell.height;
        g.confidence[k] = cell.confidence;
        g.observed[k] = cell.observed;
        g.obstacles[k] = cell.obstacles;
        have[k] = 1;
      }
    }
  if (!layout) return out;
  const int n = cache_.chunkCells();
  std::unordered_map<ChunkKey, std::size_t, ChunkKeyHash> block_of;
  for (std::size_t i = 0; i < f.keys.size(); ++i) block_of.emplace(f.keys[i], i);
  std::vector<ChunkKey> keys = f.keys;
  bool pending = false;
  const Clock::time_point read_start = Clock::now();
  Clock::duration filling{};
  mapChunks(
      keys,
      [&](const TerrainChunk& chunk, const std::vector<std::uint8_t>* known_here) {
        const Clock::time_point fill_start = Clock::now();
        const auto [rr, cr] = f.blocks[block_of.at(chunk.key)];
        const std::vector<TerrainCell>& cells = chunk.cells;
        // Away from the live window every pixel of the block is still to fill; with one column
        // per cell (a native-zoom tile) a row's cells lie side by side in the chunk, iy falling
        // as the columns run south: the row is one run of cells into the four layers
        // (copyCellRowBackwards), not a test and four copies per pixel (a far tile's fill was
        // 12 % of its CPU).
        const int c0 = cr->begin, width = cr->end - cr->begin;
        bool side_by_side = !f.near_live && !known_here;
        for (int c = c0 + 1; side_by_side && c < cr->end; ++c)
          side_by_side = iy[static_cast<std::size_t>(c)] == iy[static_cast<std::size_t>(c - 1)] - 1;
        for (int r = rr->begin; r < rr->end; ++r) {
          // ChunkCache::slotOf: (ix - cx n) n + (iy - cy n).
          const std::size_t base =
              static_cast<std::size_t>(ix[static_cast<std::size_t>(r)] - chunk.key.cx * n) * n;
          if (side_by_side) {
            const std::size_t k = static_cast<std::size_t>(r) * size + c0;
            const std::size_t s = base + static_cast<std::size_t>(iy[static_cast<std::size_t>(c0)] -
                                                                  chunk.key.cy * n);
            copyCellRowBackwards(cells.data() + s, width, g.height.data() + k,
                                 g.confidence.data() + k, g.observed.data() + k,
                                 g.obstacles.data() + k);
            std::memset(have.data() + k, 1, static_cast<std::size_t>(width));
            continue;
          }
          for (int c = cr->begin; c < cr->end; ++c) {
            const std::size_t k = static_cast<std::size_t>(r) * size + c;
            if (have[k]) continue;
            const std::size_t s =
                base + static_cast<std::size_t>(iy[static_cast<std::size_t>(c)] - chunk.key.cy * n);
            if (known_here && !(*known_here)[s]) continue;
            const TerrainCell& cell = cells[s];
            g.height[k] = cell.height;
            g.confidence[k] = cell.confidence;
            g.observed[k] = cell.observed;
            g.obstacles[k] = cell.obstacles;
            have[k] = 1;
          }
        }
        filling += Clock::now() - fill_start;
      },
      &pending);
  if (source)
    *source = {
        !f.near_live && !pending, generation,
        std::chrono::duration<double, std::milli>(Clock::now() - read_start - filling).count()};
  return out;
}

std::optional<MapBounds> MapKeeper::bounds() {
  std::optional<MapBounds> b;
  auto add = [&](double w, double s, double e, double n) {
    if (!b) {
      b = MapBounds{w, s, e, n};
      return;
    }
    b->west = std::min(b->west, w);
    b->south = std::min(b->south, s);
    b->east = std::max(b->east, e);
    b->north = std::max(b->north, n);
  };
  const auto view = mapper_.terrain();
  const GridSnapshot& g = view->grid;
  if (g.initialized) {
    const double half = 0.5 * g.length();
    add(g.position.x() - half, g.position.y() - half, g.position.x() + half, g.position.y() + half);
  }
  const auto layout = currentLayout();
  if (!layout) return b;
  const TerrainLattice& l = layout->lattice;
  const double m = options_.chunk_cells * l.resolution;
  auto addChunk = [&](const ChunkKey& lo, const ChunkKey& hi) {
    add(l.corner.x() + static_cast<double>(lo.cx) * m,
        l.corner.y() + static_cast<double>(lo.cy) * m,
        l.corner.x() + static_cast<double>(hi.cx + 1) * m,
        l.corner.y() + static_cast<double>(hi.cy + 1) * m);
  };
  {
    std::lock_guard fleet(fleet_mutex_);
    const std::vector<VehicleRows> caches = everyCache();
    std::lock_guard lock(cache_.mutex());
    for (const VehicleRows& v : caches)
      for (const auto& [k, c] : v.cache->chunks())
        if (c.dirty) addChunk(k, k);  // the rest is in the store's extent
  }
  const StoreExtent e = status().extent;
  if (e.chunks > 0) addChunk(e.chunk_min, e.chunk_max);
  return b;
}

namespace {
// Whether region k's square (side s) meets the box's x-y extent.
bool regionInBox(const RegionKey& k, double s, const Eigen::Vector3d& min,
                 const Eigen::Vector3d& max) {
  const double x0 = static_cast<double>(k.rx) * s, y0 = static_cast<double>(k.ry) * s;
  return x0 <= max.x() && x0 + s >= min.x() && y0 <= max.y() && y0 + s >= min.y();
}
}  // namespace

std::vector<RegionKey> MapKeeper::boxRegionKeys(const Eigen::Vector3d& min,
                                                const Eigen::Vector3d& max, std::size_t max_reads) {
  const double s = options_.region_size_m;
  // Stored regions the live tree has not merged, and taken ones (the live tree has the rest).
  // A box over more stored regions than one file holds is refused before any is read (on a
  // long drive a whole-map ask otherwise reads every region first).
  std::vector<RegionKey> keys;
  RegionSpan keyed;
  for (const RegionKey& k : stored_regions_)
    if (regionInBox(k, s, min, max) && !taken_regions_.count(k) && !loaded_regions_.count(k)) {
      keys.push_back(k);
      keyed.add(k.rx, k.ry);
    }
  for (const auto& [k, r] : taken_regions_)
    if (regionInBox(k, s, min, max)) keyed.add(k.rx, k.ry);
  octreeFileShift(keyed, s, mapper_.config().octree.resolution_m);  // std::length_error
  if (keys.size() > max_reads)
    throw std::length_error("the box touches " + std::to_string(keys.size()) +
                            " stored obstacle regions, more than the " + std::to_string(max_reads) +
                            " one answer reads; ask for a smaller box");
  return keys;
}

std::vector<ObstacleRegion> MapKeeper::boxRegions(const Eigen::Vector3d& min,
                                                  const Eigen::Vector3d& max, RegionSpan& span,
                                                  bool& live, std::size_t max_reads) {
  const double s = options_.region_size_m;
  auto inBox = [&](const RegionKey& k) { return regionInBox(k, s, min, max); };
  const std::vector<RegionKey> keys = boxRegionKeys(min, max, max_reads);
  std::vector<ObstacleRegion> stored;
  for (const RegionKey& k : keys) {
    SleepSection io("store_read");
    if (auto r = store_.region(k)) stored.push_back(std::move(*r));
  }
  for (const auto& [k, r] : taken_regions_)
    if (inBox(k)) stored.push_back(r);
  // The span of what holds leaves (a stored region cleared, its deletion not yet committed, is
  // empty).
  for (const ObstacleRegion& r : stored)
    if (!r.octree.empty()) span.add(r.key.rx, r.key.ry);
  // A place no live leaf can be in (a far /terrain/height's occupancy): neither the live
  // regions nor the box's leaves are read, so the tree's lock is not waited for.
  live = mapper_.octree().liveMayMeet(min, max);
  if (live)
    for (const auto& [rx, ry] : mapper_.octree().liveRegions(s))
      if (inBox({rx, ry})) span.add(rx, ry);
  return stored;
}

namespace {
std::vector<ObstacleOctree::StoredRegion> regionRefs(const std::vector<ObstacleRegion>& stored) {
  std::vector<ObstacleOctree::StoredRegion> refs;
  for (const ObstacleRegion& r : stored)
    if (!r.octree.empty()) refs.push_back({r.key.rx, r.key.ry, &r.octree});  // empty: cleared
  return refs;
}
}  // namespace

std::string MapKeeper::octreeFile(bool full, const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                  Eigen::Vector3d& origin) {
  std::string file;
  writeOctreeFile(full, min, max, origin,
                  [&](const char* bytes, std::size_t n) { file.append(bytes, n); });
  return file;
}

void MapKeeper::writeOctreeFile(bool full, const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                Eigen::Vector3d& origin,
                                const std::function<void(const char*, std::size_t)>& out) {
  const double s = options_.region_size_m;
  // The regions lock (not work_mutex_: a reader does not wait for a checkpoint's write; measured:
  // /terrain/height far behind the vehicle, whose occupancy reads this, waited up to 1.2 s at p95
  // under ingest), for the keys, then for each region's turn only: a region moves between the
  // live tree and the store under it, so at its turn each region is found where it is (in the
  // live tree, a taken copy or the store, or both while it moves, the live voxels winning), and a
  // checkpoint or a far read waits for one region's turn, not for the whole map's file.
  ObstacleOctree::MapFileRegions regions;
  bool live = false;
  {
    TimedLock lock(regions_mutex_, "keeper_regions");
    for (const RegionKey& k : boxRegionKeys(min, max, SIZE_MAX))
      regions.keys.emplace_back(k.rx, k.ry);
    for (const auto& [k, r] : taken_regions_)
      if (regionInBox(k, s, min, max)) regions.keys.emplace_back(k.rx, k.ry);
    // A place no live leaf can be in (a far /terrain/height's occupancy): the tree's lock is not
    // waited for.
    live = mapper_.octree().liveMayMeet(min, max);
  }
  regions.turn = [this](const std::function<void()>& turn) {
    TimedLock lock(regions_mutex_, "keeper_regions");
    turn();
  };
  // Under the lock (the turn): a taken copy; nothing when the live tree holds the region whole
  // (loaded back, perhaps since the keys were listed: its live leaves are read then); else the
  // store's row, read now and let go after the region's turn.
  regions.read = [this](std::int64_t rx, std::int64_t ry, bool& live_too) -> std::string {
    const RegionKey k{rx, ry};
    if (const auto t = taken_regions_.find(k); t != taken_regions_.end()) return t->second.octree;
    if (loaded_regions_.count(k)) {
      live_too = true;
      return {};
    }
    if (!stored_regions_.count(k)) return {};
    SleepSection io("store_read");
    std::optional<ObstacleRegion> r = store_.region(k);
    return r ? std::move(r->octree) : std::string();
  };
  const auto [shift_x, shift_y] =
      mapper_.octree().writeMapFile(regions, s, min, max, full, live, nullptr, out);
  origin = {static_cast<double>(shift_x) * s, static_cast<double>(shift_y) * s, 0.0};
}

std::vector<float> MapKeeper::octreeVoxels(const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                           std::size_t max_voxels) {
  TimedLock regions(regions_mutex_, "keeper_regions");  // as octreeFile
  RegionSpan span;
  bool live = false;
  const std::vector<ObstacleRegion> stored = boxRegions(min, max, span, live, kMaxVoxelRegions);
  octreeFileShift(span, options_.region_size_m, mapper_.config().octree.resolution_m);
  return mapper_.octree().mapVoxels(regionRefs(stored), options_.region_size_m, min, max,
                                    max_voxels, live);
}

}  // namespace terragrid::store
