#include "terragrid/ground_segmenter.hpp"

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <numeric>
#include <thread>

#include "cell_statistics.hpp"
#include "patch_frontier.hpp"
#include "patch_sums.hpp"
#include "patch_update.hpp"
#include "point_classification.hpp"
#include "point_group_spans.hpp"
#include "point_indexing.hpp"
#include "seen_low_bound.hpp"
#include "spiral_interpolation.hpp"
#include "terragrid/label.hpp"
#include "terragrid/sensor_mount.hpp"
#include "terrain_patch_fit.hpp"
#include "thread_pool.hpp"
#include "wide_lanes.hpp"

namespace terragrid {

namespace {

constexpr float kFloatMax = std::numeric_limits<float>::max();
constexpr float kFloatMin = std::numeric_limits<float>::min();

// The per-point buffers are faulted in at construction for a scan this large (a 64-beam sensor
// gives about 125 000 points; larger scans grow them once).
constexpr std::size_t kTypicalPoints = 160000;

// Address space the state's arena reserves (plane_arena.hpp): more than its planes take per cell
// (about 130 bytes in the terragrid mode) and per point; only what they use stays mapped.
std::size_t stateReserve(int cells) {
  return static_cast<std::size_t>(cells) * static_cast<std::size_t>(cells) * 256 +
         kTypicalPoints * 8 + (std::size_t{4} << 20);
}

// Rows of count sums the patch step keeps per task: a 5 × 5 block's rows.
constexpr int kRowSumRows = 5;

// Points per block of the rasterization pass: the block's records stay in L1 between indexing
// and statistics.
constexpr std::size_t kBlockPoints = 1024;

// The rows [r_lo, r_hi] and columns [c_lo, c_hi] that hold every blocker (empty: r_lo > r_hi).
struct BlockerBox {
  int r_lo, r_hi, c_lo, c_hi;
  void add(int r, int c) {
    r_lo = std::min(r_lo, r), r_hi = std::max(r_hi, r);
    c_lo = std::min(c_lo, c), c_hi = std::max(c_hi, c);
  }
  void add(const BlockerBox& b) {
    r_lo = std::min(r_lo, b.r_lo), r_hi = std::max(r_hi, b.r_hi);
    c_lo = std::min(c_lo, b.c_lo), c_hi = std::max(c_hi, b.c_hi);
  }
  // Whether a ray at row r, whose map x moves by the sign of dx per step (the row falls as x
  // grows), has left the blockers' rows for good; passedColumn likewise for columns and y.
  static bool passedRange(int i, float d, int lo, int hi) {
    return d > 0.f ? i < lo : (d < 0.f ? i > hi : (i < lo || i > hi));
  }
  bool passed(int r, float dx) const { return passedRange(r, dx, r_lo, r_hi); }
  bool passedColumn(int c, float dy) const { return passedRange(c, dy, c_lo, c_hi); }
};

using Clock = std::chrono::steady_clock;
double msSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

// Splits [0, n) into `parts` contiguous ranges; returns range `k`.
std::pair<std::size_t, std::size_t> chunk(std::size_t n, int parts, int k) {
  const std::size_t lo = n * static_cast<std::size_t>(k) / static_cast<std::size_t>(parts);
  const std::size_t hi = n * static_cast<std::size_t>(k + 1) / static_cast<std::size_t>(parts);
  return {lo, hi};
}

// Step 1's keep test over a row, four cells per compare (a row's kept cells lie in its middle: the
// runs before and after are long, and a compare per cell was a sixth of the patch step).
using Floats4 = float __attribute__((vector_size(16)));
using Ints4 = std::int32_t __attribute__((vector_size(16)));
[[gnu::always_inline]] inline Ints4 skipped4(const float* points, const float* min_points, int c) {
  Floats4 a, b;
  std::memcpy(&a, points + c, sizeof a);
  std::memcpy(&b, min_points + c, sizeof b);
  return a < b;
}
// The first c in [lo, hi] that the test keeps (not points < min_points), or hi + 1.
int firstKept(const float* points, const float* min_points, int lo, int hi) {
  int c = lo;
  for (; c + 3 <= hi; c += 4) {
    const Ints4 skip = skipped4(points, min_points, c);
    if ((skip[0] & skip[1] & skip[2] & skip[3]) != -1) break;
  }
  while (c <= hi && points[c] < min_points[c]) ++c;
  return c;
}
// The last c in [lo, hi] that the test keeps; lo is kept.
int lastKept(const float* points, const float* min_points, int lo, int hi) {
  int c = hi;
  for (; c - 3 >= lo; c -= 4) {
    const Ints4 skip = skipped4(points, min_points, c - 3);
    if ((skip[0] & skip[1] & skip[2] & skip[3]) != -1) break;
  }
  while (points[c] < min_points[c]) --c;
  return c;
}

}  // namespace

// Per-scan layers (logical row-major order, reset every scan) and the tables that depend only
// on the geometry and the configuration.
struct GroundSegmenter::Impl {
  explicit Impl(const Config& c, int cells, PlaneArena* a)
      : arena(a),
        pool(c.segmentation.thread_count),
        // More tasks than threads, so that a thread the OS delays does not hold up the others.
        tasks(pool.size() == 1 ? 1 : 4 * pool.size()),
        n(cells) {
    const std::size_t total = static_cast<std::size_t>(n) * n;
    // One record array: the terragrid mode's holds the plane moments too.
    if (c.segmentation.mode == "terragrid") {
      plane_stats.assign(total, kNoPlaneStats);
    } else {
      stats.assign(total, kNoStats);
    }
    count.assign(total, 0.f);
    variance.assign(total, 0.f);
    wall.assign(c.segmentation.mode == "terragrid" ? total : 0, 0);
    // The patch step's scratch is per thread (a thread runs one task at a time, and a task
    // writes every value before it reads it), not per task: 8 sets on two threads were 0.12 MB.
    const auto threads = static_cast<std::size_t>(pool.size());
    row_sums.assign(threads,
                    std::vector<float>(2 * kRowSumRows * static_cast<std::size_t>(cells), 0.f));
    blocker.assign(total, 0);
    patch_var.assign(total, 0.f);
    patch_min.assign(total, 0.f);
    patch_low.assign(total, kFloatMax);
    block_sums.assign(threads, std::vector<float>(3 * static_cast<std::size_t>(cells), 0.f));
    block_points.assign(threads, std::vector<float>(static_cast<std::size_t>(cells), 0.f));
    // Every cell of a band at most once in its part: no growth while scanning (filled with −1
    // so the pages are faulted in now, not in the first scan). A band is a range of rows
    // (chunk(N, bands, b)), so its part holds at most its rows' cells.
    const int bands = pool.size();
    auto bandSized = [&] {
      std::vector<std::vector<int>> parts(static_cast<std::size_t>(bands));
      for (int b = 0; b < bands; ++b) {
        const auto [row_lo, row_hi] = chunk(static_cast<std::size_t>(n), bands, b);
        parts[static_cast<std::size_t>(b)].assign((row_hi - row_lo) * static_cast<std::size_t>(n),
                                                  -1);
      }
      return parts;
    };
    touched_parts = bandSized();
    touched_count.assign(static_cast<std::size_t>(pool.size()), 0);
    if (bands > 1) std::vector<BandCells>(static_cast<std::size_t>(bands)).swap(band_cells);
    obstacle_cells = bandSized();
    obstacle_count.assign(static_cast<std::size_t>(pool.size()), 0);
    // One more: the points labelled beside the spiral (classifyBesideSpiral).
    part_label_counts.assign(static_cast<std::size_t>(tasks) + 1, {});
    part_boxes.assign(static_cast<std::size_t>(tasks), BlockerBox{0, -1, 0, -1});
    part_counts.assign(static_cast<std::size_t>(tasks), 0);
  }

