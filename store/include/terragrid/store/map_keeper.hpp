#pragma once
// MapKeeper: keeps the live map (TerrainMapper) and a MapStore in step, on a thread of its own,
// so that no scan's labels wait for storage (ARCHITECTURE "Data flow", step 5).
//
// Terrain (the MapLink calls come on the ingest thread and never wait for I/O):
// - cells that leave the window go into the ChunkCache at once (dirty);
// - every checkpoint_interval_s the thread writes, in one transaction, every dirty chunk and
//   every chunk under the live window (the newest published window, cells the vehicle has
//   driven out of since excluded: their departure values are newer), plus the obstacle regions;
// - chunks within window/2 + prefetch_margin_m of the vehicle are read ahead into the cache; a
//   cell entering the window whose chunk is in the cache starts from its stored height and
//   confidence. A chunk not read in time (the vehicle outran the prefetch, or the store failed)
//   leaves its cells to start from the base plane, as without a store, and counts as a
//   prior miss; only the first placement of a window (start, reset) reads its chunks at once.
// Obstacles: the live octree keeps the regions within keep_radius_m (its own radius trim is off);
// a region wholly farther away is taken out of the tree and written, and a stored region coming
// back within the radius is loaded back (filling only voxels the live tree does not know). The
// live tree's origin follows the vehicles (ObstacleOctree "Anchor"): the keeper is its anchor
// handler, so what a move leaves outside the tree's key range becomes taken regions, written at
// the next checkpoint; a region outside the key range is never loaded (it stays stored or taken).
//
// One row per vehicle: every vehicle (of this server and of any other) keeps its own row of each
// chunk, and its window warm-starts from that row only, so what a vehicle writes depends on its
// own scans alone, never on how its stream interleaves with other vehicles' or when anyone
// committed; readers fuse the rows (writer_fusion.hpp), the rows not committed yet included.
// The cost: a vehicle entering a place only another vehicle mapped starts from its base plane
// there (docs/architecture.md, "One row per vehicle").
// A shared store (several servers, PostgreSQL): after every checkpoint the keeper re-lists the
// stored chunk and region keys and drops the readers' decoded copies, so readers see other
// servers' commits within one checkpoint interval of their commit (counted in refreshes).
// Regions already merged into the live tree are not re-merged.
//
// Faults: a failed write (full disk, I/O error) changes nothing stored; the data stays in memory
// (dirty chunks, taken regions), labelling goes on, the error shows in status(), and the next
// interval retries. Past max_backlog_chunks dirty chunks the ones farthest from the vehicle are
// dropped (counted in chunks_dropped).
//
// Fleet: the keeper's own MapLink is the first (default) vehicle's; further vehicles on the same
// server get a link each (attach()) with a chunk cache of their own (their own rows); they share
// the store and the octree: every checkpoint writes every vehicle's window into its own rows,
// each vehicle's own rows are read ahead around it, and an obstacle region leaves the live tree
// only when it is beyond keep_radius_m of every vehicle. A vehicle detached (idle, reset) leaves
// its cache behind until its rows are committed; attached again by the same ID, it takes it back.
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "terragrid/map_link.hpp"
#include "terragrid/octree_file_origin.hpp"
#include "terragrid/scratch_pool.hpp"
#include "terragrid/store/chunk_cache.hpp"
#include "terragrid/store/chunk_read_cache.hpp"
#include "terragrid/store/map_store.hpp"
#include "terragrid/terrain_mapper.hpp"

