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
#include <string>
#include <vector>

#include "terragrid/store/map_store.hpp"

namespace terragrid::store {

// One writer's row of a region (a chunk's: WriterChunk, map_store.hpp).
struct WriterRegion {
  std::string writer;
  ObstacleRegion region;
};

// Terrain, per cell, over the rows whose cell was observed (a writer whose window merely covered
// the cell has its base plane there, which must not pull the height): height the
// confidence-weighted mean (the grid's fusion rule, each writer's confidence its weight),
// confidence and `observed` the maximum, the obstacle count that of the most recently updated
// row. No row observed it: the row of highest confidence. Rows are taken in writer order, so the
// float sums are the same on every server. `updated_s` is the newest row's. Needs ≥ 1 row.
TerrainChunk fuseWriterChunks(std::vector<WriterChunk> rows);

// Obstacles, per voxel of the union of the trees (OctoMap .ot, same resolution and origin): the
// log-odds of largest magnitude (the most certain writer), occupied winning a tie; a voxel one
// tree does not know takes the other's. Throws StoreError(kCorrupt) for a blob that is not an
// OcTree or trees of different resolutions. Needs ≥ 1 row.
ObstacleRegion mergeWriterRegions(std::vector<WriterRegion> rows);

}  // namespace terragrid::store
