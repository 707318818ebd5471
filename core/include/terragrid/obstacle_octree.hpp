#pragma once
// ObstacleOctree: the obstacle map, an OctoMap OcTree filled from labelled scans by a worker of
// its own (ARCHITECTURE "Data flow", step 4).
//
// Per scan, seen from the sensor origin (map frame):
// - an obstacle point within max_range marks its end voxel occupied and, with ray casting, the
//   voxels along its ray free;
// - a ground point (with `ground_clears`) only frees the voxels along its ray, never its end
//   voxel (that is the ground surface);
// - a point beyond max_range only frees its ray up to max_range;
// - below-ground outliers and unclassified points are not used.
// A voxel both hit and crossed in one update counts as hit (OctoMap's computeUpdate rule).
//
// Representation (to keep up on 2 cores; see obstacle_octree.cpp): hits at full resolution;
// free space as leaves two levels up (4 × 4 × 4 voxels) wherever the tree has no finer detail,
// walked at full resolution inside cells with detail (at the ray's end always, on the way by
// every 8th ray); one free-space ray per coarse end cell and update.
//
// Threads: submit() never blocks for long. While it keeps up, the worker applies one queued scan
// per update, so the tree does not depend on request timing. Once all `queue_capacity` slots are
// in use it takes everything queued as one update: this is how it merges scans when it falls
// behind (the last slot absorbs up to 16 scans and then drops its oldest; in a merged update all
// hits go in, free space comes from the newest 2 scans). Readers serialize or list voxels under a
// shared lock. Every writer (an update, the rolling-window trim, clearBox, reset, region moves)
// takes the exclusive lock in slices of ≤ 3 ms of work (releasing it in between, one writer at
// a time), so a reader never waits long behind a big merged update or deletion; it may see a
// write in part (every slice leaves a valid tree). reset() swaps the tree out and frees it
// unlocked. Rolling window: subtrees farther (horizontally) than keep_radius from the newest
// origin of every vehicle (scan source) are deleted; with one vehicle, from the newest origin.
//
// Anchor: OctoMap's 16-bit keys address ±2^15 voxels (±6553.6 m at 0.2 m) around the tree's
// origin, so the live tree keeps its origin (the anchor, map x, y; z = 0) near the vehicles:
// when a vehicle is more than two anchor steps (1638.4 m at 0.2 m) from it, the worker moves it
// to the anchor step nearest the vehicles' centre before it inserts the next scan (reanchor():
// every leaf copied to its new keys, nothing inserted meanwhile lost: the worker is the one doing
// it). Everything in and out is in map coordinates; only the keys are relative to the anchor.
// What the moved tree cannot hold (farther than ±2^15 voxels from the new anchor) is dropped and
// counted, unless an anchor handler (a map store) takes it as regions.
#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "terragrid/config.hpp"