namespace terragrid::store {

struct KeeperOptions {
  int chunk_cells = 32;
  double region_size_m = 51.2;
  double checkpoint_interval_s = 5.0;
  double prefetch_margin_m = 30.0;
  std::size_t max_backlog_chunks = 65536;
  // Decoded chunks kept for readers far from the vehicle (16 KiB each at 32 cells: 16 MiB).
  std::size_t read_cache_chunks = 1024;
  // Nice steps the keeper's thread runs below its creator (store.keeper_nice).
  int keeper_nice = 0;
};

struct KeeperStatus {
  std::string location;
  std::uint64_t checkpoints = 0;
  std::uint64_t chunks_written = 0;
  std::uint64_t regions_written = 0;
  std::uint64_t regions_loaded = 0;
  std::size_t regions_partly_back = 0;  // stored regions with only some parts in the live tree
  std::uint64_t late_region_loads = 0;  // updates that waited for the worker to load regions
  std::uint64_t write_errors = 0;
  std::uint64_t read_errors = 0;
  std::uint64_t chunks_dropped = 0;
  std::uint64_t refreshes = 0;      // shared store: re-listings of the keys (readers read anew)
  std::size_t backlog_chunks = 0;   // dirty chunks not yet committed
  std::size_t backlog_regions = 0;  // regions taken out of the tree, not yet committed
  std::size_t cached_chunks = 0;
  std::uint64_t prior_cells = 0;   // entering cells that took a stored value
  std::uint64_t prior_misses = 0;  // entering cells whose stored chunk was not ready
  std::uint64_t chunks_read = 0;   // stored rows read into a vehicle's cache (ahead, partial)
  std::int64_t last_checkpoint_scan = -1;  // the newest scan the last commit covers
  double last_checkpoint_ms = 0.0;
  double last_checkpoint_age_s = -1.0;  // seconds since the last commit (−1: none yet)
  std::string last_error;               // empty after a successful commit
  StoreExtent extent;                   // after the last commit
};

// Cells of a box on the lattice, north up: row 0 is the northernmost row of cells.
struct TerrainRaster {
  TerrainLattice lattice;
  std::int64_t ix0 = 0;  // lattice column of raster column 0 (west)
  std::int64_t iy1 = 0;  // lattice row of raster row 0 (north)
  int columns = 0, rows = 0;
  std::vector<TerrainCell> cells;   // rows × columns
  std::vector<std::uint8_t> known;  // 1 where observed and confident (as tiles show it)
  double west() const { return lattice.corner.x() + static_cast<double>(ix0) * lattice.resolution; }
  double north() const {
    return lattice.corner.y() + static_cast<double>(iy1 + 1) * lattice.resolution;
  }
};

// The metric extent of everything known (live window ∪ store), map frame.
struct MapBounds {
  double west = 0, south = 0, east = 0, north = 0;
};

// Where a sampled view came from. `store_only`: no pixel from the live window and no vehicle's
// rows pending (not committed) for its chunks, so the view is a function of the committed store
// alone, the same for as long as the square's read generation stays `generation` (a commit that
// writes one of its chunks, refresh from other servers, clear or reset changes it; a commit of
// chunks elsewhere does not: ChunkReadCache::lastWriteOf). A reader may keep what it made of
// such a view (an encoded tile) and reuse it while storeOnlyGeneration() answers the same
// generation. `read_ms`: the view's time in finding, reading and decoding its chunk rows
// (the fill of its pixels from them left out), for the tile's Server-Timing.
struct SampledSource {
  bool store_only = false;
  std::uint64_t generation = 0;
  double read_ms = 0.0;
};

class MapKeeper final : public MapLink {
 public:
  // Adopts the store's layout (fixing the mapper's lattice) or, on an empty store, the mapper's
  // first window's; attaches itself to the mapper and starts its thread. Throws StoreError when
  // the stored layout disagrees with the configuration (naming both).
  MapKeeper(MapStore& store, TerrainMapper& mapper, const KeeperOptions& options);
  ~MapKeeper() override;

  // MapLink (ingest thread).
  void windowPlaced(double x, double y, double half_size_m) override;
  std::optional<TerrainLattice> claimLattice(const TerrainLattice& proposed) override;
  bool storedCell(const CellIndex& index, TerrainCell& out) override;
  void storedCells(const std::vector<CellIndex>& cells, std::vector<TerrainCell>& out,
                   std::vector<std::uint8_t>& found) override;
  void cellsLeft(std::vector<DepartedCell>& cells, std::uint64_t scan,
                 const Eigen::Vector2d& window_position) override;
  void scanPublished(std::uint64_t scan, const Eigen::Vector3d& vehicle) override;

