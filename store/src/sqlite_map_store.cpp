#include "terragrid/store/sqlite_map_store.hpp"

#include "terragrid/store/writer_fusion.hpp"
#include "terragrid/wait_account.hpp"

#include <fcntl.h>
#include <sqlite3.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <functional>
#include <limits>
#include <type_traits>

namespace terragrid::store {
namespace {

// The statements every connection prepares once.
enum Statement {
  kGetMeta,
  kPutMeta,
  kGetChunk,
  kGetOwnChunk,
  kGetChunks,
  kInsertChunk,
  kUpdateChunk,
  kKeyRows,
  kGetRegion,
  kGetRegions,
  kInsertRegion,
  kUpdateRegion,
  kDeleteRegion,
  kRegionRow,
  kRegionKeys,
  kChunkKeys,
  kBegin,
  kCommit,
  kRollback,
  kStatementCount
};

const char* const kStatementText[kStatementCount] = {
    "SELECT value FROM meta WHERE key = ?1",
    "INSERT INTO meta(key, value) VALUES (?1, ?2) "
    "ON CONFLICT(key) DO UPDATE SET value = excluded.value",
    "SELECT writer, updated, cells FROM terrain_chunk WHERE cx = ?1 AND cy = ?2",
    "SELECT updated, cells FROM terrain_chunk WHERE cx = ?1 AND cy = ?2 AND writer = ?3",
    // In key order, so a key's rows come together.
    "SELECT cx, cy, writer, updated, cells FROM terrain_chunk "
    "WHERE cx BETWEEN ?1 AND ?2 AND cy BETWEEN ?3 AND ?4 ORDER BY cx, cy",
    // Insert, else update: the store learns which rows are new, and of those which keys (its
    // extent is kept, not scanned).
    "INSERT INTO terrain_chunk(cx, cy, writer, updated, cells) VALUES (?1, ?2, ?5, ?3, ?4) "
    "ON CONFLICT(cx, cy, writer) DO NOTHING",
    "UPDATE terrain_chunk SET updated = ?3, cells = ?4 WHERE cx = ?1 AND cy = ?2 AND writer = ?5",
    "SELECT count(*) FROM terrain_chunk WHERE cx = ?1 AND cy = ?2",
    "SELECT updated, ox, oy, oz, octree FROM obstacle_region WHERE rx = ?1 AND ry = ?2",
    "SELECT rx, ry, updated, ox, oy, oz, octree FROM obstacle_region "
    "WHERE rx BETWEEN ?1 AND ?2 AND ry BETWEEN ?3 AND ?4",
    "INSERT INTO obstacle_region(rx, ry, updated, ox, oy, oz, octree) "
    "VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7) ON CONFLICT(rx, ry) DO NOTHING",
    "UPDATE obstacle_region SET updated = ?3, ox = ?4, oy = ?5, oz = ?6, octree = ?7 "
    "WHERE rx = ?1 AND ry = ?2",
    "DELETE FROM obstacle_region WHERE rx = ?1 AND ry = ?2",
    // An updated row's rowid for its bytes (writeRegionBytes); an inserted row's is
    // sqlite3_last_insert_rowid. (UPDATE … RETURNING rowid made the zero blob real: 6.5 MB of
    // SQLite heap above the writer's for a 4 MB region, SqliteMapStore.TheWriterHoldsNoCopy….)
    "SELECT rowid FROM obstacle_region WHERE rx = ?1 AND ry = ?2",
    "SELECT rx, ry FROM obstacle_region",
    "SELECT DISTINCT cx, cy FROM terrain_chunk",
    "BEGIN IMMEDIATE",
    "COMMIT",
    "ROLLBACK",
};

const char* const kCreateSchema =
    "CREATE TABLE schema_version(version INTEGER NOT NULL);"
    "CREATE TABLE meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);"
    "CREATE TABLE terrain_chunk(cx INTEGER NOT NULL, cy INTEGER NOT NULL, writer TEXT NOT NULL,"
    " updated REAL NOT NULL, cells BLOB NOT NULL, PRIMARY KEY(cx, cy, writer));"
    "CREATE TABLE obstacle_region(rx INTEGER NOT NULL, ry INTEGER NOT NULL,"
    " updated REAL NOT NULL, ox REAL NOT NULL, oy REAL NOT NULL, oz REAL NOT NULL,"
    " octree BLOB NOT NULL, PRIMARY KEY(rx, ry));";

std::string text(double v) {
  char buf[40];
  std::snprintf(buf, sizeof(buf), "%.17g", v);
  return buf;
}

StoreError::Kind kindOf(int code, StoreError::Kind otherwise) {
  switch (code & 0xff) {
    case SQLITE_FULL:
      return StoreError::Kind::kFull;
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
      return StoreError::Kind::kCorrupt;
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
      return StoreError::Kind::kInUse;
    default:
      return otherwise;
  }
}

// The corners of the box around two keys.
ChunkKey lowerCorner(const ChunkKey& a, const ChunkKey& b) {
  return {std::min(a.cx, b.cx), std::min(a.cy, b.cy)};
}
ChunkKey upperCorner(const ChunkKey& a, const ChunkKey& b) {
  return {std::max(a.cx, b.cx), std::max(a.cy, b.cy)};
}
RegionKey lowerCorner(const RegionKey& a, const RegionKey& b) {
  return {std::min(a.rx, b.rx), std::min(a.ry, b.ry)};
}
RegionKey upperCorner(const RegionKey& a, const RegionKey& b) {
  return {std::max(a.rx, b.rx), std::max(a.ry, b.ry)};
}
// Grows a stored key range [lo, hi] (holding `n` keys) by `add_n` keys in [add_lo, add_hi].
template <class Key>
void growRange(std::size_t& n, Key& lo, Key& hi, std::size_t add_n, const Key& add_lo,
               const Key& add_hi) {
  if (add_n == 0) return;
  lo = n == 0 ? add_lo : lowerCorner(lo, add_lo);
  hi = n == 0 ? add_hi : upperCorner(hi, add_hi);
  n += add_n;
}

}  // namespace

struct SqliteMapStore::Connection {
  sqlite3* db = nullptr;
  sqlite3_stmt* statements[kStatementCount] = {};
  ~Connection() {
    for (sqlite3_stmt* s : statements) sqlite3_finalize(s);
    if (db) sqlite3_close(db);
  }
};

// Resets a statement when it goes out of scope (also on a throw), so the connection holds no
// read transaction open between calls.
class StatementUse {
 public:
  explicit StatementUse(sqlite3_stmt* s) : s_(s) {}
  ~StatementUse() {
    sqlite3_reset(s_);
    sqlite3_clear_bindings(s_);
  }
  sqlite3_stmt* operator*() const { return s_; }
  StatementUse(const StatementUse&) = delete;
  StatementUse& operator=(const StatementUse&) = delete;