namespace terragrid {

// One labelled scan in the map frame, shared between the mapper's readers and the octree worker.
struct LabelledScan {
  std::uint64_t sequence = 0;                        // 0-based scan number
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // sensor origin, map frame
  std::vector<Eigen::Vector3f> points;  // map frame, NaN where the input was not finite
  std::vector<std::uint8_t> labels;     // Label codes, one per point
  // The vehicle that saw it (0: the server's default vehicle). Several vehicles share one tree:
  // the rolling window keeps what is near any of them (see ObstacleOctree).
  std::uint32_t source = 0;
};

struct OctreeStats {
  std::size_t nodes = 0;
  std::size_t leaves = 0;
  std::size_t memory_bytes = 0;
  double resolution_m = 0.0;
  std::uint64_t scans_submitted = 0;
  std::uint64_t scans_inserted = 0;  // applied to the tree (merged scans count one each)
  std::uint64_t scans_dropped = 0;   // thinned out of an overfull merge slot
  std::uint64_t updates = 0;         // tree updates (one per batch of merged scans)
  std::size_t queue_depth = 0;       // scans waiting
  std::uint64_t lag_scans = 0;       // submitted − inserted − dropped
  double insert_ms_last = 0.0;       // wall time of the last update, per scan in it
  double raycast_ms_last = 0.0;      // of which ray casting (no lock held)
  double apply_ms_last = 0.0;        // of which applying to the tree (exclusive lock, sliced)
  double max_lock_ms_last = 0.0;     // longest single hold of the exclusive lock in it
  // Since start, every writer (updates, rolling-window trims, clearBox, reset, region moves):
  // the longest single hold of the exclusive lock, and the holds longer than 50 ms (readers
  // wait at most about that long; none should).
  double lock_hold_max_ms = 0.0;
  std::uint64_t lock_holds_over_50ms = 0;
  std::uint64_t rays_last = 0;  // rays cast in the last update
  std::uint64_t free_voxels_last = 0;
  std::uint64_t occupied_voxels_last = 0;
  // Labelled points the tree could not store: their voxel lies beyond OctoMap's key range
  // (±2^15 voxels from the anchor, ±6553.6 m at 0.2 m): only vehicles farther apart than the
  // tree holds (one is then outside the anchored range), or points farther than that from
  // their sensor with max_range_m 0.
  std::uint64_t points_unstored = 0;
  std::uint64_t points_unstored_last = 0;  // in the last update
  // Leaves deleted by the rolling window (keep_radius_m), so that a jump that empties the tree
  // is visible rather than silent.
  std::uint64_t window_deleted_leaves = 0;
  std::uint64_t window_deleted_leaves_last = 0;  // by the last trim that deleted any
  std::uint64_t window_trims = 0;                // trims that deleted leaves
  // The live tree's origin (map x, y; z = 0) and its moves (see "Anchor" above).
  double anchor_x = 0.0, anchor_y = 0.0;
  std::uint64_t reanchors = 0;
  double reanchor_ms_last = 0.0;  // wall time of the last move (copy and swap)
  // Leaves a move could not keep (beyond the new key range) and no handler took.
  std::uint64_t reanchor_dropped_leaves = 0;
  // Updates cast again because the reach handler put back squares the rays' geometry had not
  // shown (see ObstacleOctree::setReachHandler).
  std::uint64_t reach_recasts = 0;
};

class ObstacleOctree {
 public:
  // Starts the worker when `start_worker`; without it, call processPending() yourself (tests).
  explicit ObstacleOctree(const OctreeConfig& config, bool start_worker = true);
  ~ObstacleOctree();  // stops the worker; scans still queued are dropped
  ObstacleOctree(const ObstacleOctree&) = delete;
  ObstacleOctree& operator=(const ObstacleOctree&) = delete;

  // Queues a scan for insertion; returns at once.
  void submit(std::shared_ptr<const LabelledScan> scan);
  // While held (holdOff(true) calls not yet matched by holdOff(false)), the worker pauses at its
  // next checkpoint (every 256 rays or voxel updates; after a 20 ms pause it works on for 16
  // checkpoints): the mapper holds it off while a scan is segmented and published, so on 2 cores
  // ray casting never takes a core from the labels. The tree does not depend on it.
  void holdOff(bool on);
  // Applies every queued scan now, on the calling thread (only without a worker). Returns the
  // number of scans applied.
  std::size_t processPending();
  // Blocks until the queue is empty and no update is running.
  void waitIdle();

  // Deletes every voxel inside the box (map frame, inclusive), returns the leaves deleted.
  std::size_t clearBox(const Eigen::Vector3d& min, const Eigen::Vector3d& max);
  // Drops the queue and the whole tree.
  void reset();

  // Serialized snapshots: .bt (maximum likelihood, writeBinaryConst) and .ot (full, write), in
  // the tree's own frame: its (0, 0, 0) is map (anchor().x(), anchor().y(), 0).
  std::string binarySnapshot() const;
  // The .bt that OctoMap itself would write (writeBinary: maximum likelihood, then pruned, so
  // eight equal children become one leaf), made from a copy: the live tree is never pruned.
  std::string prunedBinarySnapshot() const;
  std::string fullSnapshot() const;
  // Occupied leaves: x, y, z (centre) and edge length per voxel; at most max_voxels (0: all),
  // evenly thinned.
  std::vector<float> occupiedVoxels(std::size_t max_voxels = 0) const;
  // Whether the voxel containing p is known and occupied (tests, tools).
  bool isOccupied(const Eigen::Vector3d& p) const;
  // Occupancy probability at p, or a negative value for unknown.
  double occupancy(const Eigen::Vector3d& p) const;

