# terragrid_store: the map store (MapStore interface, one file per backend). Depends on
# terragrid_core for the lattice and cell types only; core knows nothing of it.
find_package(SQLite3 REQUIRED)
add_library(terragrid_store STATIC src/map_store.cpp src/sqlite_map_store.cpp)
target_include_directories(terragrid_store PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(terragrid_store PUBLIC terragrid_core PRIVATE SQLite::SQLite3)