  PlaneArena* arena;  // where the per-cell planes and per-point buffers are allocated
  ThreadPool pool;
  int tasks;
  int n;
  float resolution = 0.f;
  Plane<CellStats> stats = planeIn<CellStats>(arena);  // the groundgrid mode's cell statistics
  // The terragrid mode's, with the plane moments.
  Plane<PlaneCellStats> plane_stats = planeIn<PlaneCellStats>(arena);
  CellStats& statsOf(std::size_t k) {
    return plane_stats.empty() ? stats[k] : plane_stats[k].stats;
  }
  // Of the touched cells, for patches and classification.
  Plane<float> count = planeIn<float>(arena), variance = planeIn<float>(arena);
  // The terragrid mode's reach: 1 where a touched cell's points spread like an object's side
  // (variance above terrain_object_spread_m², not two layers), else 0 (ConeSweepInput::wall).
  Plane<std::uint8_t> wall = planeIn<std::uint8_t>(arena);
  // Per thread: the counts summed along c over 3 and over 5 cells, for the patch sums, of the
  // kRowSumRows rows around its task's current row (a ring; a whole-grid copy was 1.06 MB).
  std::vector<std::vector<float>> row_sums;
  // What patch detection sums over a block, one plane each (see PatchPlanes).
  Plane<float> patch_var = planeIn<float>(arena), patch_min = planeIn<float>(arena),
               patch_low = planeIn<float>(arena);
  std::vector<std::vector<float>> block_sums;    // per thread: a row's block sums (3 × N)
  std::vector<std::vector<float>> block_points;  // per thread: patch point counts of one row
  std::vector<int> small_lo, small_hi;           // per row: the 3 × 3 patches are c in [lo, hi)
  Plane<std::uint8_t> blocker = planeIn<std::uint8_t>(arena);  // ALGORITHM 3.1 step 3 (a), (b)
  std::vector<std::vector<int>> touched_parts;  // per band: cells with points this scan
  std::vector<std::size_t> touched_count;       // per band: how many
  // On more threads, per band: its touched cells' variance and patch inputs are claimed in runs
  // of kTouchedRun cells, the band's own thread from the front of its list, a thread whose band
  // is done from the back (KITTI's bands touch 31 / 69 % of the cells: the band ahead of the
  // vehicle took 2x the other's time for them while the other thread waited). Claimed from
  // the back, a stolen run lies rings away from the owner's (from the front, each taking every
  // other run, both threads wrote into the same lines of the planes).
  static constexpr std::uint32_t kTouchedRun = 128;
  static constexpr std::size_t kBandQueued = std::numeric_limits<std::size_t>::max();
  static constexpr std::size_t kBandRunning = kBandQueued - 1;
  struct BandCells {
    // The cells not yet claimed: [front, back) of the band's list, front in the low 32 bits.
    alignas(64) std::atomic<std::uint64_t> ends{0};
    // Its touched cells once its statistics are written (released, after `ends`), else
    // kBandQueued (no thread has begun it) or kBandRunning.
    std::atomic<std::size_t> ready{kBandQueued};
  };
  std::vector<BandCells> band_cells;
  std::vector<std::vector<int>> obstacle_cells;  // per band: offsets with obstacles this scan
  std::vector<std::size_t> obstacle_count;       // per band: how many
  std::vector<std::array<std::size_t, 4>> part_label_counts;  // per task: points per label
  std::vector<BlockerBox> part_boxes;                         // one blocker box per task
  std::vector<std::size_t> part_counts;                       // one count per task
  // Geometry tables (ALGORITHM 3.2, Appendix A.3).
  Plane<float> expected = planeIn<float>(arena);          // E(r, c)
  Plane<float> min_patch_points = planeIn<float>(arena);  // skip threshold max(⌊thr·S·E⌋, 3)
  Plane<float> var_threshold_sq = planeIn<float>(arena);  // τ²
  Plane<std::uint8_t> patch5 = planeIn<std::uint8_t>(arena);  // S = 5 (else 3)
  // Per point.
  // Logical (−1 outside; the layers' offset is CellOffset's); on more threads classification
  // overwrites it with the physical offset, for the bands' layers pass.
  Plane<std::int32_t> cell = planeIn<std::int32_t>(arena);
  Plane<std::uint8_t> kind = planeIn<std::uint8_t>(arena);
  std::vector<CellSpan> spans;  // on more threads: per group of points, its cells' span
  // On more threads: one bit per group of points, set where its points were labelled beside the
  // spiral (classifyBesideSpiral); the rest are labelled after it.
  std::vector<std::uint64_t> labelled_groups;
  // The spiral's progress for the thread that labels beside it: the last ring written (−1 none;
  // a ring's cells are final once it is: the later rings only read them), and its end.
  struct alignas(64) SpiralProgress {
    std::atomic<int> ring{-1};
    std::atomic<bool> over{false};
  };
  SpiralProgress progress;
  // Points below the old ground in the last scan; many (a cold start) → blocker mask.
  std::size_t candidates = std::numeric_limits<std::size_t>::max();
  PointIndexing indexing;  // this scan's pose and grid for indexPoints
  PatchFrontier frontier;  // more threads: the patch step's rows beside the spiral
};

GroundSegmenter::GroundSegmenter(const Config& config)
    : config_(config),
      base_to_sensor_(baseToSensor(config.sensor)),
      arena_(std::make_unique<PlaneArena>(stateReserve(config.gridCells()))),
      // The reference keeps the cell size as a float; its grid geometry follows from that.
      grid_(config.gridCells(), static_cast<double>(static_cast<float>(config.grid.resolution_m)),
            arena_.get()) {
  height_layer_ = grid_.addLayer("height", 0.f);
  confidence_layer_ = grid_.addLayer("confidence", 0.f);
  obstacle_layer_ = grid_.addLayer("obstacles", 0.f);
  observed_layer_ = grid_.addLayer("observed", 0.f);
  const int n = grid_.cells();
  impl_ = std::make_unique<Impl>(config, n, arena_.get());
  if (config.segmentation.mode == "terragrid")
    // The cone's sweeps run one task per thread, not 4 per thread: a column task's strip of each
    // row is then 182 cells, not 48 (its samples on two threads 1.9x one thread's, now 1.3x), and
    // its row sweeps' transposed blocks (58 KB a task) are 2 sets, not 8 (state -0.35 MB).
    terrain_ = std::make_unique<TerrainPatchFit>(config, n, impl_->pool.size(), arena_.get());
  // 5 m: never (no state, no pass).
  if (terrain_ && config.segmentation.terrain_seen_low_margin_m < 5.0) {
    const double rise = std::tan(config.segmentation.terrain_max_slope_deg * M_PI / 180.0) *
                        static_cast<float>(config.grid.resolution_m);
    seen_low_ = std::make_unique<SeenLowBound>(
        n, static_cast<float>(rise),
        static_cast<float>(config.segmentation.terrain_seen_low_margin_m), impl_->pool.size());
  }
  Impl& m = *impl_;
  m.resolution = static_cast<float>(config.grid.resolution_m);
  // Fault in the per-point buffers for a typical scan now, so the first scan does not pay for
  // fresh pages. Non-zero fills: zero-filling fresh heap memory may be skipped by the allocator,
  // leaving the pages untouched.
  map_points_.assign(kTypicalPoints, Eigen::Vector3f::Constant(1.f));
  m.cell.assign(kTypicalPoints, -1);
  m.kind.assign(kTypicalPoints, kOutside + 1);
  if (m.pool.size() > 1) {
    m.spans.assign(pointGroups(kTypicalPoints), CellSpan{0, 0});
    m.labelled_groups.assign((pointGroups(kTypicalPoints) + 63) / 64, 0);
  }

  const auto& s = config.segmentation;
  const std::size_t total = static_cast<std::size_t>(n) * n;
  m.expected.resize(total);
  m.min_patch_points.resize(total);
  m.var_threshold_sq.resize(total);
  m.patch5.resize(total);
  m.frontier.configure(2, n - 3, n / 2 - 1);  // detectGroundPatches' rows, the spiral's centre
  m.small_lo.assign(static_cast<std::size_t>(n), 0);
  m.small_hi.assign(static_cast<std::size_t>(n), 0);
  const double half = n / 2.0;  // Appendix A.3: patch distances from (182, 182)
  const double res = m.resolution;
  for (int r = 0; r < n; ++r) {
    for (int c = 0; c < n; ++c) {
      const std::size_t i = static_cast<std::size_t>(r) * n + c;
      const float d = std::hypot(static_cast<float>(r - half), static_cast<float>(c - half));
      m.expected[i] = static_cast<float>(std::atan(1.f / d) / config.sensor.vertical_angular_step);
      const double sqdist = (std::pow(r - half, 2.0) + std::pow(c - half, 2.0)) * res * res;
      const bool five = sqdist > s.patch_size_change_distance * s.patch_size_change_distance;
      const int size = five ? 5 : 3;
      m.patch5[i] = five;
      m.min_patch_points[i] = static_cast<float>(std::max(
          std::floor(s.ground_patch_detection_minimum_point_count_threshold * size * m.expected[i]),
          static_cast<double>(s.minimum_patch_points)));
      m.var_threshold_sq[i] = static_cast<float>(
          std::min(std::max(sqdist * s.distance_factor * s.distance_factor,
                            s.minimum_distance_factor * s.minimum_distance_factor),
                   std::pow(s.minimum_distance_factor * 10.0, 2.0)));
    }
    // The 3 × 3 patches form a disc, so one interval per row.
    const std::uint8_t* row = m.patch5.data() + static_cast<std::size_t>(r) * n;
    const auto lo = std::find(row, row + n, 0);
    const auto hi = std::find(lo, row + n, 1);
    m.small_lo[static_cast<std::size_t>(r)] = static_cast<int>(lo - row);
    m.small_hi[static_cast<std::size_t>(r)] = static_cast<int>(hi - row);
  }
  // Every plane is allocated and filled: its whole 2 MiB pages become huge pages.
  arena_->seal();
}

GroundSegmenter::~GroundSegmenter() = default;

void GroundSegmenter::reset() {
  grid_.forget();  // a new grid's state, its layers where they are (on the arena's pages)
  scans_ = 0;
  map_points_.clear();
  impl_->candidates = std::numeric_limits<std::size_t>::max();
}

GridSnapshot GroundSegmenter::snapshot() const {
  GridSnapshot s = grid_.snapshot("height", "confidence", "obstacles", "observed");
  s.scan_count = scans_;
  return s;
}

std::size_t GroundSegmenter::memoryBytes() const {
  const Impl& m = *impl_;
  // A plane in the arena is counted by the arena's mapped bytes (its padding and the rounding of
  // its end to 4 KiB included), the rest by capacity.
  auto bytes = [](const auto& v) { return heapBytes(v); };
  std::size_t total = sizeof(*this) + sizeof(Impl) + grid_.memoryBytes() + arena_->mappedBytes();
  total += bytes(m.stats) + bytes(m.plane_stats) + bytes(m.count) + bytes(m.variance) +
           bytes(m.patch_var) + bytes(m.patch_min) + bytes(m.patch_low);
  for (const auto& part : m.row_sums) total += bytes(part);
  for (const auto& part : m.block_sums) total += bytes(part);
  for (const auto& part : m.block_points) total += bytes(part);
  total += bytes(m.small_lo) + bytes(m.small_hi) + bytes(m.touched_count) + bytes(m.obstacle_count);
  total += bytes(m.band_cells);
  total += bytes(m.part_label_counts) + bytes(m.part_boxes) + bytes(m.part_counts);
  total += bytes(departed_) + bytes(entering_cells_) + bytes(entering_offsets_) +
           bytes(entering_stored_) + bytes(entering_found_);
  total += bytes(m.blocker) + bytes(m.wall);
  total += bytes(m.expected) + bytes(m.min_patch_points);
  total += bytes(m.var_threshold_sq) + bytes(m.patch5);
  total += bytes(m.cell) + bytes(m.kind) + bytes(m.spans) + bytes(m.labelled_groups) +
           bytes(map_points_);
  for (const auto& part : m.touched_parts) total += bytes(part);
  for (const auto& part : m.obstacle_cells) total += bytes(part);
  total += m.frontier.memoryBytes();
  if (terrain_) total += terrain_->memoryBytes();
  if (seen_low_) total += seen_low_->memoryBytes();
  return total;
}

TerrainLattice GroundSegmenter::lattice() const { return lattice_; }

void GroundSegmenter::process(const PointCloud& cloud, const Pose& sensor_pose,
                              std::vector<std::uint8_t>& labels) {
  const auto start = Clock::now();
  // The scan's pool runs follow one another with short serial parts between them: the workers
  // watch for them instead of sleeping (thread_pool.hpp), woken here while the grid moves.
  // (A scope: an early return or an exception releases the pool.)
  ThreadPool::Hold held(impl_->pool);
  departed_.clear();
  auto t = start;
  origin_ = sensor_pose.translation();
  base_pose_ = sensor_pose * base_to_sensor_;

  moveGrid(sensor_pose);
  timing_.move_ms = msSince(t);

  t = Clock::now();
  // A registered cloud (already in the map frame) is taken as it is: with the identity its
  // coordinates reach the map frame unchanged, bit for bit.
  rasterize(cloud, cloud.frame == PointFrame::kMap ? Pose::Identity() : sensor_pose);
  Impl& m = *impl_;
  const PatchTables tables{
      m.count.data(),
      &m.statsOf(0).mean,
      &m.statsOf(0).min_z,
      (m.plane_stats.empty() ? sizeof(CellStats) : sizeof(PlaneCellStats)) / sizeof(float),
      m.variance.data(),
      m.patch_var.data(),
      m.patch_min.data(),
      m.patch_low.data(),
      &m.touched_parts,
      &m.touched_count,
      m.wall.data()};
  timing_.rasterize_ms = msSince(t);

  t = Clock::now();
  if (terrain_) {
    terrain_->castShadows(m.pool, m.pool.size(), origin_, grid_, tables,
                          config_.sensor.min_distance_m);
    terrain_->buildCone(m.pool, m.pool.size(), tables, grid_, grid_.layer(height_layer_),
                        grid_.layer(confidence_layer_),
                        static_cast<float>(base_pose_.translation().z()));
  }
  // On more threads the patch step runs with the spiral (patch_frontier.hpp): its time is the
  // interpolation's then, and patches_ms is the cone's alone.
  const bool alongside = m.pool.size() > 1;
  // Sized here: on more threads points are labelled beside the spiral (classifyBesideSpiral).
  labels.resize(map_points_.size());
  if (!alongside) detectGroundPatches(false, labels.data());
  timing_.patches_ms = msSince(t);

  t = Clock::now();
  if (alongside) {
    detectGroundPatches(true, labels.data());
  } else {
    interpolateSpiral();
  }
  if (seen_low_) {
    // After the spiral (measured: before it, in the patch step, offroad/OS-128 recall 0.9706 ->
    // 0.9700 for less: the spiral then carries the lowered heights to the cells around). On more
    // threads this scan's low points went into the bounds beside the spiral (detectGroundPatches).
    if (alongside) {
      seen_low_->clamp(m.pool, m.pool.size(), grid_.layer(height_layer_), grid_.rowOffsets(),
                       grid_.colIndices(), m.small_lo.data(), m.small_hi.data());
    } else {
      seen_low_->apply(m.patch_low.data(), grid_.layer(height_layer_), grid_.rowOffsets(),
                       grid_.colIndices(), m.small_lo.data(), m.small_hi.data());
    }
  }
  timing_.interpolate_ms = msSince(t);

  t = Clock::now();
  classify(labels);
  timing_.classify_ms = msSince(t);
  timing_.total_ms = msSince(start);
  ++scans_;
}

// ALGORITHM 2: the grid follows the sensor's (x, y) by whole cells; entering cells get the
// height of the vehicle base plane at their centre and no confidence.
void GroundSegmenter::moveGrid(const Pose& sensor_pose) {
  const Eigen::Vector3d p = sensor_pose.translation();
  float* height = grid_.layer(height_layer_);
  float* confidence = grid_.layer(confidence_layer_);
  float* observed = grid_.layer(observed_layer_);
  float* obstacles = grid_.layer(obstacle_layer_);
  // With a store: a stored cell replaces the new cell's start values (a warm start). The
  // entering cells are collected during the move and asked of the link in one call after it
  // (moveTo visits every leaving cell before any entering one, so no cell that enters is read
  // again in the same move: the result is the same as asking cell by cell).
  auto noteEntering = [&](int r, int c, const TerrainLattice& lattice) {
    const Eigen::Vector2d centre = grid_.cellCentre(r, c);
    entering_cells_.push_back(lattice.cellOfCentre(centre.x(), centre.y()));
    entering_offsets_.push_back(grid_.offset(r, c));
  };
  auto takeStored = [&] {
    link_->storedCells(entering_cells_, entering_stored_, entering_found_);
    for (std::size_t i = 0; i < entering_cells_.size(); ++i) {
      if (!entering_found_[i]) continue;
      const std::size_t o = entering_offsets_[i];
      const TerrainCell& stored = entering_stored_[i];
      height[o] = stored.height;
      confidence[o] = stored.confidence;
      observed[o] = stored.observed;
    }
  };
  entering_cells_.clear();
  entering_offsets_.clear();
  if (!grid_.initialized()) {
    // A store shared by several servers: the first window's lattice is the map's, unless another
    // server's came first (the link answers it: this window snaps to it).
    if (link_ && !fixed_lattice_) {
      const TerrainLattice proposed{
          Eigen::Vector2d(p.x(), p.y()) - Eigen::Vector2d::Constant(0.5 * grid_.length()),
          grid_.resolution()};
      if (auto claimed = link_->claimLattice(proposed); claimed && !(*claimed == proposed))
        fixed_lattice_ = *claimed;
    }
    // On a store's lattice the window snaps to it (less than half a cell from the sensor).
    const Eigen::Vector2d at = fixed_lattice_
                                   ? fixed_lattice_->snapGrid(p.x(), p.y(), grid_.length())
                                   : Eigen::Vector2d(p.x(), p.y());
    grid_.place(at.x(), at.y());
    // The lattice's cell (0, 0) is the window's corner cell at its first placement.
    lattice_ = fixed_lattice_.value_or(
        TerrainLattice{at - Eigen::Vector2d::Constant(0.5 * grid_.length()), grid_.resolution()});
    if (seen_low_) seen_low_->reset(static_cast<float>(base_pose_.translation().z()));
    if (terrain_) {
      terrain_->seedGrid(grid_, height_layer_, confidence_layer_, base_pose_);
    } else {
      const double z0 =
          config_.segmentation.initial_height == "base" ? base_pose_.translation().z() : p.z();
      grid_.fill(height_layer_, static_cast<float>(z0));
      grid_.fill(confidence_layer_, static_cast<float>(config_.segmentation.initial_confidence));
    }
    if (link_) {
      link_->windowPlaced(at.x(), at.y(), 0.5 * grid_.length());
      for (int r = 0; r < grid_.cells(); ++r) {  // row by row: the lists stay a move's size
        entering_cells_.clear();
        entering_offsets_.clear();
        for (int c = 0; c < grid_.cells(); ++c) noteEntering(r, c, lattice_);
        takeStored();
      }
    }
    return;
  }
  const Pose map_to_base = base_pose_.inverse();
  const TerrainLattice& before = lattice_;
  auto leave = [&](int r, int c) {
    const Eigen::Vector2d centre = grid_.cellCentre(r, c);
    const std::size_t o = grid_.offset(r, c);
    departed_.push_back({before.cellOfCentre(centre.x(), centre.y()),
                         TerrainCell{height[o], confidence[o], observed[o], obstacles[o]}});
  };
  auto enter = [&](int r, int c) {
    const Eigen::Vector2d centre = grid_.cellCentre(r, c);
    const Eigen::Vector3d in_base = map_to_base * Eigen::Vector3d(centre.x(), centre.y(), 0.0);
    const std::size_t o = grid_.offset(r, c);
    height[o] = static_cast<float>(-in_base.z());
    confidence[o] = 0.f;
    observed[o] = 0.f;
    if (seen_low_) seen_low_->forget(o);
  };
  if (!link_) {
    grid_.moveTo(p.x(), p.y(), enter);
    return;
  }
  // A teleport places a new window: as for the first one, the link makes that square's stored
  // cells ready first (MapLink::windowPlaced; the read-ahead follows the vehicle, so none of the
  // new square was at hand and the window started cold where the store knew the ground), and
  // the cells take them row by row.
  const bool placed = grid_.replacesEveryCell(p.x(), p.y());
  grid_.moveTo(
      p.x(), p.y(),
      [&](int r, int c) {
        enter(r, c);
        if (!placed) noteEntering(r, c, lattice_);
      },
      leave);
  if (placed) {
    link_->windowPlaced(grid_.position().x(), grid_.position().y(), 0.5 * grid_.length());
    for (int r = 0; r < grid_.cells(); ++r) {
      entering_cells_.clear();
      entering_offsets_.clear();
      for (int c = 0; c < grid_.cells(); ++c) noteEntering(r, c, lattice_);
      takeStored();
    }
  } else if (!entering_cells_.empty()) {
    takeStored();
  }
}

// ALGORITHM 3.1 in one pass over the points, block by block: each point goes to the map frame
// (Appendix A.8: in double precision, stored as float) and to its cell, candidates below the old
// ground take the ray test (rays that pass under confident ground are outliers), and the cell
// statistics are accumulated in input order so that any thread count gives the same floats. On
// one thread the statistics follow each block while its records are in L1; on more, they come
// after the pass, each thread owning a band of rows.
void GroundSegmenter::rasterize(const PointCloud& cloud, const Pose& points_to_map) {
  Impl& m = *impl_;
  const int n = grid_.cells();
  const std::size_t count = cloud.size();
  const int parts = m.tasks;
  const auto& s = config_.segmentation;
  map_points_.resize(count);
  m.cell.resize(count);
  m.kind.resize(count);

  // Reset the per-scan layers of the cells the last scan touched in band `part`: on one thread
  // here, on more in the band's own statistics task (a band's cells are its rows, logical
  // offsets, so the bands reset disjoint cells and nothing before the statistics reads them;
  // reset by another thread, the cells' lines were then the other core's when the band's
  // statistics wrote them: the two-thread rasterize minimum +60 to +130 µs).
  auto resetTouched = [&m](std::size_t part) {
    const int* touched = m.touched_parts[part].data();
    const std::size_t hi = m.touched_count[part];
    // Six scattered lines per cell, each a store miss: the lines of the cell a few places ahead
    // are asked for while this one is written (the stores waited one miss after another).
    constexpr std::size_t kAhead = 8;
    for (std::size_t t = 0; t < hi; ++t) {
      if (t + kAhead < hi) {
        const auto a = static_cast<std::size_t>(touched[t + kAhead]);
        __builtin_prefetch(&m.statsOf(a), 1);
        __builtin_prefetch(&m.count[a], 1);
        __builtin_prefetch(&m.variance[a], 1);
        __builtin_prefetch(&m.patch_var[a], 1);
        __builtin_prefetch(&m.patch_min[a], 1);
        __builtin_prefetch(&m.patch_low[a], 1);
      }
      const auto k = static_cast<std::size_t>(touched[t]);
      m.statsOf(k) = kNoStats;  // (the plane moments were cleared by the fit)
      m.count[k] = 0.f;
      m.variance[k] = 0.f;
      m.patch_var[k] = 0.f;
      m.patch_min[k] = 0.f;
      m.patch_low[k] = kFloatMax;
    }
  };
  if (m.pool.size() == 1) resetTouched(0);

  PointIndexing& g = m.indexing;
  const Eigen::Matrix3d rot = points_to_map.linear();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) g.rot[3 * r + c] = rot(r, c);
    g.tr[r] = points_to_map.translation()[r];
  }
  const double half = 0.5 * grid_.length();
  const double gx = grid_.position().x();
  const double gy = grid_.position().y();
  const double res = grid_.resolution();
  g.edge_x = gx + half;
  g.edge_y = gy + half;
  g.inv_res = 1.0 / res;
  g.cells = n;
  g.row0 = grid_.rowOffsets()[0] / n;
  g.col0 = grid_.colIndices()[0];
  g.origin_x = static_cast<float>(origin_.x());
  g.origin_y = static_cast<float>(origin_.y());
  g.min_dist_sq = config_.sensor.min_distance_m * config_.sensor.min_distance_m;
  g.rings = cloud.hasRings() ? cloud.rings.data() : nullptr;
  g.max_ring = s.max_ring;
  g.height = grid_.layer(height_layer_);
  g.precheck = s.outlier_precheck_m;
  const PointRecords records{map_points_.data(), m.cell.data(), m.kind.data()};

  // Step 3 (a), (b): a blocker is a cell whose own confidence exceeds 0.01 and whose 3×3
  // confidence sum (top-left corner clamped to 2, Appendix A.6) exceeds the threshold. After a
  // scan with many candidates (a cold start, when every ground point is below the initial
  // height) a mask of all blockers is cheaper; with the few of a warm grid, each step tests its
  // own cell. Both give the same answers.
  const float* conf = grid_.layer(confidence_layer_);
  const int* row_offset = grid_.rowOffsets();
  const int* col_index = grid_.colIndices();
  const float threshold = static_cast<float>(s.min_outlier_detection_ground_confidence);
  auto blockSum = [&](int r, int c) {
    const int r0 = std::max(r - 1, 2), c0 = std::max(c - 1, 2);
    float sum = 0.f;
    for (int dc = 0; dc < 3; ++dc) {
      for (int dr = 0; dr < 3; ++dr) sum += conf[row_offset[r0 + dr] + col_index[c0 + dc]];
    }
    return sum;
  };
  constexpr std::size_t kMaskFrom = 10000;
  const bool use_mask = m.candidates >= kMaskFrom;
  bool any_blocker = true;
  // With the mask: the rows and columns the blockers lie in (a new grid's are the vehicle prior's
  // few metres around the sensor).
  BlockerBox box{0, n - 1, 0, n - 1};
  if (use_mask) {
    m.pool.run(parts, [&](int part) {
      const auto [lo, hi] = chunk(static_cast<std::size_t>(n), parts, part);
      BlockerBox found{n, -1, n, -1};
      for (int r = static_cast<int>(lo); r < static_cast<int>(hi); ++r) {
        std::uint8_t* dst = m.blocker.data() + static_cast<std::size_t>(r) * n;
        std::fill(dst, dst + n, 0);
        if (r == 0 || r + 1 >= n) continue;
        for (int c = 1; c + 1 < n; ++c) {
          if (!(conf[row_offset[r] + col_index[c]] > 0.01f)) continue;
          dst[c] = blockSum(r, c) > threshold;
          if (dst[c] != 0) found.add(r, c);
        }
      }
      m.part_boxes[static_cast<std::size_t>(part)] = found;
    });
    box = BlockerBox{n, -1, n, -1};
    for (int part = 0; part < parts; ++part) box.add(m.part_boxes[static_cast<std::size_t>(part)]);
    any_blocker = box.r_lo <= box.r_hi;
  }

  // Step 3 (c): the line of sight from the sensor to point i passes under a blocker's ground.
  const float* height = grid_.layer(height_layer_);
  const float ox = static_cast<float>(origin_.x());
  const float oy = static_cast<float>(origin_.y());
  const float oz = static_cast<float>(origin_.z());
  const float min_descent = static_cast<float>(-s.outlier_ray_min_descent);
  auto seenThroughGround = [&](const Eigen::Vector3f& p) {
    if (!any_blocker) return false;
    float vx = p.x() - ox, vy = p.y() - oy, vz = p.z() - oz;
    const float len = std::sqrt(vx * vx + vy * vy + vz * vz);
    vx /= len, vy /= len, vz /= len;
    if (!(vz < min_descent)) return false;
    const double len_sq = static_cast<double>(len) * len;
    for (double step = s.outlier_ray_start_m;; step += s.outlier_ray_step_m) {
      const float fs = static_cast<float>(step);
      const double ax = fs * vx, ay = fs * vy, az = fs * vz;
      if (!(ax * ax + ay * ay + az * az < len_sq)) return false;
      const double px = fs * vx + ox;
      const double py = fs * vy + oy;
      const int r = static_cast<int>(-(((px - half) - gx) / res));
      const int c = static_cast<int>(-(((py - half) - gy) / res));
      // r and c move one way along the ray (each step's expression is monotonic in the step):
      // once past the blockers' rows or columns, no later step meets one. (A new grid's rays
      // walked on for tens of metres beyond the prior's blockers.)
      if (box.passed(r, vx) || box.passedColumn(c, vy)) return false;
      if (r <= 0 || c <= 0 || r >= n - 1 || c >= n - 1) continue;
      const std::size_t o = static_cast<std::size_t>(row_offset[r] + col_index[c]);
      // (c) the line of sight passes under the cell's ground ...
      if (!(height[o] >= fs * vz + oz + s.outlier_tolerance)) continue;
      // ... (a), (b): which is confident.
      const bool blocker = use_mask ? m.blocker[static_cast<std::size_t>(r) * n + c] != 0
                                    : conf[o] > 0.01f && blockSum(r, c) > threshold;
      if (blocker) return true;
    }
  };
  // Indexes [lo, hi) and settles its candidates; returns how many there were.
  const LidarPoint* const in = cloud.points.data();
  std::uint8_t* const kinds = m.kind.data();
  const std::int32_t* const cells = m.cell.data();
  const Eigen::Vector3f* const pts = map_points_.data();
  auto indexBlock = [&](std::size_t lo, std::size_t hi) {
    const std::size_t below = indexPoints(g, in, lo, hi, records);
    if (below == 0) return below;
    for (std::size_t i = lo; i < hi; ++i) {
      if (kinds[i] == kCandidate) kinds[i] = seenThroughGround(pts[i]) ? kOutlier : kStatistics;
    }
    return below;
  };

  // The terragrid mode's plane moments come with the statistics, its plane fits go into the
  // patch planes.
  TerrainPatchFit* const terrain = terrain_.get();
  const float overhang_layers = terrain ? terrain->overhangLayers() : 0.f;
  const float object_variance = terrain ? terrain->objectVariance() : 0.f;
  PlaneCellStats* const plane_stats = terrain_ ? m.plane_stats.data() : nullptr;
  CellStats* const cell_stats = terrain_ ? nullptr : m.stats.data();
  const PlaneFrame plane_frame = terrain_ ? terrain_->frame(grid_, oz) : PlaneFrame{};
  if (m.pool.size() == 1) {
    std::size_t below = 0;
    CellStatistics stats{cell_stats, plane_stats, m.touched_parts[0].data(), oz, 0,
                         n * n,      plane_frame};
    for (std::size_t lo = 0; lo < count; lo += kBlockPoints) {
      const std::size_t hi = std::min(lo + kBlockPoints, count);
      below += indexBlock(lo, hi);
      addCellStatistics(stats, kinds, cells, pts, lo, hi);
    }
    m.touched_count[0] =
        static_cast<std::size_t>(finishCellStatistics(stats) - m.touched_parts[0].data());
    m.candidates = below;
  } else {
    // Each task's points start at a group's first point, so every group's span is one task's.
    std::vector<std::size_t>& below = m.part_counts;
    m.spans.resize(pointGroups(count));
    m.pool.run(parts, [&](int part) {
      const auto [group_lo, group_hi] = chunk(pointGroups(count), parts, part);
      const std::size_t lo = group_lo * kGroupPoints, hi = std::min(group_hi * kGroupPoints, count);
      std::size_t sum = 0;
      for (std::size_t b = lo; b < hi; b += kBlockPoints) {
        const std::size_t e = std::min(b + kBlockPoints, hi);
        sum += indexBlock(b, e);
        spanGroups(cells, b, e, m.spans.data());
      }
      below[static_cast<std::size_t>(part)] = sum;
    });
    m.candidates = std::accumulate(below.begin(), below.begin() + parts, std::size_t{0});
  }

  // Statistics on more threads (each band reads, in input order, the runs of points that may
  // hold one of its cells (point_group_spans.hpp): about 1 / bands of them plus the runs across a
  // band's edge, so one band per thread), then each touched cell's variance and patch input:
  // a cell's from its own record only, so any thread may compute it. A band's own cells first,
  // then runs of the other bands' cells once their statistics are written.
  // The terragrid mode's cells eight at a time where the CPU has AVX-512 (cell_fit_wide.cpp: the
  // same floats), the rest one at a time.
  CellFitLanes fit_lanes{};
  const bool wide_fit = terrain && cpuHasWideLanes();
  if (wide_fit) {
    static_assert(sizeof(PlaneCellStats) == 12 * sizeof(float) &&
                  offsetof(PlaneCellStats, moments) == 4 * sizeof(float) &&
                  offsetof(PlaneCellStats, max_z) == 11 * sizeof(float));
    fit_lanes.records = reinterpret_cast<float*>(plane_stats);
    fit_lanes.origin_z = oz;
    fit_lanes.overhang_layers = overhang_layers;
    fit_lanes.object_variance = object_variance;
    fit_lanes.float_min = kFloatMin;
    terrain->fitConstants(fit_lanes);
    fit_lanes.count = m.count.data();
    fit_lanes.variance = m.variance.data();
    fit_lanes.wall = m.wall.data();
    fit_lanes.patch_var = m.patch_var.data();
    fit_lanes.patch_min = m.patch_min.data();
    fit_lanes.patch_low = m.patch_low.data();
  }
  auto finishCells = [&](const int* touched, std::size_t lo, std::size_t hi) {
    if (wide_fit) {
      CellFitLanes lanes = fit_lanes;  // each task its own: the bands' tasks run at once
      lanes.touched = touched;
      lo = wideFitCells(lanes, lo, hi);
    }
    // The touched cells lie scattered over the grid: the records of the cell a few places
    // ahead are fetched while this one is computed (the loop waited on the loads).
    constexpr std::size_t kAhead = 8;
    for (std::size_t t = lo; t < hi; ++t) {
      if (t + kAhead < hi) {
        const auto a = static_cast<std::size_t>(touched[t + kAhead]);
        if (plane_stats) {
          __builtin_prefetch(plane_stats + a);
          __builtin_prefetch(reinterpret_cast<const char*>(plane_stats + a + 1) - 1);
        } else {
          __builtin_prefetch(cell_stats + a);
        }
        __builtin_prefetch(&m.count[a], 1);
        __builtin_prefetch(&m.variance[a], 1);
        __builtin_prefetch(&m.patch_var[a], 1);
        __builtin_prefetch(&m.patch_min[a], 1);
        __builtin_prefetch(&m.patch_low[a], 1);
      }
      const auto k = static_cast<std::size_t>(touched[t]);
      const CellStats& st = plane_stats ? plane_stats[k].stats : cell_stats[k];
      const float variance = st.m2 / (st.count + kFloatMin);
      m.count[k] = st.count;
      m.variance[k] = variance;
      if (terrain) {
        const float below = st.mean - (st.min_z - oz);
        const float above = (plane_stats[k].max_z - oz) - st.mean;
        m.wall[k] = !(below * above < overhang_layers * variance) && variance > object_variance;
        terrain->fitCell(plane_stats[k].moments, st.count, st.mean, variance, st.min_z, oz,
                         m.patch_var[k], m.patch_min[k], m.patch_low[k]);
        continue;
      }
      m.patch_var[k] = st.count * variance;
      m.patch_min[k] = st.count * st.min_z;
      m.patch_low[k] = st.min_z;
    }
  };
  const int bands = m.pool.size();
  if (bands == 1) {
    finishCells(m.touched_parts[0].data(), 0, m.touched_count[0]);
    return;
  }
  for (Impl::BandCells& band : m.band_cells) {
    band.ends.store(0, std::memory_order_relaxed);
    band.ready.store(Impl::kBandQueued, std::memory_order_relaxed);
  }
  // Claims a run of `band`'s unclaimed cells, from the back or the front; false when none is left.
  auto claimRun = [](Impl::BandCells& band, bool from_back, std::size_t& lo, std::size_t& hi) {
    std::uint64_t w = band.ends.load(std::memory_order_relaxed);
    while (true) {
      const std::uint32_t front = static_cast<std::uint32_t>(w),
                          back = static_cast<std::uint32_t>(w >> 32);
      if (front >= back) return false;
      const std::uint32_t run = std::min(Impl::kTouchedRun, back - front);
      const std::uint64_t rest = from_back ? (std::uint64_t{back - run} << 32) | front
                                           : (std::uint64_t{back} << 32) | (front + run);
      if (band.ends.compare_exchange_weak(w, rest, std::memory_order_relaxed)) {
        lo = from_back ? back - run : front;
        hi = lo + run;
        return true;
      }
    }
  };
  auto bandTask = [&](int part) {
    Impl::BandCells& own = m.band_cells[static_cast<std::size_t>(part)];
    own.ready.store(Impl::kBandRunning, std::memory_order_relaxed);
    resetTouched(static_cast<std::size_t>(part));
    int* const touched = m.touched_parts[static_cast<std::size_t>(part)].data();
    const auto [row_lo, row_hi] = chunk(static_cast<std::size_t>(n), bands, part);
    CellStatistics stats{cell_stats,
                         plane_stats,
                         touched,
                         oz,
                         static_cast<int>(row_lo) * n,
                         static_cast<int>(row_hi) * n,
                         plane_frame};
    forEachBandRun(m.spans.data(), count, stats.cell_lo, stats.cell_hi,
                   [&](std::size_t lo, std::size_t hi) {
                     addCellStatistics(stats, kinds, cells, pts, lo, hi);
                   });
    const auto touched_count = static_cast<std::size_t>(finishCellStatistics(stats) - touched);
    m.touched_count[static_cast<std::size_t>(part)] = touched_count;
    // The records written above are the other threads' to read once they see the count.
    own.ends.store(static_cast<std::uint64_t>(touched_count) << 32, std::memory_order_relaxed);
    own.ready.store(touched_count, std::memory_order_release);
    for (int k = 0; k < bands; ++k) {
      const auto b = static_cast<std::size_t>((part + k) % bands);
      Impl::BandCells& band = m.band_cells[b];
      std::size_t ready = band.ready.load(std::memory_order_acquire);
      // A band still running its statistics is waited for a while (its cells are the most
      // left); one no thread has begun is left to the thread that takes it.
      if (ready == Impl::kBandRunning) {
        ThreadPool::spinUntil(
            [&] {
              return (ready = band.ready.load(std::memory_order_acquire)) != Impl::kBandRunning;
            },
            ThreadPool::kHoldSpinNs);
      }
      if (ready >= Impl::kBandRunning) continue;
      std::size_t lo = 0, hi = 0;
      while (claimRun(band, k > 0, lo, hi)) finishCells(m.touched_parts[b].data(), lo, hi);
    }
  };
  // The band that touched the most cells last scan (the rows ahead of the vehicle, on KITTI) is
  // the calling thread's own (ThreadPool::runAlongside): it ends last, and the caller, which
  // took either band, waited for the worker's longer one, past its watch, asleep (the band run
  // 20-40 µs longer than its longer band, terragrid mode).
  int heavy = 0;
  for (int b = 1; b < bands; ++b) {
    if (m.touched_count[static_cast<std::size_t>(b)] >
        m.touched_count[static_cast<std::size_t>(heavy)])
      heavy = b;
  }
  m.pool.runAlongside(
      bands - 1, [&](int task, int) { bandTask(task < heavy ? task : task + 1); },
      [&] { bandTask(heavy); });
}