  // Writes the live map now and waits for the commit; false (error in status()) when it failed.
  bool checkpointNow();
  // Stops the thread and writes everything (up to 3 attempts); false if the last one failed.
  bool stop();
  // POST /map/reset (ingest thread, between scans): runs `reset_live` (which empties the live
  // window and octree) with no checkpoint in between; `all` also wipes the store and the cache.
  void onReset(bool all, const std::function<void()>& reset_live);

  // Fleet (ingest thread, between scans). attach(): `mapper` (another vehicle, sharing the first
  // vehicle's octree) gets a link of its own, and the store's lattice when there is one. detach():
  // with `keep_window` its live window goes into the cache first (dirty: the next checkpoint
  // writes it), then the vehicle is forgotten and its mapper has no link.
  // `vehicle`: its ID, which names its rows in the store (never "", the default vehicle's).
  // Returns the link given to the mapper (it lives until detach()).
  MapLink& attach(TerrainMapper& mapper, const std::string& vehicle);
  void detach(TerrainMapper& mapper, bool keep_window);

  // POST /octree/clear (any thread): the box is cleared in the whole obstacle map, not only in
  // the live tree (stored regions of the box are cleared where they lie, as taken regions that
  // the next checkpoint writes); a region left empty is deleted from the store at the next
  // checkpoint, so it does not come back after a restart.
  // The number of leaves deleted. Throws StoreError when a region cannot be read.
  std::size_t clearObstacles(const Eigen::Vector3d& min, const Eigen::Vector3d& max);

  KeeperStatus status() const;
  MapStore& store() { return store_; }
  const KeeperOptions& options() const { return options_; }

  // ---- readers (any thread): the live window first, then the cache, then the store ----------
  // The cell at a map position; false when nothing is known there.
  bool cellAt(double x, double y, TerrainCell& out, bool* from_live = nullptr);
  // The cells of a box (map metres, inclusive of every cell it touches); throws
  // std::length_error past max_cells.
  TerrainRaster raster(double min_x, double min_y, double max_x, double max_y,
                       std::size_t max_cells);
  // A square window of size × size cells of `pixel` metres whose cells are sampled from the map
  // at their centres (for tiles: pass the tile's pixel grid). Null before any lattice exists.
  // `source` (optional): whether the view is the committed store's alone (see SampledSource).
  std::shared_ptr<const TerrainView> sampledView(double west, double north, double pixel, int size,
                                                 SampledSource* source = nullptr);
  // The square's read generation when a sampledView of it would now be store-only; nullopt when
  // it would take live pixels or pending rows (or no lattice exists). No store read.
  // `scans` (optional): the scan count of the live view that was judged, for the answer's
  // X-Terrain-Scans (a later view may have taken a scan that reaches the square).
  std::optional<std::uint64_t> storeOnlyGeneration(double west, double north, double pixel,
                                                   int size, std::uint64_t* scans = nullptr);
  std::optional<MapBounds> bounds();
  // The obstacle map of a box (whole map: infinite box) as one OctoMap file; `origin` is the
  // map position of the file's (0, 0, 0) (non-zero only for maps wider than ±6553.6 m).
  std::string octreeFile(bool full, const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                         Eigen::Vector3d& origin);
  // The same file handed to `out` in pieces (ObstacleOctree::writeMapFile: region by region,
  // each stored region read when its turn comes), never whole in memory; `origin` is set once
  // it returns. std::length_error (box_too_large) before any byte.
  void writeOctreeFile(bool full, const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                       Eigen::Vector3d& origin,
                       const std::function<void(const char*, std::size_t)>& out);
  // The occupied leaves of the same box's .ot (ObstacleOctree::mapVoxels: x, y, z, edge, map
  // frame), at most max_voxels (0: all). A box octreeFile refuses (std::length_error: mapped
  // regions wider than one file holds) is refused alike, and so is a box over more than
  // kMaxVoxelRegions stored regions, before any region is read: each costs a read of its ~300 KB
  // under the regions lock (the whole map of the 21 km drive, 737 regions: 127 MB of voxels in
  // 31-47 s at load 20, the lock held throughout).
  static constexpr std::size_t kMaxVoxelRegions = 128;
  std::vector<float> octreeVoxels(const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                  std::size_t max_voxels);

