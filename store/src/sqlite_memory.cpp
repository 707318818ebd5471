#include "terragrid/store/sqlite_memory.hpp"

#include <sqlite3.h>

namespace terragrid::store {

SqliteMemory sqliteMemory() {
  sqlite3_int64 used = 0, highest = 0;
  SqliteMemory m;
  if (sqlite3_status64(SQLITE_STATUS_MEMORY_USED, &used, &highest, 0) == SQLITE_OK) {
    m.used_bytes = used;
    m.highest_bytes = highest;
  }
  return m;
}

}  // namespace terragrid::store
