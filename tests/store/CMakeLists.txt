# Store suite: the MapStore contract run against every backend, and SQLite's file faults.
if(NOT TARGET terragrid_store)
  return()
endif()
find_package(SQLite3 REQUIRED)
add_executable(terragrid_store_tests test_map_store.cpp)
target_link_libraries(terragrid_store_tests PRIVATE terragrid_store SQLite::SQLite3 GTest::gtest_main)
gtest_discover_tests(terragrid_store_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