// ALGORITHM 3.2: each cell in [2, N−3]² updates its own (h, c) from the S × S block of this
// scan's statistics; cells are independent. In the terragrid mode the planes hold the cells'
// plane fits (TerrainPatchFit::accumulate) and three rules differ: the centre's own variance is
// its plane residual, a flat patch must not stand above the cone, and step 8 moves to the
// centre's own low point unless the centre holds an object's side.
void GroundSegmenter::detectGroundPatches(bool with_spiral, std::uint8_t* labels) {
  Impl& m = *impl_;
  const int n = grid_.cells();
  const int parts = m.tasks;
  const auto& s = config_.segmentation;

  float* height = grid_.layer(height_layer_);
  float* confidence = grid_.layer(confidence_layer_);
  const int* row_offset = grid_.rowOffsets();
  const int* col_index = grid_.colIndices();
  const int first = 2, last = n - 3;
  const float point_threshold = static_cast<float>(s.point_count_cell_variance_threshold);
  const PatchPlanes planes{m.patch_var.data(), m.patch_min.data(), m.patch_low.data(), n};
  const TerrainPatchFit* const terrain = terrain_.get();
  const float* const cone = terrain ? terrain->cone() : nullptr;
  const float max_step = terrain ? terrain->maxStep() : 0.f;
  const float object_variance = terrain ? terrain->objectVariance() : 0.f;
  const float known_confidence = terrain ? terrain->knownGroundConfidence() : 0.f;
  const float known_tolerance = static_cast<float>(s.outlier_tolerance);
  const float far_level_step = static_cast<float>(s.terrain_far_level_step_m);
  // Rows [r_lo, r_hi) with the scratch of `thread`.
  auto patchRows = [&](int r_lo, int r_hi, int thread) {
    float* points = m.block_points[static_cast<std::size_t>(thread)].data();
    // Point counts of row q summed along c over 3 and 5 cells (exact: counts are small
    // integers), into the ring slot of q; s3(q) and s5(q) find them.
    float* const ring = m.row_sums[static_cast<std::size_t>(thread)].data();
    auto s3 = [&](int q) { return ring + static_cast<std::size_t>(q % kRowSumRows) * 2 * n; };
    auto s5 = [&](int q) { return s3(q) + n; };
    auto rowSums = [&](int q) {
      const float* cnt = m.count.data() + static_cast<std::size_t>(q) * n;
      float* const sum3 = s3(q);
      float* const sum5 = s5(q);
      for (int c = 2; c < n - 2; ++c) {
        sum3[c] = cnt[c - 1] + cnt[c] + cnt[c + 1];
        sum5[c] = sum3[c] + cnt[c - 2] + cnt[c + 2];
      }
    };
    if (r_lo < r_hi) {
      for (int q = r_lo - 2; q < r_lo + 2; ++q) rowSums(q);
    }
    for (int r = r_lo; r < r_hi; ++r) {
      rowSums(r + 2);  // rows r − 2 … r + 2 are in the ring now
      // Step 1's point count N of every patch in the row: 3 × 3 inside the disc, else 5 × 5.
      const std::size_t row = static_cast<std::size_t>(r) * n;
      const int small_lo = std::max(m.small_lo[static_cast<std::size_t>(r)], first);
      const int small_hi = std::min(m.small_hi[static_cast<std::size_t>(r)], last + 1);
      {
        const float *a = s5(r - 2), *b = s5(r - 1), *d = s5(r), *e = s5(r + 1), *f = s5(r + 2);
        for (int c = first; c <= last; ++c) points[c] = a[c] + b[c] + d[c] + e[c] + f[c];
        const float *u = s3(r - 1), *v = s3(r), *w = s3(r + 1);
        for (int c = small_lo; c < small_hi; ++c) points[c] = u[c] + v[c] + w[c];
      }

      // Steps 3 and 4 over the cells step 1 keeps: block sums of count · variance and
      // count · minimum and the minimum of the minima, 5 × 5 outside the disc, 3 × 3 inside.
      // The first and the last kept cell, scanned from either end (a row's kept cells lie in
      // the middle: the long runs before and after are skipped without a branch per cell that
      // mispredicts at every change).
      const float* const min_points = m.min_patch_points.data() + row;
      const int keep_lo = firstKept(points, min_points, first, last);
      if (keep_lo > last) continue;
      const int keep_hi = lastKept(points, min_points, keep_lo, last) + 1;
      float* const sum_var = m.block_sums[static_cast<std::size_t>(thread)].data();
      float* const sum_min = sum_var + n;
      float* const low = sum_min + n;
      auto blockSums = [&](int half, int c_lo, int c_hi) {
        if (c_lo < c_hi) patchBlockSums(planes, half, r, c_lo, c_hi, sum_var, sum_min, low);
      };
      blockSums(2, keep_lo, std::min(keep_hi, small_lo));
      blockSums(1, std::max(keep_lo, small_lo), std::min(keep_hi, small_hi));
      blockSums(2, std::max(keep_lo, std::max(small_lo, small_hi)), keep_hi);

      for (int c = keep_lo; c < keep_hi; ++c) {
        const std::size_t i = row + c;
        const float block_points = points[c];
        // Step 1: skip (almost) empty patches.
        if (block_points < m.min_patch_points[i]) continue;

        const bool five = m.patch5[i];
        const int half = five ? 2 : 1;
        const std::size_t o = static_cast<std::size_t>(row_offset[r] + col_index[c]);
        float& old_height = height[o];
        float& old_confidence = confidence[o];
        const float expected = m.expected[i];
        const int size = 2 * half + 1;
        const float weighted_var = sum_var[c];
        const float weighted_min = sum_min[c];
        const float ground_level = weighted_min / block_points;
        if (terrain) {
          const float patch_var = m.count[i] >= point_threshold ? m.patch_var[i] / m.count[i]
                                                                : weighted_var / block_points;
          // Step 8's target: the centre's own low point (the block's lowest is the downhill
          // neighbour on a slope), unless the centre holds an object's side: its lowest point is
          // then the object's lowest visible point, and the block's the ground beside it.
          // (Measured: the block minimum everywhere, wavyslope F1 0.998 → 0.976; the centre's
          // own everywhere, KITTI b 0.9928 → 0.9912, d 0.9922 → 0.9907.) Not where the centre's
          // own low point lies on known old ground: rough ground under a bush (offroad).
          const bool on_known_ground =
              old_confidence >= known_confidence && m.patch_low[i] - old_height <= known_tolerance;
          // Nor where the cell's points lie in two layers with nothing between: ground under a
          // bush top or a tree crown. Any points have variance <= (max - mean) · (mean - min)
          // (Bhatia–Davis), equal for two thin layers at the lowest and the highest point; an
          // object's side seen from the ground up (a wall, a car's flank: points spread evenly)
          // gives 3 times the variance. Below overhang_layers times it: two layers. (Measured
          // against session 4's test, the mean less than 1.5 deviations above the lowest point,
          // which spared only cells of mostly low points: offroad recall OS1-64 / OS-128
          // 0.9674 / 0.9657 -> 0.9707 / 0.9692, KITTI d 0.9922 -> 0.9924.) The spread and the
          // two-layer test together are the wall flag the statistics pass's touched loop sets for
          // the reach (ConeSweepInput::wall), from the same floats of this scan's record; a cell
          // without points this scan keeps a stale flag, but its variance is 0. (The test read
          // the scattered 48-byte records here: a cache miss per spread cell, the patch step's
          // hottest load even when asked for 8 cells ahead.)
          const float local_min =
              m.variance[i] > object_variance && m.wall[i] != 0 && !on_known_ground
                  ? low[c]
                  : m.patch_low[i];
          const float ground_diff =
              std::max((ground_level - old_height) * (2.0f * old_confidence), 1.0f);
          if (old_confidence > s.upward_block_confidence &&
              ground_level >= old_height + s.outlier_tolerance) {
            continue;
          }
          // Flat: small plane residuals (steep cells fail them) and not above the cone.
          const bool flat = m.var_threshold_sq[i] > patch_var * patch_var && patch_var > 0 &&
                            ground_level <= cone[i] + max_step;
          if (flat && block_points > (ground_diff * expected * size) *
                                         s.ground_patch_detection_minimum_point_count_threshold) {
            if (five && (m.count[i] == 0.f || ground_level > cone[i] + far_level_step)) {
              // A 5 × 5 patch (beyond patch_size_change_distance) whose centre has no point of
              // its own: its ground level is the block's, from points up to two cells away
              // (0.66 m: on a 25 % slope 0.16 m off, on a wave's flank more). The height follows
              // it; the confidence does not rise, so a guess between two far scan lines is not
              // shown as confident and the spiral weighs it by what it had before. (Measured on
              // the 40-scan drives: cells > 0.3 m off within 40 m, HDL-32E wavyslope / offroad /
              // urban / slope25 3.50 / 4.13 / 1.17 / 1.29 % -> 0.72 / 2.18 / 0.33 / 0.38 %; the
              // same rule for 3 × 3 patches too took wavyslope/OS1-64 and offroad/OS-128 recall
              // below 0.97: 0.9680 / 0.9692.) Nor where the block's level stands more than
              // terrain_far_level_step_m above the cone: its cells do not lie on the lowest
              // reachable ground, a far bush top or crown one scan line grazed (session 7:
              // offroad/HDL-32E > 0.3 m off 1.95 -> 1.56 %, labels within 0.0002; for 3 x 3 patches
              // too offroad recall OS1-64 / OS-128 0.9697 / 0.9688).
              float guess = old_confidence;
              fuseFlatPatch(s, block_points, ground_level, old_height, guess);
            } else {
              fuseFlatPatch(s, block_points, ground_level, old_height, old_confidence);
            }
          } else if (local_min < old_height) {
            // Where the cell's points spread (an object's side, or ground under an overhang) and
            // it keeps its own low point (the exceptions above), that point is only a bound:
            // the ground is at most there, it may be a bush's lowest visible point. It earns no
            // confidence, so the cell still follows flat evidence later (confident ground
            // resists rising: steps 5 and 6). The patch's lowest point is ground seen beside
            // the object and earns the step as in the reference. (Measured: offroad recall
            // OS1-64 / OS-128 0.9707 / 0.9692 -> 0.9730 / 0.9714; no confidence for every move
            // under a spread cell: 0.9764 / 0.9762 but urban F1 -0.0014..-0.0034, platform
            // -0.002..-0.004, KITTI b 0.9938 -> 0.9929.)
            // Nor a target more than a step above the cone, the lowest ground reachable from
            // the seen low points and confident terrain at the slope limit, on a cell the grid
            // already held as terrain (confidence >= the known-ground confidence): the target
            // lies on an elevated surface (a dock's top under a height the spiral carried over
            // it, a crown's lowest hit), a bound with lower ground beside it. On a cell the grid
            // has not seen yet (the cold start's floor) the move is the first evidence and the
            // cone, this scan's points and the base alone, a weak bound: it earns the step.
            // (Session 7, the 40-scan drives: cells > 0.3 m off within 40 m platform OS1-64 /
            // HDL-32E 1.32 / 1.24 % -> 0.85 / 1.12 %, offroad/HDL-32E 2.18 -> 1.95 %, offroad
            // recall OS1-64 / OS-128 0.9707 / 0.9700 -> 0.9709 / 0.9706. On every cell: KITTI d
            // 0.9934 -> 0.9919, scan 1 alone FN 248 -> 842.)
            const bool own = local_min == m.patch_low[i];
            const bool elevated =
                local_min > cone[i] + max_step && old_confidence >= known_confidence;
            if ((m.variance[i] > object_variance && own) || elevated) {
              old_height = local_min;
            } else {
              lowerGround(s, local_min, old_height, old_confidence);
            }
          }
          continue;
        }
        const float local_min = low[c];
        const float patch_var =
            m.count[i] >= point_threshold ? m.variance[i] : weighted_var / block_points;
        // Step 5: upward steps need more support.
        const float ground_diff =
            std::max((ground_level - old_height) * (2.0f * old_confidence), 1.0f);
        // Step 6: confident ground does not jump up.
        if (old_confidence > s.upward_block_confidence &&
            ground_level >= old_height + s.outlier_tolerance) {
          continue;
        }
        // Step 7: flat and well supported.
        if (m.var_threshold_sq[i] > std::pow(patch_var, 2.0) && patch_var > 0 &&
            block_points > (ground_diff * expected * size) *
                               s.ground_patch_detection_minimum_point_count_threshold) {
          fuseFlatPatch(s, block_points, ground_level, old_height, old_confidence);
        } else if (local_min < old_height) {
          // Step 8: ground may always move down.
          lowerGround(s, local_min, old_height, old_confidence);
        }
      }
    }
  };
  if (!with_spiral) {
    m.pool.runOnThreads(parts, [&](int part, int thread) {
      const auto [lo, hi] = chunk(static_cast<std::size_t>(last - first + 1), parts, part);
      patchRows(first + static_cast<int>(lo), first + static_cast<int>(hi), thread);
    });
    return;
  }
  // With the spiral alongside (patch_frontier.hpp): the calling thread runs the rings in order,
  // each once its rows are patched, and patches rows while they are not; the workers patch rows,
  // then add this scan's low points to the seen-low bounds (terragrid mode; the spiral reads
  // neither). A thread that is late or descheduled holds up at most the unit it claimed. The
  // spiral, the stage's longest part, is the caller's own (ThreadPool::runAlongside): the caller
  // never waits at the end for a worker that took it.
  PatchFrontier& frontier = m.frontier;
  frontier.start();
  m.progress.ring.store(-1, std::memory_order_relaxed);
  m.progress.over.store(false, std::memory_order_relaxed);
  const std::size_t groups = pointGroups(map_points_.size());
  if (m.labelled_groups.size() < (groups + 63) / 64) m.labelled_groups.resize((groups + 63) / 64);
  std::fill(m.labelled_groups.begin(), m.labelled_groups.end(), 0);
  const SpiralGrid spiral = spiralGrid();
  const int rings = n / 2 - 2;
  auto patchUnit = [&](int thread) {
    int unit = 0, lo = 0, hi = 0;
    if (!frontier.claim(unit, lo, hi)) return false;
    patchRows(lo, hi, thread);
    frontier.finish(unit);
    return true;
  };
  const int workers = m.pool.size() - 1;
  m.pool.runAlongside(
      workers,
      [&](int task, int thread) {
        while (patchUnit(thread)) {
        }
        if (seen_low_) {
          seen_low_->addLowPoints(task, workers, m.patch_low.data(), row_offset, col_index);
        }
        if (task == 0) classifyBesideSpiral(labels);
      },
      [&] {
        auto waitFor = [&](int k) {
          while (!frontier.ringReady(k)) {
            if (!patchUnit(0)) std::this_thread::yield();  // the last units are another thread's
          }
        };
        waitFor(1);  // the centre cell's row is patched before the centre is set
        setSpiralCentre();
        m.progress.ring.store(0, std::memory_order_release);
        for (int k = 1; k <= rings; ++k) {
          waitFor(k);
          interpolateRing(spiral, k);
          m.progress.ring.store(k, std::memory_order_release);
        }
        m.progress.over.store(true, std::memory_order_relaxed);
      });
}

