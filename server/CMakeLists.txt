# terragrid-server: the HTTP shell around terragrid_mapping (routes, ingest queue, main()).
find_package(PkgConfig REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)
# PCD bodies are read by terragrid_mapping's own reader (core/src/mapping/pcd_reader.cpp): the
# server does not link PCL (only the PCD compatibility test does, to write files with it).

# GDAL only in dem_export.cpp (the GeoTIFF of GET /terrain/dem.tif).
find_package(GDAL REQUIRED)
add_library(terragrid_dem STATIC dem_export.cpp)
target_include_directories(terragrid_dem PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(terragrid_dem PUBLIC terragrid_mapping PRIVATE GDAL::GDAL)

add_library(terragrid_server_lib STATIC map_service.cpp http_util.cpp routes.cpp pose_json.cpp
                                       buffered_http_server.cpp request_policy.cpp
                                       viewer_files.cpp vehicle.cpp vehicle_query.cpp
                                       fleet_terrain.cpp)
# The ingest queue's order: each vehicle's scans in order, turns between vehicles.
target_sources(terragrid_server_lib PRIVATE ingest_queue.cpp)
# The navigation layers (occupancy, terrain analysis) over the whole map (issue 16).
target_sources(terragrid_server_lib PRIVATE nav_maps.cpp)
# ETag / If-None-Match for tiles, the heightmap and the octree downloads.
target_sources(terragrid_server_lib PRIVATE conditional_get.cpp)
# POST /scans?origin=: registered clouds (points in the map frame).
target_sources(terragrid_server_lib PRIVATE registered_scan.cpp)
# The stderr log: access lines, scan lines, start and stop.
target_sources(terragrid_server_lib PRIVATE server_log.cpp)
# POST /scans stage by stage (Server-Timing header, /metrics).
target_sources(terragrid_server_lib PRIVATE scan_request_timing.cpp)
# The scan body read into the HTTP thread's point cloud (no copy, no allocation per request).
target_sources(terragrid_server_lib PRIVATE scan_body.cpp)
# Encoded far tiles the store alone answers, kept per read generation.
target_sources(terragrid_server_lib PRIVATE stored_tile_cache.cpp)
# A map-frame tile's answer stage by stage (Server-Timing header).
target_sources(terragrid_server_lib PRIVATE tile_request_timing.cpp)
# What the process holds: resident set, the malloc heap (/status memory, /metrics).
target_sources(terragrid_server_lib PRIVATE process_memory.cpp)
# The server's allocator: jemalloc (Debian libjemalloc-dev), linked into terragrid-server and
# every test that links this library. glibc's malloc held ~1.7x the live octree's model (a 16-byte
# header per node) and kept a growing share of freed pages resident after the revisit (issue 12,
# docs/benchmarks.md "ninth session" and "tenth session, `alloc`"). Sanitizer builds
# (TERRAGRID_SANITIZE) keep the system allocator: ASan and TSan replace malloc themselves, and
# /status then says "allocator": "system" with no heap figures.
if(TERRAGRID_SANITIZE)
  message(STATUS "terragrid-server: system allocator (TERRAGRID_SANITIZE=${TERRAGRID_SANITIZE})")
else()
  pkg_check_modules(JEMALLOC IMPORTED_TARGET jemalloc)
  if(NOT JEMALLOC_FOUND)
    message(FATAL_ERROR "terragrid-server links jemalloc: install Debian's libjemalloc-dev "
                        "(scripts/setup.sh does), or configure with -DTERRAGRID_BUILD_SERVER=OFF")
  endif()
  target_link_libraries(terragrid_server_lib PUBLIC PkgConfig::JEMALLOC)
  set_property(SOURCE process_memory.cpp main.cpp APPEND PROPERTY COMPILE_DEFINITIONS
               TERRAGRID_JEMALLOC=1)
endif()
target_include_directories(terragrid_server_lib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(terragrid_server_lib PUBLIC terragrid_mapping terragrid_store_link terragrid_dem
                                           PkgConfig::HTTPLIB nlohmann_json::nlohmann_json)

add_executable(terragrid-server main.cpp)
target_link_libraries(terragrid-server PRIVATE terragrid_server_lib)
target_compile_definitions(terragrid-server PRIVATE TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")

# The server benchmark client (bench/bench_server.cpp) needs the HTTP client: built here.
if(TERRAGRID_BUILD_BENCHMARKS AND EXISTS ${CMAKE_SOURCE_DIR}/bench/bench_server.cpp)
  add_executable(bench_server ${CMAKE_SOURCE_DIR}/bench/bench_server.cpp)
  target_link_libraries(bench_server PRIVATE terragrid_core PkgConfig::HTTPLIB
                                     nlohmann_json::nlohmann_json)
  target_compile_definitions(bench_server PRIVATE TERRAGRID_SHARED_DIR="${TERRAGRID_SHARED_DIR}")
endif()
if(TERRAGRID_BUILD_BENCHMARKS AND EXISTS ${CMAKE_SOURCE_DIR}/bench/bench_server_octree.cpp)
  add_executable(bench_server_octree ${CMAKE_SOURCE_DIR}/bench/bench_server_octree.cpp)
  target_link_libraries(bench_server_octree PRIVATE terragrid_mapping)
  target_compile_definitions(bench_server_octree PRIVATE
    TERRAGRID_SHARED_DIR="${TERRAGRID_SHARED_DIR}" TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")
endif()
# PNG encode time and size on real tiles: encodePng (core/src/mapping) against OpenCV's imencode.
if(TERRAGRID_BUILD_BENCHMARKS AND EXISTS ${CMAKE_SOURCE_DIR}/bench/bench_png_encode.cpp)
  find_package(OpenCV REQUIRED COMPONENTS core imgcodecs)
  add_executable(bench_png_encode ${CMAKE_SOURCE_DIR}/bench/bench_png_encode.cpp)
  target_include_directories(bench_png_encode PRIVATE ${CMAKE_SOURCE_DIR}/core/src/mapping)
  target_include_directories(bench_png_encode SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(bench_png_encode PRIVATE terragrid_mapping opencv_core opencv_imgcodecs)
endif()
if(TERRAGRID_BUILD_BENCHMARKS AND EXISTS ${CMAKE_SOURCE_DIR}/bench/bench_connections.cpp)
  add_executable(bench_connections ${CMAKE_SOURCE_DIR}/bench/bench_connections.cpp)
  target_link_libraries(bench_connections PRIVATE terragrid_core PkgConfig::HTTPLIB
                                          nlohmann_json::nlohmann_json)
  target_compile_definitions(bench_connections PRIVATE
    TERRAGRID_SHARED_DIR="${TERRAGRID_SHARED_DIR}")
endif()
