#include "terragrid/store/postgres_map_store.hpp"

#include <endian.h>
#include <libpq-fe.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cstring>
#include <map>
#include <set>
#include <type_traits>

#include "terragrid/store/writer_fusion.hpp"

namespace terragrid::store {
namespace {

using Clock = std::chrono::steady_clock;

// Type OIDs of the binary parameters (pg_type.h).
constexpr Oid kInt8 = 20, kFloat8 = 701, kText = 25, kBytea = 17;
// Any constant both servers agree on: the lock serializes the schema creation.
constexpr long long kSchemaLockKey = 0x74657272616772LL;  // "terragr"

const char* const kCreateSchema =
    "CREATE TABLE terragrid_schema(version integer NOT NULL);"
    "CREATE TABLE terragrid_meta(key text PRIMARY KEY, value text NOT NULL);"
    "CREATE TABLE terrain_chunk(cx bigint NOT NULL, cy bigint NOT NULL, writer text NOT NULL,"
    " updated double precision NOT NULL, writes bigint NOT NULL DEFAULT 1, cells bytea NOT NULL,"
    " PRIMARY KEY(cx, cy, writer));"
    "CREATE TABLE obstacle_region(rx bigint NOT NULL, ry bigint NOT NULL, writer text NOT NULL,"
    " updated double precision NOT NULL, writes bigint NOT NULL DEFAULT 1,"
    " ox double precision NOT NULL, oy double precision NOT NULL, oz double precision NOT NULL,"
    " octree bytea NOT NULL, PRIMARY KEY(rx, ry, writer));";
// The blobs compressed with LZ4 instead of the default pglz: a checkpoint's upserts spend most of
// the database's time compressing 16 KiB chunks, and LZ4 doubles the chunk writes per second
// (docs/benchmarks.md). Only when the server has LZ4 (Debian's has); else pglz stays.
const char* const kLz4Blobs =
    "ALTER TABLE terrain_chunk ALTER COLUMN cells SET COMPRESSION lz4;"
    "ALTER TABLE obstacle_region ALTER COLUMN octree SET COMPRESSION lz4";

using Result = std::unique_ptr<PGresult, decltype(&PQclear)>;

// Binary parameters of one statement.
class Params {
 public:
  Params& int8(std::int64_t v) {
    const std::uint64_t be = htobe64(static_cast<std::uint64_t>(v));
    return add(std::string(reinterpret_cast<const char*>(&be), 8), kInt8);
  }
  Params& float8(double v) { return int8(std::bit_cast<std::int64_t>(v)).retype(kFloat8); }
  Params& text(const std::string& v) { return add(v, kText); }
  Params& bytea(const std::string& v) { return add(v, kBytea); }
  int count() const { return static_cast<int>(values_.size()); }
  const Oid* types() const { return types_.data(); }
  const char* const* values() {
    pointers_.clear();
    for (const std::string& v : values_) pointers_.push_back(v.data());
    return pointers_.data();
  }
  const int* lengths() {
    lengths_.clear();
    for (const std::string& v : values_) lengths_.push_back(static_cast<int>(v.size()));
    return lengths_.data();
  }
  const int* formats() {
    formats_.assign(values_.size(), 1);
    return formats_.data();
  }

