#pragma once
// Writer fusion: how a store shared by several servers (PostgreSQL) turns the rows that each
// writer keeps for one chunk or region into the one chunk or region a reader gets.
//
// Each writer (a server, `store.writer`) owns one row per key and replaces it at every
// checkpoint, so a re-write of the same observations replaces that writer's row instead of being
// fused with itself. A writer's live map starts from what it read of the store, so its row may
// carry copies of another writer's values: both merges are therefore idempotent (merging a value
// with a copy of itself gives the value), commutative and associative, and a copy never counts
// as new evidence. See docs/architecture.md, "Several servers on one PostgreSQL".
#include <string>
#include <vector>

#include "terragrid/store/map_store.hpp"

namespace terragrid::store {

// One writer's row of a chunk or region.
struct WriterChunk {
  std::string writer;
  TerrainChunk chunk;
};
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