 private:
  sqlite3_stmt* s_;
};

namespace {
// Set by markLoaderThread: this thread's reads are loads into the live map (the keeper's).
thread_local bool t_loader = false;
// What a loader's connection keeps of its page cache when it goes back to the pool: a region
// load reads 60-250 pages (0.25-1 MB) that no one reads again before the next commit resets
// every reader's cache (WAL), and the keeper's reader was full (2000 KiB) through the revisits.
constexpr int kLoaderKeptBytes = 256 * 1024;
}  // namespace

// A read connection for one call. Every reader has its own (taken from the idle ones, else
// opened): with WAL none of them waits for the writer or for another reader, so a tile far behind
// the vehicle is not queued behind the keeper's prefetch or a checkpoint's reads. The far reads
// take the idle connection used last (the back: the tables' upper pages it read still there), a
// loader the front, where its emptied connections go back.
struct SqliteMapStore::Lease {
  explicit Lease(SqliteMapStore& store) : store_(store), loader_(t_loader) {
    {
      TimedLock lock(store.pool_mutex_, "store_pool");
      auto& idle = store.idle_readers_;
      if (!idle.empty()) {
        if (loader_) {
          c_ = std::move(idle.front());
          idle.erase(idle.begin());
        } else {
          c_ = std::move(idle.back());
          idle.pop_back();
        }
        return;
      }
    }
    c_ = std::make_unique<Connection>();
    store.openConnection(*c_, false);
    store.prepare(*c_);
  }
  ~Lease() {
    if (loader_) {
      int used = 0, highest = 0;
      if (sqlite3_db_status(c_->db, SQLITE_DBSTATUS_CACHE_USED, &used, &highest, 0) == SQLITE_OK &&
          used > kLoaderKeptBytes)
        sqlite3_db_release_memory(c_->db);
    }
    TimedLock lock(store_.pool_mutex_, "store_pool");
    auto& idle = store_.idle_readers_;
    if (idle.size() >= kIdleReaders) return;
    if (loader_)
      idle.insert(idle.begin(), std::move(c_));
    else
      idle.push_back(std::move(c_));
  }
  Connection& operator*() { return *c_; }
  Lease(const Lease&) = delete;
  Lease& operator=(const Lease&) = delete;