 private:
  Params& add(std::string v, Oid type) {
    values_.push_back(std::move(v));
    types_.push_back(type);
    return *this;
  }
  Params& retype(Oid type) {
    types_.back() = type;
    return *this;
  }
  std::vector<std::string> values_;
  std::vector<Oid> types_;
  std::vector<const char*> pointers_;
  std::vector<int> lengths_, formats_;
};

std::int64_t getInt8(const PGresult* r, int row, int col) {
  std::uint64_t be = 0;
  std::memcpy(&be, PQgetvalue(r, row, col), 8);
  return static_cast<std::int64_t>(be64toh(be));
}
double getFloat8(const PGresult* r, int row, int col) {
  return std::bit_cast<double>(getInt8(r, row, col));
}
std::string getBytes(const PGresult* r, int row, int col) {
  return std::string(PQgetvalue(r, row, col), static_cast<std::size_t>(PQgetlength(r, row, col)));
}

std::string text(double v) {
  char buf[40];
  std::snprintf(buf, sizeof(buf), "%.17g", v);
  return buf;
}

// What messages and /status call the database: the URL's parts, never its password.
std::string locationOf(const std::string& url) {
  char* error = nullptr;
  PQconninfoOption* options = PQconninfoParse(url.c_str(), &error);
  if (options == nullptr) {
    std::string why = error ? error : "not a connection string";
    PQfreemem(error);
    while (!why.empty() && (why.back() == '\n' || why.back() == ' ')) why.pop_back();
    throw StoreError(StoreError::Kind::kOpen,
                     "map store: store.url is not a valid PostgreSQL "
                     "connection URL (" +
                         why + ")");
  }
  std::map<std::string, std::string> v;
  for (PQconninfoOption* o = options; o->keyword != nullptr; ++o)
    if (o->val != nullptr) v[o->keyword] = o->val;
  PQconninfoFree(options);
  std::string out = "postgresql://";
  if (v.count("user")) out += v["user"] + "@";
  out += v.count("host") ? v["host"] : "localhost";
  if (v.count("port")) out += ":" + v["port"];
  out += "/" + (v.count("dbname") ? v["dbname"] : std::string("(default database)"));
  return out;
}

StoreError::Kind kindOf(const PGresult* r, StoreError::Kind otherwise) {
  const char* state = r ? PQresultErrorField(r, PG_DIAG_SQLSTATE) : nullptr;
  if (state == nullptr) return otherwise;
  if (std::strcmp(state, "53100") == 0) return StoreError::Kind::kFull;  // disk_full
  if (std::strncmp(state, "XX", 2) == 0) return StoreError::Kind::kCorrupt;
  return otherwise;
}

std::string trimmed(const char* message) {
  std::string m = message ? message : "";
  while (!m.empty() && (m.back() == '\n' || m.back() == ' ')) m.pop_back();
  return m;
}

}  // namespace

struct PostgresMapStore::Connection {
  PGconn* conn = nullptr;
  Clock::time_point last_attempt{};
  std::string last_failure;
  ~Connection() {
    if (conn) PQfinish(conn);
  }
};

namespace {

// Runs one statement; throws StoreError naming the database and `what` unless it gives
// `expected`. Results come in binary.
Result run(PGconn* conn, const std::string& location, const char* sql, Params* params,
           ExecStatusType expected, StoreError::Kind kind, const std::string& what) {
  PGresult* raw = params ? PQexecParams(conn, sql, params->count(), params->types(),
                                        params->values(), params->lengths(), params->formats(), 1)
                         : PQexecParams(conn, sql, 0, nullptr, nullptr, nullptr, nullptr, 1);
  Result r(raw, &PQclear);
  if (r && PQresultStatus(r.get()) == expected) return r;
  const std::string detail = trimmed(r ? PQresultErrorMessage(r.get()) : PQerrorMessage(conn));
  throw StoreError(kindOf(r.get(), kind),
                   "map store " + location + ": " + what + ": " +
                       (detail.empty() ? trimmed(PQerrorMessage(conn)) : detail));
}

void exec(PGconn* conn, const std::string& location, const char* sql, StoreError::Kind kind,
          const std::string& what) {
  Result r(PQexec(conn, sql), &PQclear);
  if (r && PQresultStatus(r.get()) == PGRES_COMMAND_OK) return;
  throw StoreError(kindOf(r.get(), kind),
                   "map store " + location + ": " + what + ": " +
                       trimmed(r ? PQresultErrorMessage(r.get()) : PQerrorMessage(conn)));
}

// Rolls back an open transaction when a write throws (a broken connection has none left).
class Transaction {
 public:
  Transaction(PGconn* conn, const std::string& location) : conn_(conn) {
    exec(conn, location, "BEGIN", StoreError::Kind::kWrite, "cannot begin a transaction");
  }
  void commit(const std::string& location) {
    exec(conn_, location, "COMMIT", StoreError::Kind::kWrite, "cannot commit");
    done_ = true;
  }
  ~Transaction() {
    if (!done_ && PQstatus(conn_) == CONNECTION_OK) PQclear(PQexec(conn_, "ROLLBACK"));
  }
  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;

