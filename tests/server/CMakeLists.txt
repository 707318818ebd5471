# Server suite: unit tests of terragrid_mapping (octree, tiles, scan decoding) and HTTP tests
# against a real terragrid-server on a free loopback port.
find_package(PkgConfig REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)
find_package(octomap REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgcodecs)

add_executable(terragrid_mapping_tests test_obstacle_octree.cpp test_tile_renderer.cpp
                                       test_navigation_layers.cpp
                                       test_scan_decoding.cpp test_png_encode.cpp)
# test_png_encode.cpp: the encoder's own header, and zlib for a PNG reader independent of libpng.
find_package(ZLIB REQUIRED)
target_include_directories(terragrid_mapping_tests PRIVATE ${CMAKE_SOURCE_DIR}/core/src/mapping)
target_include_directories(terragrid_mapping_tests SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS}
                                                          ${OpenCV_INCLUDE_DIRS})
target_link_libraries(terragrid_mapping_tests PRIVATE terragrid_mapping
                      ${OCTOMAP_LIBRARIES} opencv_core opencv_imgcodecs ZLIB::ZLIB
                      GTest::gtest_main)
gtest_discover_tests(terragrid_mapping_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)

add_executable(terragrid_server_tests test_server_http.cpp)
target_include_directories(terragrid_server_tests PRIVATE ${CMAKE_SOURCE_DIR}/bench)
target_include_directories(terragrid_server_tests SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS}
                                                          ${OpenCV_INCLUDE_DIRS})
target_link_libraries(terragrid_server_tests PRIVATE terragrid_core PkgConfig::HTTPLIB
                      nlohmann_json::nlohmann_json ${OCTOMAP_LIBRARIES} opencv_core
                      opencv_imgcodecs GTest::gtest_main)
target_compile_definitions(terragrid_server_tests PRIVATE
  TERRAGRID_SHARED_DIR="${TERRAGRID_SHARED_DIR}" TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}"
  TERRAGRID_TEST_DRIVE="${TERRAGRID_TEST_DRIVE}"
  TERRAGRID_SERVER_BIN="$<TARGET_FILE:terragrid-server>"
  TERRAGRID_EVAL_BIN="$<TARGET_FILE:terragrid-eval>")
add_dependencies(terragrid_server_tests terragrid-server terragrid-eval)
if(TARGET terragrid_test_drive)
  add_dependencies(terragrid_server_tests terragrid_test_drive)
endif()
gtest_discover_tests(terragrid_server_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)

# The ingest queue's order between vehicles (server/ingest_queue.*), on the real queue.
add_executable(terragrid_ingest_queue_tests test_ingest_queue.cpp)
target_link_libraries(terragrid_ingest_queue_tests PRIVATE terragrid_server_lib GTest::gtest_main)
gtest_discover_tests(terragrid_ingest_queue_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 60)

# The connection layer and the HTTP conventions (issues 11 and 14) against a real server,
# through raw loopback sockets (tests/server/loopback_socket.hpp).
add_executable(terragrid_connection_tests test_connections.cpp test_http_conventions.cpp)
target_link_libraries(terragrid_connection_tests PRIVATE nlohmann_json::nlohmann_json
                      GTest::gtest_main)
target_compile_definitions(terragrid_connection_tests PRIVATE
  TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}"
  TERRAGRID_SERVER_BIN="$<TARGET_FILE:terragrid-server>")
add_dependencies(terragrid_connection_tests terragrid-server)
gtest_discover_tests(terragrid_connection_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)