  // The version of what the obstacle map's files read besides the live tree (its own version is
  // ObstacleOctree::mapVersion): raised after every change of the region sets (a region taken,
  // loaded back whole or in parts, moved out by the anchor, cleared where it lies, committed or
  // deleted, a reset, a refresh from other servers) and after every commit of the store. On a
  // store this server does not write alone (MapStore::shared()) other servers' writes do not
  // raise it: the store's rows change under it.
  std::uint64_t obstacleVersion() const { return obstacle_version_.load(); }

 private:
  // Under regions_mutex_: the stored regions in the box the live tree has not merged, read, and
  // the taken ones; `span` gets those holding leaves and the live regions in the box (`live`:
  // liveMayMeet). std::length_error before any read when the stored ones span too much, or are
  // more than `max_reads` to read from the store.
  std::vector<ObstacleRegion> boxRegions(const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                         RegionSpan& span, bool& live,
                                         std::size_t max_reads = SIZE_MAX);
  // Under regions_mutex_: the keys of the stored regions in the box the live tree has not merged
  // (not taken either), the checks of boxRegions made, nothing read.
  std::vector<RegionKey> boxRegionKeys(const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                       std::size_t max_reads);
  class FleetLink;  // fleet_link.hpp
  void run();
  bool checkpoint(bool final);
  // A vehicle's own rows around `at` into its cache.
  void prefetch(ChunkCache& cache, const std::string& vehicle, const Eigen::Vector2d& at,
                double half);
  // `at`: every vehicle that has scanned (never empty: the first vehicle's position otherwise).
  void maintainRegions(const std::vector<Eigen::Vector2d>& at, StoreBatch* batch);
  void loadRegionBack(const RegionKey& k);
  // Parts `want` (kPartsPerSide² bits) of stored region k into the live tree (see the .cpp);
  // caller holds work_mutex_. Returns whether it read the region.
  bool loadParts(const RegionKey& k, std::uint64_t want);
  // The parts just inside the rays' reach of the vehicles into the live tree (see the .cpp).
  void prefetchReach(const std::vector<Eigen::Vector2d>& at);
  // Region k's parts `want` back unless loaded (a taken region whole), noted in reach_present_;
  // caller holds work_mutex_. Returns whether the live tree changed.
  bool putBack(const RegionKey& k, std::uint64_t want);
  // The octree's reach handler (worker thread, before an update): see the .cpp.
  bool reachSquares(const std::vector<std::pair<std::int64_t, std::int64_t>>& squares);
  // A region's parts no longer all known to be in the live tree (before it leaves, a move, a
  // reset): the reach handler looks again.
  void forgetPresent(const RegionKey& k);
  void forgetAllPresent();
  // The octree's anchor handler (worker thread): see the class comment.
  bool moveAnchor(const Eigen::Vector2d& anchor, bool urgent);
  void loadChunks(ChunkCache& cache, const std::string& vehicle, const ChunkKey& lo,
                  const ChunkKey& hi);
  // A vehicle's stored cell (its own row only) for a cell entering its window.
  bool storedCellIn(ChunkCache& cache, const CellIndex& index, TerrainCell& out);
  void storedCellsIn(ChunkCache& cache, const std::vector<CellIndex>& cells,
                     std::vector<TerrainCell>& out, std::vector<std::uint8_t>& found);
  // Every vehicle's cache (this server's default vehicle's first, then the attached ones, then the
  // detached ones not yet committed) with its vehicle ID. Caller holds fleet_mutex_.
  struct VehicleRows {
    std::shared_ptr<ChunkCache> cache;
    std::string vehicle;
  };
  std::vector<VehicleRows> everyCache();
  // The dirty chunks of `keys` in every vehicle's cache, vehicle by vehicle, to `f(vehicle rows,
  // key, chunk)`; stops at the first false it returns (then false). The caller holds fleet_mutex_
  // and the cache's mutex.
  template <class F>
  static bool eachDirty(const std::vector<VehicleRows>& caches, const std::vector<ChunkKey>& keys,
                        F&& f);
  static void releaseFreedMemory();
  void trimBacklog(const std::vector<Eigen::Vector2d>& at);
  void refreshFromStore();
  double nowSeconds() const;
  // Beyond `radius` of every vehicle (negative: octree.keep_radius_m).
  bool regionFar(const RegionKey& k, const std::vector<Eigen::Vector2d>& at,
                 double radius = -1.0) const;
  // How near a vehicle a stored region comes back into the live tree (see the .cpp).
  double loadRadius() const;
  // How far from every vehicle a live region leaves the tree (see the .cpp).
  double leaveRadius() const;
  // How near a vehicle a part of a stored region comes back (see the .cpp); 0: whole regions.
  double partRadius() const;
  // The vehicles' travel between two region checks.
  double regionCheckStep() const;
  // The square [x0, x0 + size) × [y0, y0 + size) beyond `radius` of every position.
  static bool squareFar(double x0, double y0, double size, const std::vector<Eigen::Vector2d>& at,
                        double radius);
  // The positions of every vehicle that has scanned or placed its window (a window placed before
  // its first scan is published: the chunks it read stay through a trim), the first vehicle's
  // first (or its position alone when none has); `any_scan`: whether any vehicle has scanned.
  // Takes fleet_mutex_ and cache_.mutex().
  std::vector<Eigen::Vector2d> vehiclePositions(bool* any_scan = nullptr);
  // Puts the cells of a vehicle's live window copy into its own cache, chunk by chunk, each
  // under the caches' mutex (`caller_holds`: the caller holds it throughout instead); `window`
  // gives the window's centre and half side, asked under the mutex for each chunk (cells the
  // vehicle has left are skipped).
  void putWindow(ChunkCache& cache, const TerrainView& view, const TerrainLattice& lattice,
                 const std::function<void(Eigen::Vector2d&, double&)>& window, double now,
                 bool caller_holds = false);
  // Readers' path to stored chunks: the read cache, else the store (then kept in the cache).
  std::shared_ptr<const TerrainChunk> storedChunk(const ChunkKey& k);
  // The same for many keys (sorted in place); `use` gets each one the store holds.
  void storedChunks(std::vector<ChunkKey>& keys,
                    const std::function<void(const TerrainChunk&)>& use);
  // The map's chunks of `keys` (order kept): every stored row and every vehicle's rows not
  // committed yet, fused. `use` gets each chunk some row holds; `known` is null when every cell
  // comes from some row, else (only rows not committed yet) 1 where a vehicle's cache knows it.
  // `pending` (optional): set to whether some vehicle's rows not committed yet took part.
  void mapChunks(
      std::vector<ChunkKey>& keys,
      const std::function<void(const TerrainChunk&, const std::vector<std::uint8_t>*)>& use,
      bool* pending = nullptr);
  // The lattice cells under a sampled square's pixel centres and the chunks they lie in.
  struct SampledFootprint;
  SampledFootprint footprint(const TerrainView& live, const TerrainLattice& l, double west,
                             double north, double pixel, int size) const;
  // Whether some vehicle's cache holds a row not committed yet of one of `keys`.
  bool anyPending(const std::vector<ChunkKey>& keys);
  // A sampled view's layers and its filled-pixel mask, kept between tile-sized views (up to
  // 256 x 256 pixels; larger ones are made and freed): releaseFreedMemory's malloc_trim gave a
  // freed view's ~1.1 MiB back to the kernel, and the next far tile faulted it in again
  // (scratch_pool.hpp).
  struct SampledScratch {
    TerrainView view;
    std::vector<std::uint8_t> have;
  };
  static constexpr int kKeptScratchSize = 256;
  ScratchPool<SampledScratch> sampled_scratch_{4};