 private:
  PGconn* conn_;
  bool done_ = false;
};

// The keys of a table's rows (chunks or regions: columns x, y), each once however many writers
// keep it.
template <class Key>
std::vector<Key> distinctKeys(PGconn* conn, const std::string& location, const std::string& table,
                              const std::string& x, const std::string& y) {
  Result r = run(conn, location, ("SELECT DISTINCT " + x + ", " + y + " FROM " + table).c_str(),
                 nullptr, PGRES_TUPLES_OK, StoreError::Kind::kRead, "cannot list " + table);
  std::vector<Key> out;
  for (int i = 0; i < PQntuples(r.get()); ++i)
    out.push_back({getInt8(r.get(), i, 0), getInt8(r.get(), i, 1)});
  return out;
}

// How many keys a table holds and their range: {count, min x, max x, min y, max y}.
std::array<std::int64_t, 5> keyRange(PGconn* conn, const std::string& location,
                                     const std::string& table, const std::string& x,
                                     const std::string& y) {
  // Keys, not rows: a chunk two writers keep is one chunk of the map.
  const std::string sql = "SELECT count(*)::bigint, coalesce(min(" + x + "), 0), coalesce(max(" +
                          x + "), 0), coalesce(min(" + y + "), 0), coalesce(max(" + y +
                          "), 0) FROM (SELECT DISTINCT " + x + ", " + y + " FROM " + table + ") k";
  Result r = run(conn, location, sql.c_str(), nullptr, PGRES_TUPLES_OK, StoreError::Kind::kRead,
                 "cannot read the extent");
  std::array<std::int64_t, 5> out{};
  for (int i = 0; i < 5; ++i) out[static_cast<std::size_t>(i)] = getInt8(r.get(), 0, i);
  return out;
}

// Grows a kept key range [lo, hi] (holding `n` keys) by `add_n` keys in [add_lo, add_hi].
template <class Key>
void growRange(std::size_t& n, Key& lo, Key& hi, std::size_t add_n, const Key& add_lo,
               const Key& add_hi) {
  if (add_n == 0) return;
  const bool first = n == 0;
  auto lower = [](auto a, auto b) { return a < b ? a : b; };
  auto upper = [](auto a, auto b) { return a < b ? b : a; };
  if constexpr (std::is_same_v<Key, ChunkKey>) {
    lo = first ? add_lo : ChunkKey{lower(lo.cx, add_lo.cx), lower(lo.cy, add_lo.cy)};
    hi = first ? add_hi : ChunkKey{upper(hi.cx, add_hi.cx), upper(hi.cy, add_hi.cy)};
  } else {
    lo = first ? add_lo : RegionKey{lower(lo.rx, add_lo.rx), lower(lo.ry, add_lo.ry)};
    hi = first ? add_hi : RegionKey{upper(hi.rx, add_hi.rx), upper(hi.ry, add_hi.ry)};
  }
  n += add_n;
}

// The key range kept in an extent: {count, min x, max x, min y, max y}.
template <class Key>
void setRange(std::size_t& n, Key& lo, Key& hi, const std::array<std::int64_t, 5>& r) {
  n = static_cast<std::size_t>(r[0]);
  lo = {r[1], r[3]};
  hi = {r[2], r[4]};
}
// Grows a kept range [lo, hi] (holding `n` keys) by one new key (SqliteMapStore's rule).
template <class Key>
void growRange(std::size_t& n, Key& lo, Key& hi, const Key& k) {
  growRange(n, lo, hi, 1, k, k);
}

// The rows one checkpoint writes into one table (terrain_chunk or obstacle_region): one upsert
// per row (INSERT … ON CONFLICT (key, writer) DO UPDATE), sent in libpq's pipeline mode, so a
// checkpoint of a window's ~150 chunks waits for the database once per kRowsPerSync rows instead
// of once per row. (One statement upserting every row from arrays, unnest($1, …), measured
// slower on the server: docs/benchmarks.md.) The first two columns are the key.
class Upsert {
 public:
  struct Column {
    const char* name;
    Oid type;  // kInt8, kFloat8 or kBytea
  };
  explicit Upsert(const std::string& table, const std::vector<Column>& columns)
      : sql_(statement(table, columns)) {}

  // A row: its key and writer, then its other columns in order with value().
  Upsert& row(std::int64_t a, std::int64_t b, const std::string& writer) {
    rows_.emplace_back();
    rows_.back().int8(a).int8(b).text(writer);
    return *this;
  }
  Upsert& value(double v) {
    rows_.back().float8(v);
    return *this;
  }
  Upsert& value(const std::string& bytes) {
    rows_.back().bytea(bytes);
    return *this;
  }

  // Runs the rows inside the caller's transaction; throws StoreError (`what`) at the first
  // failing row (the caller's transaction then rolls every row back). `fresh` (one per row): the
  // row made a key that no writer had before (inserted, no other writer's row at its key).
  void run(PGconn* conn, const std::string& location, const std::string& what,
           std::vector<std::uint8_t>& fresh) {
    fresh.clear();
    if (rows_.empty()) return;
    if (PQenterPipelineMode(conn) != 1) fail(conn, location, what, nullptr);
    std::string error;
    StoreError::Kind kind = StoreError::Kind::kWrite;
    for (std::size_t first = 0; first < rows_.size() && error.empty(); first += kRowsPerSync) {
      const std::size_t end = std::min(rows_.size(), first + kRowsPerSync);
      bool sent = true;
      for (std::size_t i = first; i < end && sent; ++i) {
        Params& p = rows_[i];
        sent = PQsendQueryParams(conn, sql_.c_str(), p.count(), p.types(), p.values(), p.lengths(),
                                 p.formats(), 1) == 1;
      }
      if (!sent || PQpipelineSync(conn) != 1) {
        error = trimmed(PQerrorMessage(conn));
        break;
      }
      drain(conn, error, kind, fresh);
    }
    // Pipeline mode ends only with every result read; a broken connection has none left.
    if (PQpipelineStatus(conn) != PQ_PIPELINE_OFF && PQexitPipelineMode(conn) != 1 && error.empty())
      error = trimmed(PQerrorMessage(conn));
    if (!error.empty())
      throw StoreError(kind, "map store " + location + ": " + what + ": " + error);
  }

 private:
  static constexpr std::size_t kRowsPerSync = 64;