# map.geo: GeoAnchor (PROJ) against closed formulas, the Web-Mercator tiles decoded (issue 16 item 4).
add_executable(terragrid_geo_tests test_geo_anchor.cpp)
target_include_directories(terragrid_geo_tests SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(terragrid_geo_tests PRIVATE terragrid_mapping opencv_core opencv_imgcodecs
                      nlohmann_json::nlohmann_json GTest::gtest_main)
gtest_discover_tests(terragrid_geo_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)

# Octree readers against a big merged update (issue 11 item 9); far readers that skip the live
# tree (its live bound, issue 12) against racing writers.
add_executable(terragrid_octree_reader_tests test_octree_readers.cpp test_octree_live_bound.cpp)
target_include_directories(terragrid_octree_reader_tests SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
target_link_libraries(terragrid_octree_reader_tests PRIVATE terragrid_mapping ${OCTOMAP_LIBRARIES}
                      GTest::gtest_main)
gtest_discover_tests(terragrid_octree_reader_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)

# The terrain as GIS tools read it (PIL, gdalinfo where installed), against a real server on the
# shared KITTI scans or, without them, the simulated test drive.
terragrid_live_server_test(server.gis_readers ${CMAKE_CURRENT_SOURCE_DIR}/test_gis_readers.py)

# map.geo against real servers: the Web-Mercator TileJSON and tiles decoded (PIL) against
# /terrain/height, 404/400 at the edges, gdalinfo on dem.tif (CRS, WGS84 corners) for an origin
# and a UTM anchor (issue 16 item 4).
terragrid_live_server_test(server.geo ${CMAKE_CURRENT_SOURCE_DIR}/test_geo_server.py)

# What the server prints: stdout only the "listening on" line, stderr an access line per request
# and a line per scan at server.log_level info, fewer at warn, queries at debug.
terragrid_live_server_test(server.logs ${CMAKE_CURRENT_SOURCE_DIR}/test_server_logs.py)

# GET /terrain/dem.tif: a simulated drive into a real server, the GeoTIFF decoded with GDAL.
find_package(GDAL REQUIRED)
add_executable(terragrid_dem_tests test_dem_export.cpp)
target_include_directories(terragrid_dem_tests PRIVATE ${CMAKE_SOURCE_DIR}/bench)
target_link_libraries(terragrid_dem_tests PRIVATE terragrid_sim terragrid_core GDAL::GDAL
                      nlohmann_json::nlohmann_json GTest::gtest_main)
target_compile_definitions(terragrid_dem_tests PRIVATE TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}"
  TERRAGRID_SERVER_BIN="$<TARGET_FILE:terragrid-server>")
add_dependencies(terragrid_dem_tests terragrid-server)
gtest_discover_tests(terragrid_dem_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)

# PCD reader: unit cases and files written by PCL itself (round trip; PCL only here).
find_package(PCL REQUIRED COMPONENTS common io)
add_executable(terragrid_pcd_tests test_pcd_reader.cpp)
target_include_directories(terragrid_pcd_tests SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(terragrid_pcd_tests PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(terragrid_pcd_tests PRIVATE terragrid_mapping ${PCL_LIBRARIES}
                      GTest::gtest_main)
gtest_discover_tests(terragrid_pcd_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)

# Every bad input of issue 11 (and the pose rules of issue 14) against a real server process:
# synthetic scans only, no KITTI data.
add_executable(terragrid_bad_input_tests test_bad_input.cpp)
target_include_directories(terragrid_bad_input_tests PRIVATE ${CMAKE_SOURCE_DIR}/bench)
target_link_libraries(terragrid_bad_input_tests PRIVATE terragrid_core PkgConfig::HTTPLIB
                      nlohmann_json::nlohmann_json GTest::gtest_main)
target_compile_definitions(terragrid_bad_input_tests PRIVATE
  TERRAGRID_SERVER_BIN="$<TARGET_FILE:terragrid-server>")
add_dependencies(terragrid_bad_input_tests terragrid-server)
gtest_discover_tests(terragrid_bad_input_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)

# Several vehicles on one server (issue 17 item 3): interleaved labels equal to each vehicle
# alone, bad IDs, the cap, /status and /metrics per vehicle, idle vehicles freed into the store,
# both vehicles' terrain in tiles with the SQLite store (live and after a restart).
terragrid_live_server_test(server.fleet ${CMAKE_CURRENT_SOURCE_DIR}/test_fleet.py
                           SEQUENCE ${TERRAGRID_TEST_DRIVE} FALLBACK ${TERRAGRID_KITTI_SEQUENCE})
# Every server serves the fleet's map from one PostgreSQL (a server that saw no scan, a restarted
# one): the store suite's throwaway cluster (its ctest fixture and URL, tests/store); without it
# the test skips.
get_directory_property(TERRAGRID_FLEET_PG_PROPERTIES DIRECTORY ${CMAKE_SOURCE_DIR}/tests/store
                       DEFINITION TERRAGRID_PG_TEST_PROPERTIES)
terragrid_live_server_test(server.fleet_pg ${CMAKE_CURRENT_SOURCE_DIR}/test_fleet_pg.py
                           SEQUENCE ${TERRAGRID_TEST_DRIVE} FALLBACK ${TERRAGRID_KITTI_SEQUENCE})
if(TERRAGRID_FLEET_PG_PROPERTIES)
  set_tests_properties(server.fleet_pg PROPERTIES ${TERRAGRID_FLEET_PG_PROPERTIES})
endif()
# The navigation outputs (issue 16) of a real server on the simulated test drive: occupancy.pgm/.yaml
# (PIL), navigation tile layers, dem.tif bands (GDAL), accumulation, the store after a restart.
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/test_nav_maps.py)
  terragrid_live_server_test(server.nav_maps ${CMAKE_CURRENT_SOURCE_DIR}/test_nav_maps.py
                             SEQUENCE ${TERRAGRID_TEST_DRIVE})
endif()

# Issue 16 "what it must reach", with thresholds that can fail: occupancy against the scenes'
# obstacle footprints (>= 98 % of the observed cells within 30 m), slope RMSE <= 2 deg within 20 m
# on slope25 and hills, every curb of urban found by the step layer (scripts/nav_check.py prints
# the figures; docs/benchmarks.md has the longer drives).
if(TARGET terragrid-sim AND EXISTS ${CMAKE_SOURCE_DIR}/scripts/nav_check.py)
  add_test(NAME nav.must_reach
           COMMAND /usr/bin/python3 ${CMAKE_SOURCE_DIR}/scripts/nav_check.py
                   --build ${CMAKE_BINARY_DIR} --scenes urban,slope25,hills
                   --sequence urban=${TERRAGRID_TEST_DRIVE} --scans 20 --check)
  set_tests_properties(nav.must_reach PROPERTIES TIMEOUT 300)
endif()