// ALGORITHM 3.3 (Appendix A.4): rings around (N/2 − 1, N/2 − 1), inside out, in place
// (spiral_interpolation.*: on more threads a two-chain wavefront with the serial order's floats).
void GroundSegmenter::interpolateSpiral() {
  setSpiralCentre();
  terragrid::interpolateSpiral(spiralGrid());
}

// The centre cell is the vehicle's base: confident ground at the base's height.
void GroundSegmenter::setSpiralCentre() {
  const int centre = grid_.cells() / 2 - 1;
  const std::size_t co =
      static_cast<std::size_t>(grid_.rowOffsets()[centre] + grid_.colIndices()[centre]);
  grid_.layer(confidence_layer_)[co] = 1.0f;
  grid_.layer(height_layer_)[co] = static_cast<float>(base_pose_.translation().z());
}

SpiralGrid GroundSegmenter::spiralGrid() {
  SpiralGrid spiral;
  spiral.height = grid_.layer(height_layer_);
  spiral.confidence = grid_.layer(confidence_layer_);
  spiral.row_offset = grid_.rowOffsets();
  spiral.col_index = grid_.colIndices();
  spiral.cells = grid_.cells();
  spiral.resolution = impl_->resolution;
  spiral.min_distance_sq = config_.sensor.min_distance_m * config_.sensor.min_distance_m;
  spiral.decrease = config_.segmentation.occupied_cells_decrease_factor;
  spiral.floor = config_.segmentation.confidence_floor;
  return spiral;
}