  // ---- anchor (see the file comment) ----------------------------------------------------------
  // The map position of the live tree's key origin (z = 0), a multiple of the anchor step.
  Eigen::Vector2d anchor() const;
  // The anchor moves in steps of max(2^13 voxels, region_size_m) (1638.4 m at 0.2 m), so that
  // regions of that size stay whole tree nodes; a region wider than 2^14 voxels turns moving off.
  void alignAnchor(double region_size_m);
  double anchorStep() const;  // metres; 0: the anchor never moves
  // Moves the live tree's origin to the anchor step nearest `anchor` (under write exclusion;
  // readers see the old tree or the new one, never a mix). Leaves the new key range cannot hold
  // come back as regions of side region_size_m (.ot as regionSnapshot), or are dropped and
  // counted when region_size_m is 0. Returns nothing when the anchor does not change. `handed`
  // (if any) gets those regions before the swap, every other writer still held off (as
  // regionSnapshot's `copied`: a keeper makes them its readers' there, so no reader finds a
  // region in neither place).
  struct RegionFile {
    std::int64_t rx = 0, ry = 0;
    std::string data;
  };
  std::vector<RegionFile> reanchor(
      const Eigen::Vector2d& anchor, double region_size_m,
      const std::function<void(const std::vector<RegionFile>&)>& handed = {});
  // Called by the worker, before it inserts a scan, when the anchor should move to `anchor`
  // (instead of reanchor(anchor, 0)); `urgent` when a vehicle is within one step of the key
  // range's edge. It returns whether it moved the tree; when not (busy), the worker asks again
  // at its next update. Set it to null before its owner goes (it waits for a call under way).
  using AnchorHandler = std::function<bool(const Eigen::Vector2d& anchor, bool urgent)>;
  void setAnchorHandler(AnchorHandler handler);
  // Called by the worker before each update (no lock held, after the anchor handler) with the
  // map-frame squares of side `square_m` (square (i, j) is x ∈ [i·side, (i+1)·side), y likewise)
  // that the update's rays and hits reach, before the tree is read there: a store's keeper puts
  // back every stored voxel of those squares first, so that no stored voxel is updated without
  // its stored value under it (the tree that never let the region go), and loads nothing a ray
  // does not reach. It returns whether it changed the tree. The worker first passes the squares
  // its rays cross and its hits lie in (from their geometry), then, cast, checks the squares of
  // every key it is about to write; a square missed the first time (a ray grazing a corner, or
  // the geometry skipped: no range limit, vehicles far apart) is passed then, and when that
  // changed the tree the update is cast again (`OctreeStats::reach_recasts`). Set it to null
  // before its owner goes.
  using ReachHandler =
      std::function<bool(const std::vector<std::pair<std::int64_t, std::int64_t>>& squares)>;
  void setReachHandler(ReachHandler handler, double square_m = 0.0);
  // Whether the live tree's key range holds region (rx, ry) now (with the anchor at `anchor`
  // when given).
  bool holdsRegion(std::int64_t rx, std::int64_t ry, double size_m) const;
  bool holdsRegion(std::int64_t rx, std::int64_t ry, double size_m,
                   const Eigen::Vector2d& anchor) const;

