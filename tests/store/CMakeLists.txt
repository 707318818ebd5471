# Store suite: the MapStore contract run against every backend, and SQLite's file faults.
if(NOT TARGET terragrid_store)
  return()
endif()
find_package(SQLite3 REQUIRED)
add_executable(terragrid_store_tests test_map_store.cpp)
target_link_libraries(terragrid_store_tests PRIVATE terragrid_store SQLite::SQLite3 GTest::gtest_main)
gtest_discover_tests(terragrid_store_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)

# The store through a real server process (needs the server build).
if(TARGET terragrid-server)
  find_package(PkgConfig REQUIRED)
  pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)
  find_package(octomap REQUIRED)
  add_executable(terragrid_store_server_tests test_store_server.cpp)
  target_include_directories(terragrid_store_server_tests SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  target_link_libraries(terragrid_store_server_tests PRIVATE terragrid_core PkgConfig::HTTPLIB
                        nlohmann_json::nlohmann_json ${OCTOMAP_LIBRARIES} GTest::gtest_main)
  target_compile_definitions(terragrid_store_server_tests PRIVATE
    TERRAGRID_SERVER_BIN="$<TARGET_FILE:terragrid-server>")
  add_dependencies(terragrid_store_server_tests terragrid-server)
  gtest_discover_tests(terragrid_store_server_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)
endif()

if(TARGET terragrid_mapping)
  find_package(octomap REQUIRED)
  add_executable(terragrid_store_region_tests test_octree_regions.cpp)
  target_include_directories(terragrid_store_region_tests SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  target_link_libraries(terragrid_store_region_tests PRIVATE terragrid_mapping ${OCTOMAP_LIBRARIES}
                        GTest::gtest_main)
  gtest_discover_tests(terragrid_store_region_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
endif()
