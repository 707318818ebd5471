#pragma once
// SQLite's own heap in this process (every connection's page cache, statements and schema), as
// sqlite3_status64(SQLITE_STATUS_MEMORY_USED) counts it: the part of the server's resident memory
// that the embedded store holds (/status memory.sqlite_bytes). Zero before any store is opened.
#include <cstdint>

namespace terragrid::store {

struct SqliteMemory {
  std::int64_t used_bytes = 0;     // now
  std::int64_t highest_bytes = 0;  // highest since the process started
};

SqliteMemory sqliteMemory();

}  // namespace terragrid::store
