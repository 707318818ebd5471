# Store suite: the MapStore contract run against every backend, and SQLite's file faults.
if(NOT TARGET terragrid_store)
  return()
endif()
find_package(SQLite3 REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBPQ REQUIRED IMPORTED_TARGET libpq)
find_package(octomap REQUIRED)

# A real PostgreSQL for every test that needs one: a throwaway cluster (scripts/pg_cluster.sh:
# initdb + pg_ctl, Unix socket in /tmp) started before them and stopped after them, also when
# they fail (ctest fixture). A test binary run by hand starts its own (pg_test_cluster.hpp).
string(MD5 TERRAGRID_PG_TAG "${CMAKE_BINARY_DIR}")
string(SUBSTRING "${TERRAGRID_PG_TAG}" 0 10 TERRAGRID_PG_TAG)
set(TERRAGRID_PG_DIR /tmp/terragrid_pg_ctest_${TERRAGRID_PG_TAG})
set(TERRAGRID_PG_SCRIPT ${CMAKE_SOURCE_DIR}/scripts/pg_cluster.sh)
add_test(NAME pg_cluster_start COMMAND ${TERRAGRID_PG_SCRIPT} fresh ${TERRAGRID_PG_DIR})
add_test(NAME pg_cluster_stop COMMAND ${TERRAGRID_PG_SCRIPT} stop ${TERRAGRID_PG_DIR})
set_tests_properties(pg_cluster_start PROPERTIES FIXTURES_SETUP pg_cluster TIMEOUT 60)
set_tests_properties(pg_cluster_stop PROPERTIES FIXTURES_CLEANUP pg_cluster TIMEOUT 60)
execute_process(COMMAND ${TERRAGRID_PG_SCRIPT} url ${TERRAGRID_PG_DIR}
                OUTPUT_VARIABLE TERRAGRID_PG_URL OUTPUT_STRIP_TRAILING_WHITESPACE)
set(TERRAGRID_PG_TEST_PROPERTIES FIXTURES_REQUIRED pg_cluster
    ENVIRONMENT "TERRAGRID_TEST_PG_URL=${TERRAGRID_PG_URL}")

add_executable(terragrid_store_tests test_map_store.cpp test_postgres_map_store.cpp)
target_include_directories(terragrid_store_tests SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
target_link_libraries(terragrid_store_tests PRIVATE terragrid_store SQLite::SQLite3
                      PkgConfig::LIBPQ ${OCTOMAP_LIBRARIES} GTest::gtest_main)
target_compile_definitions(terragrid_store_tests PRIVATE
  TERRAGRID_PG_CLUSTER_SCRIPT="${TERRAGRID_PG_SCRIPT}")
gtest_discover_tests(terragrid_store_tests DISCOVERY_TIMEOUT 60
                     PROPERTIES TIMEOUT 120 ${TERRAGRID_PG_TEST_PROPERTIES})

# The store through a real server process (needs the server build).
if(TARGET terragrid-server)
  find_package(PkgConfig REQUIRED)
  pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)
  find_package(octomap REQUIRED)
  find_package(OpenCV REQUIRED COMPONENTS core imgcodecs)  # real PNG decoding of the tiles
  add_executable(terragrid_store_server_tests test_store_server.cpp)
  target_include_directories(terragrid_store_server_tests SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS}
                                                                          ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(terragrid_store_server_tests PRIVATE terragrid_core PkgConfig::HTTPLIB
                        nlohmann_json::nlohmann_json ${OCTOMAP_LIBRARIES} opencv_core
                        opencv_imgcodecs GTest::gtest_main)
  target_compile_definitions(terragrid_store_server_tests PRIVATE
    TERRAGRID_SERVER_BIN="$<TARGET_FILE:terragrid-server>")
  add_dependencies(terragrid_store_server_tests terragrid-server)
  gtest_discover_tests(terragrid_store_server_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)

  # Several servers on one PostgreSQL (the fixture's cluster; the outage test starts its own).
  add_executable(terragrid_pg_server_tests test_pg_server.cpp)
  target_include_directories(terragrid_pg_server_tests SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  target_link_libraries(terragrid_pg_server_tests PRIVATE terragrid_core PkgConfig::HTTPLIB
                        PkgConfig::LIBPQ nlohmann_json::nlohmann_json ${OCTOMAP_LIBRARIES}
                        GTest::gtest_main)
  target_compile_definitions(terragrid_pg_server_tests PRIVATE
    TERRAGRID_SERVER_BIN="$<TARGET_FILE:terragrid-server>"
    TERRAGRID_PG_CLUSTER_SCRIPT="${TERRAGRID_PG_SCRIPT}")
  add_dependencies(terragrid_pg_server_tests terragrid-server)
  gtest_discover_tests(terragrid_pg_server_tests DISCOVERY_TIMEOUT 60
                       PROPERTIES TIMEOUT 300 ${TERRAGRID_PG_TEST_PROPERTIES})

  # The one cell fusion rule on the store's read path and the live windows' (fleet_terrain).
  add_executable(terragrid_cell_fusion_tests test_cell_fusion.cpp)
  target_link_libraries(terragrid_cell_fusion_tests PRIVATE terragrid_server_lib GTest::gtest_main)
  gtest_discover_tests(terragrid_cell_fusion_tests TEST_PREFIX "store." DISCOVERY_TIMEOUT 60
                       PROPERTIES TIMEOUT 60)
endif()

if(TARGET terragrid_mapping)
  find_package(octomap REQUIRED)
  add_executable(terragrid_store_region_tests test_octree_regions.cpp test_map_file_writer.cpp)
  target_include_directories(terragrid_store_region_tests SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  target_link_libraries(terragrid_store_region_tests PRIVATE terragrid_mapping ${OCTOMAP_LIBRARIES}
                        GTest::gtest_main)
  gtest_discover_tests(terragrid_store_region_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)

  # The read cache's evicted chunks' cell arrays handed to the next decode.
  add_executable(terragrid_chunk_read_cache_tests test_chunk_read_cache.cpp)
  target_link_libraries(terragrid_chunk_read_cache_tests PRIVATE terragrid_store_link
                        GTest::gtest_main)
  gtest_discover_tests(terragrid_chunk_read_cache_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 60)

  # A fleet vehicle's first window through a checkpoint (MapKeeper, two mappers, a real SQLite file).
  add_executable(terragrid_fleet_window_tests test_fleet_window.cpp)
  target_link_libraries(terragrid_fleet_window_tests PRIVATE terragrid_store_link GTest::gtest_main)
  gtest_discover_tests(terragrid_fleet_window_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
endif()