  // Reads the results up to the sync, keeping the first error (later rows come back aborted).
  static void drain(PGconn* conn, std::string& error, StoreError::Kind& kind,
                    std::vector<std::uint8_t>& fresh) {
    for (int empty = 0; empty < 2;) {
      Result r(PQgetResult(conn), &PQclear);
      if (!r) {
        // NULL ends each statement's results; twice in a row, or a dead connection: no sync.
        if (PQstatus(conn) != CONNECTION_OK) break;
        ++empty;
        continue;
      }
      empty = 0;
      const ExecStatusType status = PQresultStatus(r.get());
      if (status == PGRES_PIPELINE_SYNC) return;
      if (status == PGRES_TUPLES_OK) {
        fresh.push_back(PQntuples(r.get()) == 1 && PQgetvalue(r.get(), 0, 0)[0] != 0);
        continue;
      }
      if (status != PGRES_PIPELINE_ABORTED && error.empty()) {
        error = trimmed(PQresultErrorMessage(r.get()));
        kind = kindOf(r.get(), StoreError::Kind::kWrite);
      }
    }
    if (error.empty()) error = "no answer to the pipeline: " + trimmed(PQerrorMessage(conn));
  }
  [[noreturn]] static void fail(PGconn* conn, const std::string& location, const std::string& what,
                                const PGresult* r) {
    throw StoreError(kindOf(r, StoreError::Kind::kWrite),
                     "map store " + location + ": " + what + ": " + trimmed(PQerrorMessage(conn)));
  }
  // INSERT INTO t(k1, k2, writer, v…) VALUES ($1, …) ON CONFLICT (k1, k2, writer) DO UPDATE
  // SET v = excluded.v, …, writes = t.writes + 1 RETURNING <a new key>: inserted (xmax = 0), and
  // no other writer's row at the key (the statement's snapshot, which holds this transaction's
  // earlier rows: a second vehicle's row of a key new in this batch is not a new key again).
  static std::string statement(const std::string& table, const std::vector<Column>& columns) {
    std::string names = std::string(columns[0].name) + ", " + columns[1].name + ", writer";
    std::string values = "$1, $2, $3", updates;
    for (std::size_t c = 2; c < columns.size(); ++c) {
      names += std::string(", ") + columns[c].name;
      values += ", $" + std::to_string(c + 2);
      updates += std::string(columns[c].name) + " = excluded." + columns[c].name + ", ";
    }
    return "INSERT INTO " + table + "(" + names + ") VALUES (" + values + ") ON CONFLICT (" +
           columns[0].name + ", " + columns[1].name + ", writer) DO UPDATE SET " + updates +
           "writes = " + table + ".writes + 1 RETURNING (" + table + ".xmax = 0 AND NOT EXISTS " +
           "(SELECT 1 FROM " + table + " o WHERE o." + columns[0].name + " = $1 AND o." +
           columns[1].name + " = $2 AND o.writer <> $3))";
  }