 private:
  static constexpr std::size_t kIdleReaders = 8;  // more readers at once open (and close) their own
  SqliteMapStore& store_;
  const bool loader_;
  std::unique_ptr<Connection> c_;
};

void SqliteMapStore::markLoaderThread() { t_loader = true; }

void SqliteMapStore::prepare(Connection& c) {
  for (int i = 0; i < kStatementCount; ++i) {
    if (c.statements[i]) continue;
    if (sqlite3_prepare_v3(c.db, kStatementText[i], -1, SQLITE_PREPARE_PERSISTENT, &c.statements[i],
                           nullptr) != SQLITE_OK)
      fail(StoreError::Kind::kSchema, "cannot prepare statements", c.db);
  }
}

void SqliteMapStore::fail(StoreError::Kind kind, const std::string& what, sqlite3* db) const {
  const int code = db ? sqlite3_extended_errcode(db) : SQLITE_ERROR;
  const std::string detail = db ? sqlite3_errmsg(db) : "unknown error";
  const StoreError::Kind k = kindOf(code, kind);
  std::string message = "map store " + path_ + ": " + what + ": " + detail;
  if (k == StoreError::Kind::kCorrupt)
    message += " (the file is damaged or not an SQLite database; it was left untouched)";
  throw StoreError(k, message);
}

SqliteMapStore::SqliteMapStore(const std::string& path) : path_(path) {
  // One server per store: the second would fight the first over every chunk.
  lock_fd_ = ::open((path + ".lock").c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (lock_fd_ < 0)
    throw StoreError(StoreError::Kind::kOpen, "map store " + path + ": cannot create " + path +
                                                  ".lock: " + std::strerror(errno));
  if (flock(lock_fd_, LOCK_EX | LOCK_NB) != 0) {
    ::close(lock_fd_);
    lock_fd_ = -1;
    throw StoreError(StoreError::Kind::kInUse,
                     "map store " + path + ": in use by another process (" + path + ".lock)");
  }
  try {
    writer_ = std::make_unique<Connection>();
    openConnection(*writer_, true);
    checkSchema();
    Lease reader(*this);
    if (auto l = readLayout(*reader)) chunk_cells_ = l->chunk_cells;
    extent_ = scanExtent(*reader);  // once; write() and clear() keep it from here on
  } catch (...) {
    writer_.reset();
    idle_readers_.clear();
    ::close(lock_fd_);
    lock_fd_ = -1;
    throw;
  }
}

SqliteMapStore::~SqliteMapStore() {
  idle_readers_.clear();
  writer_.reset();  // the last connection checkpoints the WAL into the database
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

void SqliteMapStore::openConnection(Connection& c, bool writer) {
  const int flags =
      SQLITE_OPEN_READWRITE | SQLITE_OPEN_FULLMUTEX | (writer ? SQLITE_OPEN_CREATE : 0);
  if (sqlite3_open_v2(path_.c_str(), &c.db, flags, nullptr) != SQLITE_OK)
    fail(StoreError::Kind::kOpen, "cannot open", c.db);
  sqlite3_extended_result_codes(c.db, 1);
  sqlite3_busy_timeout(c.db, 5000);
  // The first statement reads the header: a file that is not a database fails here.
  if (sqlite3_exec(c.db, "PRAGMA journal_mode=WAL; PRAGMA synchronous=NORMAL;", nullptr, nullptr,
                   nullptr) != SQLITE_OK)
    fail(StoreError::Kind::kOpen, "cannot switch to WAL", c.db);
  // The writer's page cache: 256 KiB, where SQLite's default is 2000 KiB. A checkpoint writes
  // ~14-18 region files of 0.3-5 MB and ~190 chunk rows that nothing reads back in the
  // transaction; the default cache filled with their pages (SQLite's heap 1.5-2.3 MiB at the
  // 21 km drive's km highs that met a checkpoint, docs/benchmarks.md, seventeenth session), and
  // pages past the cache go on to the WAL as they are written (spilled) instead of at the commit.
  if (writer &&
      sqlite3_exec(c.db, "PRAGMA cache_size=-256;", nullptr, nullptr, nullptr) != SQLITE_OK)
    fail(StoreError::Kind::kOpen, "cannot set the writer's cache size", c.db);
}

void SqliteMapStore::checkSchema() {
  sqlite3* db = writer_->db;
  auto count = [&](const char* sql) {
    sqlite3_stmt* s = nullptr;
    if (sqlite3_prepare_v2(db, sql, -1, &s, nullptr) != SQLITE_OK)
      fail(StoreError::Kind::kCorrupt, "cannot read the schema", db);
    const int rc = sqlite3_step(s);
    const std::int64_t n = rc == SQLITE_ROW ? sqlite3_column_int64(s, 0) : 0;
    sqlite3_finalize(s);
    if (rc != SQLITE_ROW) fail(StoreError::Kind::kCorrupt, "cannot read the schema", db);
    return n;
  };
  const std::int64_t tables = count("SELECT count(*) FROM sqlite_master");
  if (tables == 0) {
    const std::string create = std::string("BEGIN;") + kCreateSchema +
                               "INSERT INTO schema_version(version) VALUES (" +
                               std::to_string(kSchemaVersion) + ");COMMIT;";
    if (sqlite3_exec(db, create.c_str(), nullptr, nullptr, nullptr) != SQLITE_OK) {
      sqlite3_exec(db, "ROLLBACK", nullptr, nullptr, nullptr);
      fail(StoreError::Kind::kOpen, "cannot create the schema", db);
    }
  } else {
    if (count("SELECT count(*) FROM sqlite_master WHERE type = 'table' AND "
              "name = 'schema_version'") == 0)
      throw StoreError(StoreError::Kind::kSchema,
                       "map store " + path_ +
                           ": not a terragrid map store (an SQLite database without a "
                           "schema_version table); it was left untouched");
    const std::int64_t version = count("SELECT coalesce(max(version), -1) FROM schema_version");
    if (version != kSchemaVersion)
      throw StoreError(
          StoreError::Kind::kSchema,
          "map store " + path_ + ": schema version " + std::to_string(version) +
              (version < kSchemaVersion ? " is older than" : " is newer than") +
              " this server's version " + std::to_string(kSchemaVersion) +
              (version < kSchemaVersion ? " (written by an older terragrid)"
                                        : " (written by a newer terragrid)") +
              "; it was left untouched: use a matching terragrid or another store.path");
  }
  // Every table the statements need; a damaged schema fails to prepare.
  for (int i = 0; i < kStatementCount; ++i) {
    if (sqlite3_prepare_v3(db, kStatementText[i], -1, SQLITE_PREPARE_PERSISTENT,
                           &writer_->statements[i], nullptr) != SQLITE_OK)
      fail(StoreError::Kind::kSchema,
           "the tables do not match schema version " + std::to_string(kSchemaVersion), db);
  }
}

std::optional<MapLayout> SqliteMapStore::readLayout(Connection& c) {
  prepare(c);
  auto get = [&](const char* key) -> std::optional<std::string> {
    StatementUse s(c.statements[kGetMeta]);
    sqlite3_bind_text(*s, 1, key, -1, SQLITE_STATIC);
    const int rc = sqlite3_step(*s);
    if (rc == SQLITE_ROW)
      return std::string(reinterpret_cast<const char*>(sqlite3_column_text(*s, 0)));
    if (rc != SQLITE_DONE) fail(StoreError::Kind::kRead, "cannot read the layout", c.db);
    return std::nullopt;
  };
  const auto cells = get("chunk_cells");
  if (!cells) return std::nullopt;
  MapLayout l;
  try {
    l.chunk_cells = std::stoi(*cells);
    l.lattice.corner.x() = std::stod(get("lattice_corner_x").value_or(""));
    l.lattice.corner.y() = std::stod(get("lattice_corner_y").value_or(""));
    l.lattice.resolution = std::stod(get("resolution_m").value_or(""));
    l.region_size_m = std::stod(get("region_size_m").value_or(""));
    l.octree_resolution_m = std::stod(get("octree_resolution_m").value_or(""));
  } catch (const std::exception&) {
    throw StoreError(
        StoreError::Kind::kCorrupt,
        "map store " + path_ + ": the layout in table meta is incomplete or not numbers");
  }
  if (l.chunk_cells <= 0 || !(l.lattice.resolution > 0.0))
    throw StoreError(StoreError::Kind::kCorrupt, "map store " + path_ + ": invalid layout in meta");
  return l;
}

std::optional<MapLayout> SqliteMapStore::layout() {
  Lease reader(*this);
  return readLayout(*reader);
}

void SqliteMapStore::write(const StoreBatch& batch) {
  if (batch.empty()) return;
  std::lock_guard lock(write_mutex_);
  Connection& c = *writer_;
  sqlite3* db = c.db;
  auto step = [&](sqlite3_stmt* s, const char* what) {
    if (sqlite3_step(s) != SQLITE_DONE) fail(StoreError::Kind::kWrite, what, db);
  };
  {
    StatementUse begin(c.statements[kBegin]);
    step(*begin, "cannot begin a transaction");
  }
  // What this batch adds to the extent, applied once it is committed.
  StoreExtent added;
  auto grow = [](std::size_t& count, auto& lo, auto& hi, const auto& k) {
    if (count++ == 0) {
      lo = hi = k;
      return;
    }
    using K = std::decay_t<decltype(k)>;
    if constexpr (std::is_same_v<K, ChunkKey>) {
      lo = {std::min(lo.cx, k.cx), std::min(lo.cy, k.cy)};
      hi = {std::max(hi.cx, k.cx), std::max(hi.cy, k.cy)};
    } else {
      lo = {std::min(lo.rx, k.rx), std::min(lo.ry, k.ry)};
      hi = {std::max(hi.rx, k.rx), std::max(hi.ry, k.ry)};
    }
  };
  std::size_t deleted = 0;
  try {
    int n = chunk_cells_;
    if (batch.layout) {
      const MapLayout& l = *batch.layout;
      const std::pair<const char*, std::string> rows[] = {
          {"chunk_cells", std::to_string(l.chunk_cells)},
          {"lattice_corner_x", text(l.lattice.corner.x())},
          {"lattice_corner_y", text(l.lattice.corner.y())},
          {"resolution_m", text(l.lattice.resolution)},
          {"region_size_m", text(l.region_size_m)},
          {"octree_resolution_m", text(l.octree_resolution_m)},
      };
      for (const auto& [key, value] : rows) {
        StatementUse s(c.statements[kPutMeta]);
        sqlite3_bind_text(*s, 1, key, -1, SQLITE_STATIC);
        sqlite3_bind_text(*s, 2, value.c_str(), -1, SQLITE_TRANSIENT);
        step(*s, "cannot write the layout");
      }
      n = l.chunk_cells;
    }
    const std::size_t chunk_bytes = n > 0 ? static_cast<std::size_t>(n) * n * 4 * sizeof(float) : 0;
    auto putChunk = [&](const ChunkKey& key, double updated_s, const std::string& blob,
                        const std::string& vehicle) {
      if (n <= 0 || blob.size() != chunk_bytes)
        throw StoreError(StoreError::Kind::kWrite,
                         "map store " + path_ + ": a chunk of " +
                             std::to_string(blob.size() / (4 * sizeof(float))) +
                             " cells does not fit the layout (write the layout first)");
      for (const Statement which : {kInsertChunk, kUpdateChunk}) {
        StatementUse s(c.statements[which]);
        sqlite3_bind_int64(*s, 1, key.cx);
        sqlite3_bind_int64(*s, 2, key.cy);
        sqlite3_bind_double(*s, 3, updated_s);
        sqlite3_bind_blob(*s, 4, blob.data(), static_cast<int>(blob.size()), SQLITE_STATIC);
        sqlite3_bind_text(*s, 5, vehicle.data(), static_cast<int>(vehicle.size()), SQLITE_STATIC);
        step(*s, "cannot write a terrain chunk");
        if (which == kInsertChunk && sqlite3_changes(db) == 1) {
          // A new row; a new key only if no other vehicle has a row there.
          if (keyRows(c, key) == 1) grow(added.chunks, added.chunk_min, added.chunk_max, key);
          break;
        }
      }
    };
    std::string blob;  // one chunk's cells at a time (ChunkSource)
    batch.eachChunkBlob(blob, putChunk);
    // A region's row with a zero blob of its file's size, its rowid returned; the bytes are
    // written into the row's pages afterwards (writeRegionBytes, or a source's pieces): a bound
    // blob is first copied whole into the row's record, a second copy of the region's file beside
    // the caller's while the pages take it (0.3-4 MB on a revisit).
    auto putRegionRow = [&](const RegionKey& key, double updated_s, const Eigen::Vector3d& origin,
                            std::size_t size) -> sqlite3_int64 {
      for (const Statement which : {kInsertRegion, kUpdateRegion}) {
        StatementUse s(c.statements[which]);
        sqlite3_bind_int64(*s, 1, key.rx);
        sqlite3_bind_int64(*s, 2, key.ry);
        sqlite3_bind_double(*s, 3, updated_s);
        sqlite3_bind_double(*s, 4, origin.x());
        sqlite3_bind_double(*s, 5, origin.y());
        sqlite3_bind_double(*s, 6, origin.z());
        sqlite3_bind_zeroblob64(*s, 7, size);
        step(*s, "cannot write an obstacle region");
        if (which == kInsertRegion) {
          if (sqlite3_changes(db) != 1) continue;  // there already: updated next
          grow(added.regions, added.region_min, added.region_max, key);
          return sqlite3_last_insert_rowid(db);
        }
      }
      StatementUse r(c.statements[kRegionRow]);
      sqlite3_bind_int64(*r, 1, key.rx);
      sqlite3_bind_int64(*r, 2, key.ry);
      if (sqlite3_step(*r) != SQLITE_ROW)
        fail(StoreError::Kind::kWrite, "cannot find the obstacle region just written", db);
      return sqlite3_column_int64(*r, 0);
    };
    auto putRegion = [&](const RegionKey& key, double updated_s, const Eigen::Vector3d& origin,
                         const std::string& octree) {
      writeRegionBytes(c, putRegionRow(key, updated_s, origin, octree.size()), octree);
    };
    for (const ObstacleRegion& region : batch.regions)
      putRegion(region.key, region.updated_s, region.origin, region.octree);
    // A source that streams writes its pieces straight into the row's blob (RegionSource::stream:
    // no file whole in memory, and with the writer's small cache few of its pages); one that
    // cannot fills the one buffer.
    struct BlobSink final : RegionFileSink {
      SqliteMapStore& store;
      sqlite3* db;
      std::function<sqlite3_int64(std::size_t)> row;
      sqlite3_blob* blob = nullptr;
      bool begun = false;
      std::size_t size = 0;
      BlobSink(SqliteMapStore& st, sqlite3* d, std::function<sqlite3_int64(std::size_t)> r)
          : store(st), db(d), row(std::move(r)) {}
      ~BlobSink() override { sqlite3_blob_close(blob); }  // a null handle is a no-op
      BlobSink(const BlobSink&) = delete;
      BlobSink& operator=(const BlobSink&) = delete;
      void begin(std::size_t n) override {
        if (begun || n == 0 || n > static_cast<std::size_t>(std::numeric_limits<int>::max()))
          throw StoreError(StoreError::Kind::kWrite, "map store " + store.path_ +
                                                         ": a region file of " + std::to_string(n) +
                                                         " bytes cannot be written");
        begun = true;
        size = n;
        if (sqlite3_blob_open(db, "main", "obstacle_region", "octree", row(n), 1, &blob) !=
            SQLITE_OK)
          store.fail(StoreError::Kind::kWrite, "cannot write an obstacle region", db);
      }
      void write(std::size_t offset, const char* data, std::size_t n) override {
        if (blob == nullptr || offset > size || n > size - offset)
          throw StoreError(StoreError::Kind::kWrite,
                           "map store " + store.path_ + ": a region's piece outside its file");
        if (sqlite3_blob_write(blob, data, static_cast<int>(n), static_cast<int>(offset)) !=
            SQLITE_OK)
          store.fail(StoreError::Kind::kWrite, "cannot write an obstacle region", db);
      }
      void close() {
        const int rc = sqlite3_blob_close(blob);
        blob = nullptr;
        if (rc != SQLITE_OK)
          store.fail(StoreError::Kind::kWrite, "cannot write an obstacle region", db);
      }
    };
    std::string buffer;  // one region's bytes at a time (RegionSource)
    for (const RegionSource& source : batch.region_sources) {
      if (source.stream) {
        BlobSink sink(*this, db, [&](std::size_t size) {
          return putRegionRow(source.key, source.updated_s, source.origin, size);
        });
        const bool streamed = source.stream(sink);
        if (sink.begun) sink.close();
        if (streamed || sink.begun) continue;
      }
      buffer.clear();
      const std::string& octree = source.bytes(buffer);
      if (!octree.empty()) putRegion(source.key, source.updated_s, source.origin, octree);
    }
    for (const RegionKey& k : batch.deleted_regions) {
      StatementUse s(c.statements[kDeleteRegion]);
      sqlite3_bind_int64(*s, 1, k.rx);
      sqlite3_bind_int64(*s, 2, k.ry);
      step(*s, "cannot delete an obstacle region");
      deleted += static_cast<std::size_t>(sqlite3_changes(db));
    }
    {
      StatementUse commit(c.statements[kCommit]);
      step(*commit, "cannot commit");
    }
    chunk_cells_ = n;
    // Between checkpoints the writer keeps no pages. Its cache (SQLite's default, 2000 KiB)
    // held at a commit the last pages it wrote, the last region files' (a checkpoint writes
    // ~14-18 of 0.3-1 MB each after its chunks, far more than the cache holds), which the next
    // checkpoint does not read: its first reads of the tables' upper pages come from the file.
    sqlite3_db_release_memory(db);
  } catch (...) {
    // A failed COMMIT may already have rolled back; ROLLBACK then just reports "no transaction".
    if (!sqlite3_get_autocommit(db)) {
      StatementUse rollback(c.statements[kRollback]);
      sqlite3_step(*rollback);
    }
    throw;
  }
  // Committed: the extent grows by the new keys (a deletion may shrink the regions' range:
  // those few rows are counted again).
  std::optional<StoreExtent> regions_now;
  if (deleted > 0) {
    try {
      regions_now = scanExtent(c);
    } catch (const StoreError&) {
    }
  }
  std::lock_guard extent(extent_mutex_);
  StoreExtent& e = extent_;
  growRange(e.chunks, e.chunk_min, e.chunk_max, added.chunks, added.chunk_min, added.chunk_max);
  if (regions_now) {
    e.regions = regions_now->regions;
    e.region_min = regions_now->region_min;
    e.region_max = regions_now->region_max;
  } else {
    growRange(e.regions, e.region_min, e.region_max, added.regions, added.region_min,
              added.region_max);
  }
}

void SqliteMapStore::writeRegionBytes(Connection& c, std::int64_t row, const std::string& octree) {
  if (octree.empty()) return;
  sqlite3_blob* blob = nullptr;
  int rc = sqlite3_blob_open(c.db, "main", "obstacle_region", "octree", row, 1, &blob);
  if (rc == SQLITE_OK)
    rc = sqlite3_blob_write(blob, octree.data(), static_cast<int>(octree.size()), 0);
  const int closed = sqlite3_blob_close(blob);  // a null handle is a no-op
  if (rc == SQLITE_OK) rc = closed;
  if (rc != SQLITE_OK) fail(StoreError::Kind::kWrite, "cannot write an obstacle region", c.db);
}

std::int64_t SqliteMapStore::keyRows(Connection& c, const ChunkKey& key) {
  StatementUse s(c.statements[kKeyRows]);
  sqlite3_bind_int64(*s, 1, key.cx);
  sqlite3_bind_int64(*s, 2, key.cy);
  if (sqlite3_step(*s) != SQLITE_ROW) fail(StoreError::Kind::kWrite, "cannot count rows", c.db);
  return sqlite3_column_int64(*s, 0);
}

namespace {
// A row's blob into `chunk`; false when its size does not fit the layout.
bool decodeRow(sqlite3_stmt* s, int column, int n, TerrainChunk& chunk) {
  return decodeChunkCells(sqlite3_column_blob(s, column),
                          static_cast<std::size_t>(sqlite3_column_bytes(s, column)), n,
                          chunk.cells);
}
std::string textColumn(sqlite3_stmt* s, int column) {
  const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(s, column));
  return p ? std::string(p, static_cast<std::size_t>(sqlite3_column_bytes(s, column)))
           : std::string();
}
}  // namespace

std::vector<WriterChunk> SqliteMapStore::chunkRows(const ChunkKey& key) {
  Lease reader(*this);
  Connection& c = *reader;
  StatementUse s(c.statements[kGetChunk]);
  sqlite3_bind_int64(*s, 1, key.cx);
  sqlite3_bind_int64(*s, 2, key.cy);
  std::vector<WriterChunk> rows;
  for (;;) {
    const int rc = sqlite3_step(*s);
    if (rc == SQLITE_DONE) break;
    if (rc != SQLITE_ROW) fail(StoreError::Kind::kRead, "cannot read a terrain chunk", c.db);
    WriterChunk& row = rows.emplace_back();
    row.writer = textColumn(*s, 0);
    row.chunk.key = key;
    row.chunk.updated_s = sqlite3_column_double(*s, 1);
    if (!decodeRow(*s, 2, chunk_cells_, row.chunk))
      throw StoreError(StoreError::Kind::kCorrupt, "map store " + path_ + ": terrain chunk (" +
                                                       std::to_string(key.cx) + ", " +
                                                       std::to_string(key.cy) + ") has a bad size");
  }
  return rows;
}

std::optional<TerrainChunk> SqliteMapStore::chunk(const ChunkKey& key) {
  std::vector<WriterChunk> rows = chunkRows(key);
  if (rows.empty()) return std::nullopt;
  if (rows.size() == 1) return std::move(rows.front().chunk);  // one vehicle: its row as written
  return fuseWriterChunks(std::move(rows));
}

std::optional<TerrainChunk> SqliteMapStore::ownChunk(const ChunkKey& key,
                                                     const std::string& vehicle) {
  Lease reader(*this);
  Connection& c = *reader;
  StatementUse s(c.statements[kGetOwnChunk]);
  sqlite3_bind_int64(*s, 1, key.cx);
  sqlite3_bind_int64(*s, 2, key.cy);
  sqlite3_bind_text(*s, 3, vehicle.data(), static_cast<int>(vehicle.size()), SQLITE_STATIC);
  const int rc = sqlite3_step(*s);
  if (rc == SQLITE_DONE) return std::nullopt;
  if (rc != SQLITE_ROW) fail(StoreError::Kind::kRead, "cannot read a terrain chunk", c.db);
  TerrainChunk chunk;
  chunk.key = key;
  chunk.vehicle = vehicle;
  chunk.updated_s = sqlite3_column_double(*s, 0);
  if (!decodeRow(*s, 1, chunk_cells_, chunk))
    throw StoreError(StoreError::Kind::kCorrupt, "map store " + path_ + ": terrain chunk (" +
                                                     std::to_string(key.cx) + ", " +
                                                     std::to_string(key.cy) + ") has a bad size");
  return chunk;
}

std::vector<TerrainChunk> SqliteMapStore::chunks(const ChunkKey& min, const ChunkKey& max) {
  Lease reader(*this);
  Connection& c = *reader;
  StatementUse s(c.statements[kGetChunks]);
  sqlite3_bind_int64(*s, 1, min.cx);
  sqlite3_bind_int64(*s, 2, max.cx);
  sqlite3_bind_int64(*s, 3, min.cy);
  sqlite3_bind_int64(*s, 4, max.cy);
  std::vector<TerrainChunk> out;
  std::vector<WriterChunk> rows;  // of one key (the rows come in key order)
  auto flush = [&] {
    if (rows.empty()) return;
    out.push_back(rows.size() == 1 ? std::move(rows.front().chunk)
                                   : fuseWriterChunks(std::move(rows)));
    rows.clear();
  };
  for (;;) {
    const int rc = sqlite3_step(*s);
    if (rc == SQLITE_DONE) break;
    if (rc != SQLITE_ROW) fail(StoreError::Kind::kRead, "cannot read terrain chunks", c.db);
    const ChunkKey key{sqlite3_column_int64(*s, 0), sqlite3_column_int64(*s, 1)};
    if (!rows.empty() && !(rows.front().chunk.key == key)) flush();
    WriterChunk& row = rows.emplace_back();
    row.writer = textColumn(*s, 2);
    row.chunk.key = key;
    row.chunk.updated_s = sqlite3_column_double(*s, 3);
    if (!decodeRow(*s, 4, chunk_cells_, row.chunk))
      throw StoreError(StoreError::Kind::kCorrupt,
                       "map store " + path_ + ": a terrain chunk has a bad size");
  }
  flush();
  return out;
}

namespace {
ObstacleRegion regionFrom(sqlite3_stmt* s, int first, const RegionKey& key) {
  ObstacleRegion r;
  r.key = key;
  r.updated_s = sqlite3_column_double(s, first);
  r.origin = {sqlite3_column_double(s, first + 1), sqlite3_column_double(s, first + 2),
              sqlite3_column_double(s, first + 3)};
  const void* blob = sqlite3_column_blob(s, first + 4);
  r.octree.assign(static_cast<const char*>(blob),
                  static_cast<std::size_t>(sqlite3_column_bytes(s, first + 4)));
  return r;
}
}  // namespace

std::optional<ObstacleRegion> SqliteMapStore::region(const RegionKey& key) {
  Lease reader(*this);
  Connection& c = *reader;
  StatementUse s(c.statements[kGetRegion]);
  sqlite3_bind_int64(*s, 1, key.rx);
  sqlite3_bind_int64(*s, 2, key.ry);
  const int rc = sqlite3_step(*s);
  if (rc == SQLITE_DONE) return std::nullopt;
  if (rc != SQLITE_ROW) fail(StoreError::Kind::kRead, "cannot read an obstacle region", c.db);
  return regionFrom(*s, 0, key);
}

std::vector<ObstacleRegion> SqliteMapStore::regions(const RegionKey& min, const RegionKey& max) {
  Lease reader(*this);
  Connection& c = *reader;
  StatementUse s(c.statements[kGetRegions]);
  sqlite3_bind_int64(*s, 1, min.rx);
  sqlite3_bind_int64(*s, 2, max.rx);
  sqlite3_bind_int64(*s, 3, min.ry);
  sqlite3_bind_int64(*s, 4, max.ry);
  std::vector<ObstacleRegion> out;
  for (;;) {
    const int rc = sqlite3_step(*s);
    if (rc == SQLITE_DONE) break;
    if (rc != SQLITE_ROW) fail(StoreError::Kind::kRead, "cannot read obstacle regions", c.db);
    out.push_back(regionFrom(*s, 2, {sqlite3_column_int64(*s, 0), sqlite3_column_int64(*s, 1)}));
  }
  return out;
}

std::vector<RegionKey> SqliteMapStore::regionKeys() {
  Lease reader(*this);
  Connection& c = *reader;
  StatementUse s(c.statements[kRegionKeys]);
  std::vector<RegionKey> out;
  for (;;) {
    const int rc = sqlite3_step(*s);
    if (rc == SQLITE_DONE) break;
    if (rc != SQLITE_ROW) fail(StoreError::Kind::kRead, "cannot list obstacle regions", c.db);
    out.push_back({sqlite3_column_int64(*s, 0), sqlite3_column_int64(*s, 1)});
  }
  return out;
}

std::vector<ChunkKey> SqliteMapStore::chunkKeys() {
  Lease reader(*this);
  Connection& c = *reader;
  StatementUse s(c.statements[kChunkKeys]);
  std::vector<ChunkKey> out;
  for (;;) {
    const int rc = sqlite3_step(*s);
    if (rc == SQLITE_DONE) break;
    if (rc != SQLITE_ROW) fail(StoreError::Kind::kRead, "cannot list terrain chunks", c.db);
    out.push_back({sqlite3_column_int64(*s, 0), sqlite3_column_int64(*s, 1)});
  }
  return out;
}

StoreExtent SqliteMapStore::extent() {
  StoreExtent e;
  {
    std::lock_guard lock(extent_mutex_);
    e = extent_;
  }
  std::error_code ec;
  for (const char* suffix : {"", "-wal"}) {
    const auto size = std::filesystem::file_size(path_ + suffix, ec);
    if (!ec) e.bytes += size;
  }
  return e;
}

// Counts and key ranges by a scan of the primary-key indexes (no blobs read): at open, and for
// the regions after a write deleted some (the range may shrink).
StoreExtent SqliteMapStore::scanExtent(Connection& c) {
  StoreExtent e;
  auto query = [&](const char* sql, auto&& row) {
    sqlite3_stmt* s = nullptr;
    if (sqlite3_prepare_v2(c.db, sql, -1, &s, nullptr) != SQLITE_OK)
      fail(StoreError::Kind::kRead, "cannot read the extent", c.db);
    const int rc = sqlite3_step(s);
    if (rc == SQLITE_ROW) row(s);
    sqlite3_finalize(s);
    if (rc != SQLITE_ROW && rc != SQLITE_DONE)
      fail(StoreError::Kind::kRead, "cannot read the extent", c.db);
  };
  // The primary-key index answers min/max and count without reading blobs.
  // Keys, not rows: a chunk two vehicles keep is one chunk of the map.
  query(
      "SELECT count(*), min(cx), max(cx), min(cy), max(cy) FROM "
      "(SELECT DISTINCT cx, cy FROM terrain_chunk)",
      [&](sqlite3_stmt* s) {
        e.chunks = static_cast<std::size_t>(sqlite3_column_int64(s, 0));
        e.chunk_min = {sqlite3_column_int64(s, 1), sqlite3_column_int64(s, 3)};
        e.chunk_max = {sqlite3_column_int64(s, 2), sqlite3_column_int64(s, 4)};
      });
  query("SELECT count(*), min(rx), max(rx), min(ry), max(ry) FROM obstacle_region",
        [&](sqlite3_stmt* s) {
          e.regions = static_cast<std::size_t>(sqlite3_column_int64(s, 0));
          e.region_min = {sqlite3_column_int64(s, 1), sqlite3_column_int64(s, 3)};
          e.region_max = {sqlite3_column_int64(s, 2), sqlite3_column_int64(s, 4)};
        });
  return e;
}

void SqliteMapStore::clear() {
  std::lock_guard lock(write_mutex_);
  sqlite3* db = writer_->db;
  if (sqlite3_exec(db,
                   "BEGIN IMMEDIATE; DELETE FROM terrain_chunk; DELETE FROM obstacle_region; "
                   "DELETE FROM meta; COMMIT;",
                   nullptr, nullptr, nullptr) != SQLITE_OK) {
    if (!sqlite3_get_autocommit(db)) sqlite3_exec(db, "ROLLBACK", nullptr, nullptr, nullptr);
    fail(StoreError::Kind::kWrite, "cannot clear", db);
  }
  chunk_cells_ = 0;
  std::lock_guard extent(extent_mutex_);
  extent_ = StoreExtent{};
}

}  // namespace terragrid::store