  MapStore& store_;
  TerrainMapper& mapper_;
  KeeperOptions options_;
  std::shared_ptr<ChunkCache> own_;  // the default vehicle's rows ("")
  ChunkCache& cache_;                // *own_: its mutex and stored keys are every cache's
  ChunkReadCache read_cache_;
  std::optional<MapLayout> currentLayout() const;
  mutable std::mutex layout_mutex_;
  std::optional<MapLayout> layout_;  // written with the first checkpoint on an empty store
  bool layout_written_ = false;

  // Ingest-thread state the keeper reads (under cache_.mutex()).
  Eigen::Vector2d window_position_ = Eigen::Vector2d::Zero();
  double window_half_ = 0.0;
  bool window_placed_ = false;
  std::uint64_t last_scan_ = 0;
  bool any_scan_ = false;
  Eigen::Vector2d vehicle_ = Eigen::Vector2d::Zero();

  // Regions: which stored regions are in the live tree, taken ones waiting. Changed only by a
  // holder of work_mutex_ and then under regions_mutex_ too, so readers (octreeFile) take
  // regions_mutex_ alone and never wait for a store write. The tree changes they stand for run
  // outside regions_mutex_, ordered so that a reader always finds a region in a copy or in the
  // tree: a taken region's copy is in taken_regions_ before the tree loses it, and a region
  // loaded back counts as loaded only once the tree holds it all.
  std::mutex work_mutex_;  // one checkpoint / maintenance at a time, and resets
  std::mutex regions_mutex_;
  std::set<RegionKey> stored_regions_;
  std::set<RegionKey> loaded_regions_;
  std::map<RegionKey, ObstacleRegion> taken_regions_;
  // Stored regions partly back in the live tree: the parts merged (kPartsPerSide² bits, as
  // ObstacleOctree::loadRegionParts). Not in loaded_regions_ (readers take their stored copy
  // under the live tree's voxels); in it, and out of here, once every part is back. Never taken.
  // work_mutex_ only (readers do not look at it).
  std::map<RegionKey, std::uint64_t> loaded_parts_;
  // The parts (kPartsPerSide² bits per region) the reach handler found in the live tree or with
  // nothing stored to put back, so that its next asks there need not take work_mutex_ (which a
  // checkpoint's write holds). A region leaves it before it leaves the tree; a move, a reset, a
  // clear or other servers' keys empty it.
  std::mutex reach_mutex_;
  std::map<RegionKey, std::uint64_t> reach_present_;
  std::vector<Eigen::Vector2d> last_region_check_;  // every vehicle's position at the last check
  std::atomic<bool> regions_moved_{false};          // the anchor moved: check the regions now
  // Dirty marks of the live regions: the octree's change stamp (ObstacleOctree::regionStamp) of
  // each region at its last committed write; the checkpoint skips a live region whose stamp is
  // still that. batch_stamps_: the stamps of the regions in the batch being written (work_mutex_).
  std::map<RegionKey, std::uint64_t> region_written_;
  std::vector<std::pair<RegionKey, std::uint64_t>> batch_stamps_;
  // The regions the batch's sources wrote (key, updated_s), and whether a source's stored copy
  // could not be read (that region waits for a later checkpoint), both work_mutex_.
  std::vector<std::pair<RegionKey, double>> batch_regions_;
  bool batch_read_failed_ = false;
  // Taken regions with an empty file are regions cleared where they lay (clearObstacles) or
  // cleared ones a move left behind: the next checkpoint deletes their stored copies.

  mutable std::mutex status_mutex_;
  KeeperStatus status_;
  std::chrono::steady_clock::time_point last_commit_;
  std::atomic<std::uint64_t> prior_cells_{0}, prior_misses_{0}, chunks_read_{0};

  // Further vehicles (attach()); lock order work_mutex_ → fleet_mutex_ → cache_.mutex().
  std::mutex fleet_mutex_;
  std::vector<std::unique_ptr<FleetLink>> fleet_;
  // Caches of detached vehicles with rows not committed yet, by vehicle ID.
  std::map<std::string, std::shared_ptr<ChunkCache>> retired_;

  std::atomic<std::uint64_t> obstacle_version_{0};  // obstacleVersion()

  std::mutex wake_mutex_;
  std::condition_variable wake_cv_;
  bool wake_ = false;
  bool stopping_ = false;
  bool stopped_ = false;
  std::thread thread_;
};

}  // namespace terragrid::store