// The classification's inputs, this scan's.
PointClassification GroundSegmenter::classificationInput() {
  Impl& m = *impl_;
  const int n = grid_.cells();
  const auto& s = config_.segmentation;
  PointClassification in;
  in.kind = m.kind.data();
  in.cell = m.cell.data();
  in.grid = CellOffset(n, grid_.rowOffsets()[0] / n, grid_.colIndices()[0]);
  in.origin_x = static_cast<float>(origin_.x());
  in.origin_y = static_cast<float>(origin_.y());
  in.points = map_points_.data();
  in.variance = m.variance.data();
  in.height = grid_.layer(height_layer_);
  in.slope = s.minimum_distance_factor * 5.0;
  in.max_tolerance = s.minimum_point_height_threshold;
  in.min_tolerance = s.minimum_point_height_obstacle_threshold;
  return in;
}

// On more threads the worker that has patched its rows would wait for the spiral's outer rings
// (on KITTI about a third of the stage); it labels the groups of points whose cells are final
// meanwhile: a cell of ring k or inside it once the spiral has written ring k (the later rings
// read it, none writes it), and in the terragrid mode only where the seen-low bound's clamp after
// the spiral leaves its height (inside the disc of 3 × 3 patches, seen_low_bound.hpp). Groups in
// input order, one look each, until the spiral ends; a point's label reads its own cell's height
// and variance alone, so it is the one classify() gives it. The groups it labels are marked.
void GroundSegmenter::classifyBesideSpiral(std::uint8_t* labels) {
  Impl& m = *impl_;
  const int n = grid_.cells();
  const int centre = n / 2 - 1;
  const std::size_t count = map_points_.size();
  const std::size_t groups = pointGroups(count);
  const PointClassification in = classificationInput();
  const bool clamped = seen_low_ != nullptr;
  const int* const disc_lo = m.small_lo.data();
  const int* const disc_hi = m.small_hi.data();
  const std::int32_t* const cells = m.cell.data();
  std::size_t* const counts = m.part_label_counts[static_cast<std::size_t>(m.tasks)].data();
  std::fill(counts, counts + 4, 0);
  // A logical cell's row: a product, then corrected by one where it rounded across (exact).
  const double inv_n = 1.0 / n;
  auto rowOf = [&](std::int64_t cell) {
    int r = static_cast<int>(static_cast<double>(cell) * inv_n);
    if (static_cast<std::int64_t>(r) * n > cell) --r;
    if (static_cast<std::int64_t>(r + 1) * n <= cell) ++r;
    return r;
  };
  auto ringOf = [&](int r, int c) { return std::max(std::abs(r - centre), std::abs(c - centre)); };
  int ring = m.progress.ring.load(std::memory_order_acquire);
  for (std::size_t g = 0; g < groups; ++g) {
    if (m.progress.over.load(std::memory_order_relaxed)) return;
    const CellSpan span = m.spans[g];
    const std::size_t lo = g * kGroupPoints, hi = std::min(lo + kGroupPoints, count);
    if (span.hi >= 0) {
      // The rows of the group's lowest and highest cells bound every row it holds.
      const int r_lo = rowOf(span.lo), r_hi = rowOf(span.hi);
      const int rows_ring = std::max(std::abs(r_lo - centre), std::abs(r_hi - centre));
      if (rows_ring > ring) ring = m.progress.ring.load(std::memory_order_acquire);
      if (rows_ring > ring) continue;
      bool final_cells = true;
      for (std::size_t i = lo; i < hi && final_cells; ++i) {
        if (cells[i] < 0) continue;  // outside the grid: unclassified, no cell read
        const int r = rowOf(cells[i]);
        const int c = cells[i] - r * n;
        final_cells = ringOf(r, c) <= ring &&
                      (!clamped || (r >= 2 && r < n - 2 && c >= disc_lo[r] && c < disc_hi[r]));
      }
      if (!final_cells) continue;
    }
    // The logical cells are read here for the last time: each point's physical offset takes
    // its place, for the bands' layers pass (classify).
    classifyPoints(in, lo, hi, labels, counts, m.cell.data() + lo, nullptr);
    m.labelled_groups[g / 64] |= std::uint64_t{1} << (g % 64);
  }
}