  std::string sql_;
  std::vector<Params> rows_;
};

}  // namespace

PostgresMapStore::PostgresMapStore(const std::string& url, const std::string& writer)
    : url_(url), writer_(writer), location_(url.empty() ? std::string() : locationOf(url)) {
  if (url_.empty())
    throw StoreError(StoreError::Kind::kOpen,
                     "map store: store.backend = \"postgresql\" needs store.url "
                     "(postgresql://[user@]host[:port]/database)");
  if (writer_.empty() || writer_.size() > 200)
    throw StoreError(StoreError::Kind::kOpen, "map store " + location_ +
                                                  ": the writer name must have 1 to 200 "
                                                  "characters (store.writer)");
  writer_conn_ = std::make_unique<Connection>();
  reader_conn_ = std::make_unique<Connection>();
  Connection& w = ready(*writer_conn_, StoreError::Kind::kOpen);
  checkSchema(w);
  if (auto l = readLayout(w)) chunk_cells_ = l->chunk_cells;
  // Once; write() and the key listings keep it from here on.
  setRange(extent_.chunks, extent_.chunk_min, extent_.chunk_max,
           keyRange(w.conn, location_, "terrain_chunk", "cx", "cy"));
  setRange(extent_.regions, extent_.region_min, extent_.region_max,
           keyRange(w.conn, location_, "obstacle_region", "rx", "ry"));
}

PostgresMapStore::~PostgresMapStore() = default;

PostgresMapStore::Connection& PostgresMapStore::ready(Connection& c, StoreError::Kind kind) {
  if (c.conn != nullptr && PQstatus(c.conn) == CONNECTION_OK) return c;
  // A database that went away: one attempt per second, the calls in between fail at once (the
  // keeper keeps its backlog, readers answer 503) instead of each waiting for a connect.
  const auto now = Clock::now();
  if (c.last_attempt != Clock::time_point{} && now - c.last_attempt < std::chrono::seconds(1))
    throw StoreError(kind, "map store " + location_ + ": the database is unreachable (" +
                               c.last_failure + "); retrying");
  c.last_attempt = now;
  if (c.conn != nullptr) {
    PQfinish(c.conn);
    c.conn = nullptr;
  }
  // Defaults first: what the URL says overrides them.
  const char* keywords[] = {
      "connect_timeout",  "application_name", "keepalives_idle", "keepalives_interval",
      "keepalives_count", "tcp_user_timeout", "dbname",          nullptr};
  const char* values[] = {"5", "terragrid", "10", "5", "3", "15000", url_.c_str(), nullptr};
  c.conn = PQconnectdbParams(keywords, values, 1);
  if (c.conn == nullptr || PQstatus(c.conn) != CONNECTION_OK) {
    c.last_failure = trimmed(c.conn ? PQerrorMessage(c.conn) : "out of memory");
    if (c.conn) PQfinish(c.conn);
    c.conn = nullptr;
    throw StoreError(kind, "map store " + location_ + ": cannot connect: " + c.last_failure);
  }
  c.last_failure.clear();
  // Readers see committed rows only (PostgreSQL never shows another transaction's uncommitted
  // rows); a statement that hangs (a locked table, a dead network) fails after 30 s.
  exec(c.conn, location_, "SET statement_timeout = 30000; SET client_min_messages = warning", kind,
       "cannot configure the session");
  return c;
}

void PostgresMapStore::checkSchema(Connection& c) {
  PGconn* conn = c.conn;
  Transaction tx(conn, location_);
  run(conn, location_,
      ("SELECT pg_advisory_xact_lock(" + std::to_string(kSchemaLockKey) + ")").c_str(), nullptr,
      PGRES_TUPLES_OK, StoreError::Kind::kOpen, "cannot lock the schema");
  auto exists = [&](const char* table) {
    Params p;
    p.text(table);
    Result r = run(conn, location_, "SELECT to_regclass($1) IS NOT NULL", &p, PGRES_TUPLES_OK,
                   StoreError::Kind::kOpen, "cannot read the schema");
    return PQgetvalue(r.get(), 0, 0)[0] != 0;
  };
  if (!exists("terragrid_schema")) {
    if (exists("terrain_chunk") || exists("obstacle_region"))
      throw StoreError(StoreError::Kind::kSchema,
                       "map store " + location_ +
                           ": not a terragrid map store (tables terrain_chunk/obstacle_region "
                           "without terragrid_schema); it was left untouched");
    exec(conn, location_, kCreateSchema, StoreError::Kind::kOpen, "cannot create the schema");
    exec(conn, location_, "SAVEPOINT lz4", StoreError::Kind::kOpen, "cannot create the schema");
    Result lz4(PQexec(conn, kLz4Blobs), &PQclear);
    exec(conn, location_,
         PQresultStatus(lz4.get()) == PGRES_COMMAND_OK ? "RELEASE SAVEPOINT lz4"
                                                       : "ROLLBACK TO SAVEPOINT lz4",
         StoreError::Kind::kOpen, "cannot create the schema");
    exec(conn, location_,
         ("INSERT INTO terragrid_schema(version) VALUES (" + std::to_string(kSchemaVersion) + ")")
             .c_str(),
         StoreError::Kind::kOpen, "cannot create the schema");
  } else {
    Result r =
        run(conn, location_, "SELECT coalesce(max(version), -1)::bigint FROM terragrid_schema",
            nullptr, PGRES_TUPLES_OK, StoreError::Kind::kSchema, "cannot read the schema");
    const std::int64_t version = getInt8(r.get(), 0, 0);
    if (version != kSchemaVersion)
      throw StoreError(StoreError::Kind::kSchema,
                       "map store " + location_ + ": schema version " + std::to_string(version) +
                           (version < kSchemaVersion ? " is older than" : " is newer than") +
                           " this server's version " + std::to_string(kSchemaVersion) +
                           (version < kSchemaVersion ? " (written by an older terragrid)"
                                                     : " (written by a newer terragrid)") +
                           "; it was left untouched: use a matching terragrid or another database");
    for (const char* table : {"terragrid_meta", "terrain_chunk", "obstacle_region"})
      if (!exists(table))
        throw StoreError(StoreError::Kind::kSchema,
                         "map store " + location_ + ": table " + table + " of schema version " +
                             std::to_string(kSchemaVersion) + " is missing; it was left untouched");
  }
  tx.commit(location_);
}

std::optional<MapLayout> PostgresMapStore::readLayout(Connection& c) {
  Result r = run(c.conn, location_, "SELECT key, value FROM terragrid_meta", nullptr,
                 PGRES_TUPLES_OK, StoreError::Kind::kRead, "cannot read the layout");
  std::map<std::string, std::string> meta;
  for (int i = 0; i < PQntuples(r.get()); ++i)
    meta[getBytes(r.get(), i, 0)] = getBytes(r.get(), i, 1);
  if (!meta.count("chunk_cells")) return std::nullopt;
  MapLayout l;
  try {
    l.chunk_cells = std::stoi(meta.at("chunk_cells"));
    l.lattice.corner.x() = std::stod(meta.at("lattice_corner_x"));
    l.lattice.corner.y() = std::stod(meta.at("lattice_corner_y"));
    l.lattice.resolution = std::stod(meta.at("resolution_m"));
    l.region_size_m = std::stod(meta.at("region_size_m"));
    l.octree_resolution_m = std::stod(meta.at("octree_resolution_m"));
  } catch (const std::exception&) {
    throw StoreError(StoreError::Kind::kCorrupt,
                     "map store " + location_ +
                         ": the layout in table terragrid_meta is incomplete or not numbers");
  }
  if (l.chunk_cells <= 0 || !(l.lattice.resolution > 0.0))
    throw StoreError(StoreError::Kind::kCorrupt,
                     "map store " + location_ + ": invalid layout in terragrid_meta");
  return l;
}

int PostgresMapStore::chunkCells(Connection& c) {
  // Another server may have written the layout since this one opened the store.
  if (chunk_cells_ == 0)
    if (auto l = readLayout(c)) chunk_cells_ = l->chunk_cells;
  return chunk_cells_;
}

std::optional<MapLayout> PostgresMapStore::layout() {
  std::lock_guard lock(read_mutex_);
  auto l = readLayout(ready(*reader_conn_, StoreError::Kind::kRead));
  chunk_cells_ = l ? l->chunk_cells : 0;
  return l;
}

void PostgresMapStore::write(const StoreBatch& batch) {
  if (batch.empty()) return;
  std::lock_guard lock(write_mutex_);
  Connection& c = ready(*writer_conn_, StoreError::Kind::kWrite);
  PGconn* conn = c.conn;
  const auto kWrite = StoreError::Kind::kWrite;
  Transaction tx(conn, location_);
  int n = 0;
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
    // The first server's layout stays: a second one's differing layout fails its write.
    for (const auto& [key, value] : rows) {
      Params p;
      p.text(key).text(value);
      run(conn, location_,
          "INSERT INTO terragrid_meta(key, value) VALUES ($1, $2) ON CONFLICT (key) DO NOTHING", &p,
          PGRES_COMMAND_OK, kWrite, "cannot write the layout");
    }
    const auto stored = readLayout(c);
    if (!stored || !(*stored == l))
      throw StoreError(
          StoreError::Kind::kSchema,
          "map store " + location_ +
              ": another server wrote a different layout first (lattice corner " +
              (stored ? text(stored->lattice.corner.x()) + ", " + text(stored->lattice.corner.y())
                      : std::string("?")) +
              " vs this server's " + text(l.lattice.corner.x()) + ", " +
              text(l.lattice.corner.y()) +
              "); restart this server so that it adopts the stored layout");
    n = l.chunk_cells;
  } else if (!batch.chunks.empty() || !batch.chunk_sources.empty()) {
    const auto stored = readLayout(c);
    n = stored ? stored->chunk_cells : 0;
  }
  Upsert chunks("terrain_chunk",
                {{"cx", kInt8}, {"cy", kInt8}, {"updated", kFloat8}, {"cells", kBytea}});
  const std::size_t chunk_bytes = n > 0 ? static_cast<std::size_t>(n) * n * 4 * sizeof(float) : 0;
  std::vector<ChunkKey> chunk_keys;
  auto putChunk = [&](const ChunkKey& key, double updated_s, const std::string& blob,
                      const std::string& vehicle) {
    if (n <= 0 || blob.size() != chunk_bytes)
      throw StoreError(kWrite, "map store " + location_ + ": a chunk of " +
                                   std::to_string(blob.size() / (4 * sizeof(float))) +
                                   " cells does not fit the layout (write the layout first)");
    chunks.row(key.cx, key.cy, rowName(vehicle)).value(updated_s).value(blob);
    chunk_keys.push_back(key);
  };
  // One multi-row upsert (one round trip): the sources' blobs are copied into it one at a time.
  std::string blob;
  batch.eachChunkBlob(blob, putChunk);
  std::vector<std::uint8_t> fresh;
  StoreExtent added;
  chunks.run(conn, location_, "cannot write terrain chunks", fresh);
  for (std::size_t i = 0; i < fresh.size() && i < chunk_keys.size(); ++i)
    if (fresh[i]) growRange(added.chunks, added.chunk_min, added.chunk_max, chunk_keys[i]);
  Upsert regions("obstacle_region", {{"rx", kInt8},
                                     {"ry", kInt8},
                                     {"updated", kFloat8},
                                     {"ox", kFloat8},
                                     {"oy", kFloat8},
                                     {"oz", kFloat8},
                                     {"octree", kBytea}});
  std::vector<RegionKey> region_keys;
  auto putRegion = [&](const RegionKey& key, double updated_s, const Eigen::Vector3d& origin,
                       const std::string& octree) {
    regions.row(key.rx, key.ry, writer_)
        .value(updated_s)
        .value(origin.x())
        .value(origin.y())
        .value(origin.z())
        .value(octree);
    region_keys.push_back(key);
  };
  for (const ObstacleRegion& region : batch.regions)
    putRegion(region.key, region.updated_s, region.origin, region.octree);
  // One multi-row upsert: the sources' bytes are copied into it one at a time.
  std::string buffer;
  for (const RegionSource& source : batch.region_sources) {
    buffer.clear();
    const std::string& octree = source.bytes(buffer);
    if (!octree.empty()) putRegion(source.key, source.updated_s, source.origin, octree);
  }
  regions.run(conn, location_, "cannot write obstacle regions", fresh);
  for (std::size_t i = 0; i < fresh.size() && i < region_keys.size(); ++i)
    if (fresh[i]) growRange(added.regions, added.region_min, added.region_max, region_keys[i]);
  // A region cleared on one server is cleared for the fleet: every writer's row goes.
  for (const RegionKey& k : batch.deleted_regions) {
    Params p;
    p.int8(k.rx).int8(k.ry);
    run(conn, location_, "DELETE FROM obstacle_region WHERE rx = $1 AND ry = $2", &p,
        PGRES_COMMAND_OK, kWrite, "cannot delete an obstacle region");
  }
  tx.commit(location_);
  if (n > 0) chunk_cells_ = n;
  // Committed: the kept extent grows by the new keys; a deletion may shrink the regions' range
  // (those keys are listed again). Other servers' new keys arrive with the next listing.
  std::optional<std::array<std::int64_t, 5>> regions_now;
  if (!batch.deleted_regions.empty()) {
    try {
      regions_now = keyRange(conn, location_, "obstacle_region", "rx", "ry");
    } catch (const StoreError&) {
    }
  }
  std::lock_guard extent(extent_mutex_);
  StoreExtent& e = extent_;
  growRange(e.chunks, e.chunk_min, e.chunk_max, added.chunks, added.chunk_min, added.chunk_max);
  if (regions_now) {
    setRange(e.regions, e.region_min, e.region_max, *regions_now);
  } else {
    growRange(e.regions, e.region_min, e.region_max, added.regions, added.region_min,
              added.region_max);
  }
}

