#pragma once
// Writer fusion: how a store turns the rows that each writer keeps for one chunk or region into
// the one chunk or region a reader gets.
//
// Terrain: each vehicle (on any server) owns one row per chunk key and replaces it at every
// checkpoint; its window warm-starts from its own row only, so no row carries another vehicle's
// values and the fused map depends on the vehicles' streams alone, not on how they interleave or
// when anyone committed (docs/architecture.md, "One row per vehicle"). Obstacles: one row per
// server (its one octree); a server's tree starts from the merged store, so the region merge is
// idempotent (merging a value with a copy of itself gives the value), commutative and associative.
#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "terragrid/store/map_store.hpp"

namespace terragrid::store {

// One writer's row of a region (a chunk's: WriterChunk, map_store.hpp).
struct WriterRegion {
  std::string writer;
  ObstacleRegion region;
};

// One terrain cell over several writers' cells: the stored rows of a chunk (fuseWriterChunks) and
// the live windows over one place (server/fleet_terrain.cpp) both fuse with it, so a place answers
// the same while vehicles' windows cover it and after they left it. Over the cells that were
// observed (a window that merely covered the cell has its base plane there, which must not pull
// the height): height the confidence-weighted mean (the grid's fusion rule, each writer's
// confidence its weight), confidence and `observed` the maximum, the obstacle count that of the
// most confident observer; one observer (or no weight): that observer's cell. None observed it:
// the most confident cell. A tie in confidence goes to the first added. The rank is confidence,
// not update time, because live windows have no per-cell update time; the caller adds in a fixed
// order (writer order, window order) so the float sums are the same bits on every server.
class CellFusion {
 public:
  void add(const TerrainCell& c) {
    if (added_ == 0 || c.confidence > top_.confidence) top_ = c;
    ++added_;
    if (!(c.observed > 0.f) || !std::isfinite(c.height)) return;
    if (observers_ == 0 || c.confidence > top_observed_.confidence) top_observed_ = c;
    ++observers_;
    weighted_ += static_cast<double>(c.confidence) * c.height;
    weight_ += c.confidence;
    confidence_ = std::max(confidence_, c.confidence);
    observed_ = std::max(observed_, c.observed);
  }
  // Whether any cell was added.
  bool any() const { return added_ > 0; }
  // The fused cell; needs ≥ 1 add().
  TerrainCell result() const {
    if (observers_ == 0) return top_;
    if (observers_ == 1 || !(weight_ > 0.0)) return top_observed_;
    return {static_cast<float>(weighted_ / weight_), confidence_, observed_,
            top_observed_.obstacles};
  }

 private:
  double weighted_ = 0.0, weight_ = 0.0;
  float confidence_ = 0.f, observed_ = 0.f;
  int added_ = 0, observers_ = 0;
  TerrainCell top_{}, top_observed_{};  // the most confident cell; the most confident observer
};

// Terrain, per cell, the rows' cells by CellFusion, taken in writer order. `updated_s` is the
// newest row's. Needs ≥ 1 row.
TerrainChunk fuseWriterChunks(std::vector<WriterChunk> rows);

// Obstacles, per voxel of the union of the trees (OctoMap .ot, same resolution and origin): the
// log-odds of largest magnitude (the most certain writer), occupied winning a tie; a voxel one
// tree does not know takes the other's. Throws StoreError(kCorrupt) for a blob that is not an
// OcTree or trees of different resolutions. Needs ≥ 1 row.
ObstacleRegion mergeWriterRegions(std::vector<WriterRegion> rows);

}  // namespace terragrid::store