// ALGORITHM 3.4: obstacle if z > h + t, with the tolerance t from the distance and the cell's
// variance; every point inside the grid is classified (Appendix A.7 fix). Then the obstacle
// layer (obstacle points per cell in this scan) and the observed layer (1 where a classified
// point fell since the cell entered the window). On one thread both follow each block while its
// records are in L1; on more, the layers come after, each thread owning a band of rows.
void GroundSegmenter::classify(std::vector<std::uint8_t>& labels) {
  Impl& m = *impl_;
  const int n = grid_.cells();
  const std::size_t count = map_points_.size();
  labels.resize(count);
  const int parts = m.tasks;
  const PointClassification in = classificationInput();
  std::uint8_t* const out = labels.data();

  // The obstacle layer is 0 but where the last scan counted obstacles: reset those cells' share
  // `part` of `parts` (physical offsets: the grid moved since, so a band's list may hold cells
  // of any band now; only the point labelling, which does not read the layer, runs beside it).
  float* const obstacles = grid_.layer(obstacle_layer_);
  float* const observed = grid_.layer(observed_layer_);
  auto resetObstacles = [&](int part, int parts_total) {
    for (std::size_t band = 0; band < m.obstacle_cells.size(); ++band) {
      const int* cells = m.obstacle_cells[band].data();
      const auto [lo, hi] = chunk(m.obstacle_count[band], parts_total, part);
      for (std::size_t k = lo; k < hi; ++k) obstacles[cells[k]] = 0.f;
    }
  };
  // The layers for the points [lo, hi), at the physical offsets classification wrote (`offsets`,
  // indexed from lo), whose offset lies in the `span` offsets from `from` (modulo N², the rows of
  // a band); cells whose first obstacle this is are appended to `first`.
  const int cells_total = n * n;
  auto markLayers = [&](std::size_t lo, std::size_t hi, const std::int32_t* offsets, int from,
                        int span, int* first) {
    for (std::size_t i = lo; i < hi; ++i) {
      const std::uint8_t label = out[i];
      const std::int32_t o = offsets[i - lo];
      int within = o - from;
      if (within < 0) within += cells_total;
      if (label == static_cast<std::uint8_t>(Label::kUnclassified) || within >= span) continue;
      observed[o] = 1.f;
      if (label == static_cast<std::uint8_t>(Label::kObstacle)) {
        if (obstacles[o] == 0.f) *first++ = o;
        obstacles[o] += 1.f;
      }
    }
    return first;
  };

  std::size_t totals[4] = {0, 0, 0, 0};
  if (m.pool.size() == 1) {
    resetObstacles(0, 1);
    // The layers as each point is labelled, in input order.
    int* const first = m.obstacle_cells[0].data();
    LayerMarks marks{observed, obstacles, first};
    classifyPoints(in, 0, count, out, totals, nullptr, &marks);
    m.obstacle_count[0] = static_cast<std::size_t>(marks.first - first);
  } else {
    m.pool.run(parts, [&](int part) {
      const auto [lo, hi] = chunk(count, parts, part);
      std::size_t* c = m.part_label_counts[static_cast<std::size_t>(part)].data();
      std::fill(c, c + 4, 0);
      // The logical cells are read here for the last time: each point's physical offset takes
      // its place (the bands' layers pass below reads it; the next scan's indexing rewrites it).
      // The groups labelled beside the spiral are left out.
      auto labelled = [&](std::size_t i) {
        const std::size_t g = i / kGroupPoints;
        return (m.labelled_groups[g / 64] >> (g % 64) & 1) != 0;
      };
      const std::size_t part_end = hi;  // (a lambda may not name a structured binding in C++17)
      auto groupEnd = [&](std::size_t i) {
        return std::min((i / kGroupPoints + 1) * kGroupPoints, part_end);
      };
      for (std::size_t i = lo; i < hi;) {
        if (labelled(i)) {
          i = groupEnd(i);
          continue;
        }
        std::size_t j = groupEnd(i);
        while (j < hi && !labelled(j)) j = groupEnd(j);
        classifyPoints(in, i, j, out, c, m.cell.data() + i, nullptr);
        i = j;
      }
      resetObstacles(part, parts);
    });
    for (int part = 0; part <= parts; ++part) {
      for (int k = 0; k < 4; ++k)
        totals[k] += m.part_label_counts[static_cast<std::size_t>(part)][k];
    }
    const int bands = m.pool.size();
    m.pool.run(bands, [&](int band) {
      const auto [row_lo, row_hi] = chunk(static_cast<std::size_t>(n), bands, band);
      int* const first = m.obstacle_cells[static_cast<std::size_t>(band)].data();
      int* end = first;
      const int cell_lo = static_cast<int>(row_lo) * n, cell_hi = static_cast<int>(row_hi) * n;
      // The band's rows in the layers: from the physical row of its first, N · rows offsets on.
      const int from = (static_cast<int>(row_lo) + in.grid.row0) % n * n;
      forEachBandRun(m.spans.data(), count, cell_lo, cell_hi, [&](std::size_t lo, std::size_t hi) {
        end = markLayers(lo, hi, m.cell.data() + lo, from, cell_hi - cell_lo, end);
      });
      m.obstacle_count[static_cast<std::size_t>(band)] = static_cast<std::size_t>(end - first);
    });
  }
  counts_ = SegmentationCounts{};
  counts_.points = count;
  counts_.unclassified = totals[static_cast<int>(Label::kUnclassified)];
  counts_.ground = totals[static_cast<int>(Label::kGround)];
  counts_.obstacle = totals[static_cast<int>(Label::kObstacle)];
  counts_.outlier = totals[static_cast<int>(Label::kOutlier)];
}

}  // namespace terragrid