namespace {

// Rows (cx, cy, writer, updated, cells) as they are.
std::vector<WriterChunk> chunkRowsOf(const PGresult* r, int n, const std::string& location) {
  std::vector<WriterChunk> rows;
  for (int i = 0; i < PQntuples(r); ++i) {
    WriterChunk w;
    w.chunk.key = {getInt8(r, i, 0), getInt8(r, i, 1)};
    w.writer = getBytes(r, i, 2);
    w.chunk.updated_s = getFloat8(r, i, 3);
    if (!decodeChunkCells(PQgetvalue(r, i, 4), static_cast<std::size_t>(PQgetlength(r, i, 4)), n,
                          w.chunk.cells))
      throw StoreError(StoreError::Kind::kCorrupt,
                       "map store " + location + ": terrain chunk (" +
                           std::to_string(w.chunk.key.cx) + ", " + std::to_string(w.chunk.key.cy) +
                           ") of writer " + w.writer + " has a bad size");
    rows.push_back(std::move(w));
  }
  return rows;
}

// Rows (cx, cy, writer, updated, cells) → fused chunks, in key order.
std::vector<TerrainChunk> fusedChunks(const PGresult* r, int n, const std::string& location) {
  std::map<ChunkKey, std::vector<WriterChunk>> rows;
  for (WriterChunk& w : chunkRowsOf(r, n, location)) rows[w.chunk.key].push_back(std::move(w));
  std::vector<TerrainChunk> out;
  out.reserve(rows.size());
  for (auto& [key, writers] : rows) out.push_back(fuseWriterChunks(std::move(writers)));
  return out;
}

std::vector<ObstacleRegion> mergedRegions(const PGresult* r) {
  std::map<RegionKey, std::vector<WriterRegion>> rows;
  for (int i = 0; i < PQntuples(r); ++i) {
    WriterRegion w;
    w.region.key = {getInt8(r, i, 0), getInt8(r, i, 1)};
    w.writer = getBytes(r, i, 2);
    w.region.updated_s = getFloat8(r, i, 3);
    w.region.origin = {getFloat8(r, i, 4), getFloat8(r, i, 5), getFloat8(r, i, 6)};
    w.region.octree = getBytes(r, i, 7);
    rows[w.region.key].push_back(std::move(w));
  }
  std::vector<ObstacleRegion> out;
  out.reserve(rows.size());
  for (auto& [key, writers] : rows) out.push_back(mergeWriterRegions(std::move(writers)));
  return out;
}

}  // namespace