  // ---- regions: the store's unit (see MapStore) -----------------------------------------------
  // Region (rx, ry) of side size_m is map x ∈ [rx·size, (rx+1)·size), y likewise, every z; size_m
  // must be resolution · 2^k. A region outside the tree's key range (±2^15 voxels around the
  // anchor, see holdsRegion) is empty.
  //
  // The region's leaves as an OctoMap .ot file (OcTree::write) in coordinates relative to its
  // corner (rx·size, ry·size, 0); empty when the tree has nothing there. With `take`, the region
  // is deleted from the live tree in the same exclusive hold (nothing inserted in between is lost),
  // and `copied` (if any) is called with the bytes before the deletion starts, every other writer
  // still held off: a store keeper makes the copy visible to its readers there, so no reader
  // finds the region in neither place.
  // With `under` (a stored copy of the region, .ot as above), its leaves fill the voxels the live
  // tree does not know: the file of a region that is only partly back in the tree (loadRegionParts)
  // is the whole region, as if it had been loaded whole. Nothing live there: empty, as without.
  // A take is refused (nothing copied or deleted, `refused` set) while an update in flight has
  // passed squares of the region to the reach handler (setReachHandler): it is about to write
  // there, with the handler's word that the stored voxels are in the tree.
  std::string regionSnapshot(std::int64_t rx, std::int64_t ry, double size_m, bool take = false,
                             const std::function<void(const std::string&)>& copied = {},
                             const std::string* under = nullptr, bool* refused = nullptr);
  // The same into `data` (cleared first; its capacity is kept, so a caller writing one region
  // after another reuses one buffer).
  void regionSnapshotInto(std::string& data, std::int64_t rx, std::int64_t ry, double size_m,
                          bool take = false,
                          const std::function<void(const std::string&)>& copied = {},
                          const std::string* under = nullptr, bool* refused = nullptr);
  // The region's file (regionSnapshot's, without `take` or `under`) streamed from the live nodes
  // under the shared lock, never whole in memory: `begin` gets its size once, then `write` gets
  // (offset, bytes, count) pieces of about `piece_bytes` in order, with a few 4-byte patches of
  // bytes given earlier between them (streamRegionOt); every piece written at its offset gives
  // regionSnapshot's bytes. The callbacks run under the tree's shared lock (writers wait; keep
  // them short) and may throw: the lock is let go. Returns false, nothing called, when the file
  // is not written from the live nodes (setRegionFilesFromLiveNodes(false), or keys not aligned
  // to the region); true otherwise, nothing called when the live tree holds nothing there.
  bool streamRegionFile(
      std::int64_t rx, std::int64_t ry, double size_m, std::size_t piece_bytes,
      const std::function<void(std::size_t)>& begin,
      const std::function<void(std::size_t, const char*, std::size_t)>& write) const;
  // Puts a stored region (.ot, as above) back. Its leaves fill only voxels the live tree does not
  // know: what was observed since the region left wins. Then, in the region, eight sibling
  // leaves of one value at the clamping minimum (free space no update can change) become their
  // parent, into leaves of at most 6.4 m at 0.2 m (OctoMap's prune for that value only: every
  // finest voxel keeps its value, and an update's free space stops at such a leaf as OctoMap's
  // updateNode does).
  // Returns the leaves set (0 and nothing read when the tree does not hold the region); throws
  // std::invalid_argument for data that is not an OcTree of this resolution.
  std::size_t loadRegion(std::int64_t rx, std::int64_t ry, double size_m, const std::string& data);
  // The same for some parts of the region only: it is cut into per_side × per_side squares
  // (per_side a power of two, at most 8), part (i, j) (i east, j north from the south-west
  // corner) is bit j · per_side + i of `parts`. Its leaves are read from the bytes (no tree of
  // the whole region is built). Loading every part, in any number of calls, gives the tree one
  // whole load gives (for a region of 51.2 m: no leaf is wider than its smallest part, 6.4 m; a
  // stored leaf wider than a part is cut into part-wide ones).
  std::size_t loadRegionParts(std::int64_t rx, std::int64_t ry, double size_m,
                              const std::string& data, unsigned per_side, std::uint64_t parts);
  // Region files (regionSnapshot without `under`) are written straight from the live tree's nodes
  // under its shared lock, no copy of the region's leaves made: on by default. Off (the tests'
  // reference) each is written as before, from a tree of its own holding a copy of the region's
  // leaves; the bytes are the same either way.
  void setRegionFilesFromLiveNodes(bool on);
  // Free space at its bound (eight sibling leaves of one value at the clamping minimum, which no
  // update can change) is merged into their parent, into leaves of at most 6.4 m at 0.2 m, in
  // every update's refresh and in every load: on by default. Off (the tests' reference: the tree
  // without the merge) the tree keeps every such leaf; every finest voxel has the same log-odds
  // either way. It holds from the next writer on.
  void setMergeFreeSpace(bool on);
  // Change stamps of regions of side size_m (a store's dirty marks, off until this is called):
  // every writer (updates, clearBox, reset, loadRegion, a taking regionSnapshot, reanchor)
  // raises the stamp of each region it changed after the change, so a caller that reads
  // regionStamp() before a snapshot and finds the same stamp later knows the region is still
  // what it copied. Conservative: a region may be stamped without a leaf of it changing (an
  // update's ray only passing through it, a move of the anchor), never changed without.
  void trackRegionChanges(double size_m);
  std::uint64_t regionStamp(std::int64_t rx, std::int64_t ry) const;
  // The regions that have nodes in the live tree, sorted.
  std::vector<std::pair<std::int64_t, std::int64_t>> liveRegions(double size_m) const;
  // One OctoMap file (.ot when `full`, else .bt) of the live tree and the given stored regions
  // (live voxels win; stored ones fill what the live tree does not know), leaves whose centre is
  // inside the box [min, max]. The file's origin is map (shift_rx · size, shift_ry · size, 0):
  // a map wider than the key range (±6553.6 m at 0.2 m) is served relative to such an origin.
  // Regions outside the file's key range are left out (the caller chooses the shift).
  struct StoredRegion {
    std::int64_t rx = 0, ry = 0;
    const std::string* data = nullptr;  // .ot of regionSnapshot()
  };
  // Without `live` the live tree is left out and its lock not taken (liveMayMeet said false).
  // Written region by region (writeMapFile); the same bytes as exportMapMerged.
  std::string exportMap(const std::vector<StoredRegion>& stored, double size_m,
                        const Eigen::Vector3d& min, const Eigen::Vector3d& max, bool full,
                        std::int64_t shift_rx, std::int64_t shift_ry, bool live = true) const;
  // The same file from one tree holding every leaf of the box merged (memory: the box's whole
  // tree; the whole 21 km map's .ot took 1.7 GB). The tests' reference for writeMapFile only.
  std::string exportMapMerged(const std::vector<StoredRegion>& stored, double size_m,
                              const Eigen::Vector3d& min, const Eigen::Vector3d& max, bool full,
                              std::int64_t shift_rx, std::int64_t shift_ry, bool live = true) const;
  // exportMap's file without the map's tree in memory, handed to `out` in pieces in order: each
  // region's tree is built alone (the live tree's leaves of it, then its stored leaves filling
  // what they leave unknown), its nodes written to a temporary buffer (memory up to 1 MiB, then
  // an unlinked temporary file) and let go; then the header, the nodes above the regions and the
  // regions' bytes spliced in. Memory: one region's tree, a record per region column node.
  // The regions are the live ones in the box and `keys`; each region's turn (`turn`, when set,
  // runs it: a store keeper takes the lock its region moves take) calls `read(rx, ry, live)`
  // once for its stored .ot (empty: none; `live` in: the caller's flag, set true when the live
  // tree holds the region whole though the flag was false) and reads its live leaves when
  // `live` (the tree's shared lock taken per region): so each region is as it was at its turn,
  // and the caller reads stored regions one at a time. `shift` (null: octreeFileShift over the
  // regions whose stored bytes are not empty and the live regions in the box; std::length_error
  // before any byte is handed on) places the file's origin; returned. A leaf wider than a region
  // (only with regions under 6.4 m at 0.2 m, where free space merges wider) is written cut into
  // region-wide nodes.
  struct MapFileRegions {
    std::vector<std::pair<std::int64_t, std::int64_t>> keys;
    std::function<std::string(std::int64_t, std::int64_t, bool&)> read;
    std::function<void(const std::function<void()>&)> turn;
  };
  std::pair<std::int64_t, std::int64_t> writeMapFile(
      const MapFileRegions& stored, double size_m, const Eigen::Vector3d& min,
      const Eigen::Vector3d& max, bool full, bool live,
      const std::pair<std::int64_t, std::int64_t>* shift,
      const std::function<void(const char*, std::size_t)>& out) const;
  // The occupied leaves of exportMap's file (stored regions, the live tree unless !live, box and
  // merge the same; no shift: no key range limits it), as occupiedVoxels gives them: x, y, z
  // (centre, map frame) and edge per leaf, at most max_voxels (0: all), evenly thinned.
  std::vector<float> mapVoxels(const std::vector<StoredRegion>& stored, double size_m,
                               const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                               std::size_t max_voxels, bool live = true) const;
  // Whether the live tree may hold a leaf whose centre lies in the map box [min, max] (x, y),
  // answered without the tree's lock: false means it held none when this was asked, as a read
  // under the lock then would have found. Tested against a bound the writers keep: squares of
  // 2^8 voxels (51.2 m at 0.2 m) that every leaf lies in, each announced by a writer before it
  // adds leaves there and dropped after a deletion once nothing is left there (and no writer
  // that announced it is still under way). A far place's read (a far /terrain/height's
  // occupancy) then does not wait for a writer's slice.
  bool liveMayMeet(const Eigen::Vector3d& min, const Eigen::Vector3d& max) const;
  // The live tree alone as one file of the box (exportMap with the origin chosen by
  // octreeFileShift over its regions in the box); `origin` gets the file's origin.
  std::string exportLive(double size_m, const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                         bool full, Eigen::Vector3d& origin) const;
  // Clears the box in a stored region (.ot of regionSnapshot) without the live tree: the region's
  // new file (empty when nothing is left) and, in `deleted`, the leaves it lost.
  std::string clearRegionBox(std::int64_t rx, std::int64_t ry, double size_m,
                             const std::string& data, const Eigen::Vector3d& min,
                             const Eigen::Vector3d& max, std::size_t& deleted) const;
  // The rolling window's own trim (keep_radius); a store switches it off and moves whole regions.
  void setRadiusTrim(bool on);
  // A vehicle (scan source) left the server: the rolling window no longer keeps what is near its
  // last position.
  void forgetSource(std::uint32_t source);

  // The tree's version: raised by every writer (an update, trim, clearBox, reset, region load or
  // take, anchor move) at the end of each exclusive hold, after its change. A reader that reads
  // it before it reads the tree and finds the same number later knows the tree is still what it
  // read (conservative: a hold that changed nothing raises it too).
  std::uint64_t mapVersion() const;

  OctreeStats stats() const;
  const OctreeConfig& config() const { return config_; }

 private:
  struct Impl;
  OctreeConfig config_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace terragrid
