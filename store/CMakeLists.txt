# terragrid_store: the map store (MapStore interface, one file per backend). Depends on
# terragrid_core for the lattice and cell types only; core knows nothing of it.
find_package(SQLite3 REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBPQ REQUIRED IMPORTED_TARGET libpq)
find_package(octomap REQUIRED)
add_library(terragrid_store STATIC src/map_store.cpp src/sqlite_map_store.cpp
            src/postgres_map_store.cpp src/writer_fusion.cpp src/chunk_cell_buffers.cpp
            src/sqlite_memory.cpp)
target_include_directories(terragrid_store PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(terragrid_store SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
target_link_libraries(terragrid_store PUBLIC terragrid_core PRIVATE SQLite::SQLite3 PkgConfig::LIBPQ
                      ${OCTOMAP_LIBRARIES})

# terragrid_store_link: the MapKeeper between the live map (terragrid_mapping) and a MapStore —
# write-through, prefetch, checkpoints, and the whole-map readers.
if(TARGET terragrid_mapping)
  add_library(terragrid_store_link STATIC src/chunk_cache.cpp src/chunk_read_cache.cpp
                                          src/map_keeper.cpp src/fleet_link.cpp)
  target_include_directories(terragrid_store_link PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_link_libraries(terragrid_store_link PUBLIC terragrid_store terragrid_mapping)
endif()

# bench_store_writes: chunk writes per second a store sustains (scripts/bench_pg.sh).
if(TERRAGRID_BUILD_BENCHMARKS AND EXISTS ${CMAKE_SOURCE_DIR}/bench/bench_store_writes.cpp)
  add_executable(bench_store_writes ${CMAKE_SOURCE_DIR}/bench/bench_store_writes.cpp)
  target_link_libraries(bench_store_writes PRIVATE terragrid_store PkgConfig::LIBPQ)
endif()

# bench_fill_store: a long synthetic map in an SQLite store (scripts/bench_store_reads.sh); its
# obstacle regions come from the octree (terragrid_mapping).
if(TERRAGRID_BUILD_BENCHMARKS AND TARGET terragrid_mapping)
  add_executable(bench_fill_store ${CMAKE_SOURCE_DIR}/bench/bench_fill_store.cpp)
  target_link_libraries(bench_fill_store PRIVATE terragrid_store terragrid_mapping)
endif()