std::optional<TerrainChunk> PostgresMapStore::chunk(const ChunkKey& key) {
  std::vector<WriterChunk> rows = chunkRows(key);
  if (rows.empty()) return std::nullopt;
  return fuseWriterChunks(std::move(rows));
}

std::string PostgresMapStore::rowName(const std::string& vehicle) const {
  // '/' is no character of a vehicle ID (server/vehicle_query.cpp): the names cannot collide.
  return vehicle.empty() ? writer_ : writer_ + "/" + vehicle;
}

std::optional<TerrainChunk> PostgresMapStore::ownChunk(const ChunkKey& key,
                                                       const std::string& vehicle) {
  std::lock_guard lock(read_mutex_);
  Connection& c = ready(*reader_conn_, StoreError::Kind::kRead);
  Params p;
  p.int8(key.cx).int8(key.cy).text(rowName(vehicle));
  Result r = run(c.conn, location_,
                 "SELECT cx, cy, writer, updated, cells FROM terrain_chunk "
                 "WHERE cx = $1 AND cy = $2 AND writer = $3",
                 &p, PGRES_TUPLES_OK, StoreError::Kind::kRead, "cannot read a terrain chunk");
  if (PQntuples(r.get()) == 0) return std::nullopt;
  auto rows = chunkRowsOf(r.get(), chunkCells(c), location_);
  TerrainChunk out = std::move(rows.front().chunk);
  out.vehicle = vehicle;
  return out;
}

std::vector<WriterChunk> PostgresMapStore::chunkRows(const ChunkKey& key) {
  std::lock_guard lock(read_mutex_);
  Connection& c = ready(*reader_conn_, StoreError::Kind::kRead);
  Params p;
  p.int8(key.cx).int8(key.cy);
  Result r = run(c.conn, location_,
                 "SELECT cx, cy, writer, updated, cells FROM terrain_chunk "
                 "WHERE cx = $1 AND cy = $2",
                 &p, PGRES_TUPLES_OK, StoreError::Kind::kRead, "cannot read a terrain chunk");
  return chunkRowsOf(r.get(), chunkCells(c), location_);
}

std::vector<TerrainChunk> PostgresMapStore::chunks(const ChunkKey& min, const ChunkKey& max) {
  std::lock_guard lock(read_mutex_);
  Connection& c = ready(*reader_conn_, StoreError::Kind::kRead);
  Params p;
  p.int8(min.cx).int8(max.cx).int8(min.cy).int8(max.cy);
  Result r = run(c.conn, location_,
                 "SELECT cx, cy, writer, updated, cells FROM terrain_chunk "
                 "WHERE cx BETWEEN $1 AND $2 AND cy BETWEEN $3 AND $4",
                 &p, PGRES_TUPLES_OK, StoreError::Kind::kRead, "cannot read terrain chunks");
  if (PQntuples(r.get()) == 0) return {};
  return fusedChunks(r.get(), chunkCells(c), location_);
}

std::optional<ObstacleRegion> PostgresMapStore::region(const RegionKey& key) {
  std::lock_guard lock(read_mutex_);
  Connection& c = ready(*reader_conn_, StoreError::Kind::kRead);
  Params p;
  p.int8(key.rx).int8(key.ry);
  Result r = run(c.conn, location_,
                 "SELECT rx, ry, writer, updated, ox, oy, oz, octree FROM obstacle_region "
                 "WHERE rx = $1 AND ry = $2",
                 &p, PGRES_TUPLES_OK, StoreError::Kind::kRead, "cannot read an obstacle region");
  if (PQntuples(r.get()) == 0) return std::nullopt;
  auto merged = mergedRegions(r.get());
  return std::move(merged.front());
}

std::vector<ObstacleRegion> PostgresMapStore::regions(const RegionKey& min, const RegionKey& max) {
  std::lock_guard lock(read_mutex_);
  Connection& c = ready(*reader_conn_, StoreError::Kind::kRead);
  Params p;
  p.int8(min.rx).int8(max.rx).int8(min.ry).int8(max.ry);
  Result r = run(c.conn, location_,
                 "SELECT rx, ry, writer, updated, ox, oy, oz, octree FROM obstacle_region "
                 "WHERE rx BETWEEN $1 AND $2 AND ry BETWEEN $3 AND $4",
                 &p, PGRES_TUPLES_OK, StoreError::Kind::kRead, "cannot read obstacle regions");
  return mergedRegions(r.get());
}

// A listing sees every server's keys: the kept extent is set from it (between listings it grows
// by this server's own new keys).
std::vector<ChunkKey> PostgresMapStore::chunkKeys() {
  std::vector<ChunkKey> keys;
  {
    std::lock_guard lock(read_mutex_);
    Connection& c = ready(*reader_conn_, StoreError::Kind::kRead);
    keys = distinctKeys<ChunkKey>(c.conn, location_, "terrain_chunk", "cx", "cy");
  }
  StoreExtent listed;
  for (const ChunkKey& k : keys) growRange(listed.chunks, listed.chunk_min, listed.chunk_max, k);
  std::lock_guard extent(extent_mutex_);
  extent_.chunks = listed.chunks;
  extent_.chunk_min = listed.chunk_min;
  extent_.chunk_max = listed.chunk_max;
  return keys;
}

std::vector<RegionKey> PostgresMapStore::regionKeys() {
  std::vector<RegionKey> keys;
  {
    std::lock_guard lock(read_mutex_);
    Connection& c = ready(*reader_conn_, StoreError::Kind::kRead);
    keys = distinctKeys<RegionKey>(c.conn, location_, "obstacle_region", "rx", "ry");
  }
  StoreExtent listed;
  for (const RegionKey& k : keys)
    growRange(listed.regions, listed.region_min, listed.region_max, k);
  std::lock_guard extent(extent_mutex_);
  extent_.regions = listed.regions;
  extent_.region_min = listed.region_min;
  extent_.region_max = listed.region_max;
  return keys;
}

StoreExtent PostgresMapStore::extent() {
  StoreExtent e;
  {
    std::lock_guard extent(extent_mutex_);
    e = extent_;
  }
  std::lock_guard lock(read_mutex_);
  Connection& c = ready(*reader_conn_, StoreError::Kind::kRead);
  Result r = run(c.conn, location_,
                 "SELECT (pg_total_relation_size('terrain_chunk') + "
                 "pg_total_relation_size('obstacle_region') + "
                 "pg_total_relation_size('terragrid_meta'))::bigint",
                 nullptr, PGRES_TUPLES_OK, StoreError::Kind::kRead, "cannot read the extent");
  e.bytes = static_cast<std::uint64_t>(getInt8(r.get(), 0, 0));
  return e;
}

void PostgresMapStore::clear() {
  std::lock_guard lock(write_mutex_);
  Connection& c = ready(*writer_conn_, StoreError::Kind::kWrite);
  // Every writer's rows: a reset of the whole map is one for the whole fleet.
  Transaction tx(c.conn, location_);
  exec(c.conn, location_,
       "DELETE FROM terrain_chunk; DELETE FROM obstacle_region; DELETE FROM terragrid_meta",
       StoreError::Kind::kWrite, "cannot clear");
  tx.commit(location_);
  chunk_cells_ = 0;
  std::lock_guard extent(extent_mutex_);
  extent_ = StoreExtent{};
}

}  // namespace terragrid::store
