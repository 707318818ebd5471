# Unit tests of terragrid_core, and the regression test on the shared KITTI scans.
file(GLOB CORE_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
add_executable(terragrid_core_tests ${CORE_TEST_SOURCES})
target_link_libraries(terragrid_core_tests PRIVATE terragrid_core nlohmann_json::nlohmann_json
                      GTest::gtest_main)
# The thread pool is internal to the core; its test reaches it directly.
target_include_directories(terragrid_core_tests PRIVATE ${CMAKE_SOURCE_DIR}/core/src)
target_compile_definitions(terragrid_core_tests PRIVATE
  TERRAGRID_SHARED_DIR="${TERRAGRID_SHARED_DIR}" TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")
gtest_discover_tests(terragrid_core_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)

# The evaluation command line itself (exit codes and JSON keys).
add_test(NAME terragrid_eval_cli
  COMMAND ${CMAKE_COMMAND} -DEVAL=$<TARGET_FILE:terragrid-eval> -DSHARED=${TERRAGRID_SHARED_DIR}
          -DSOURCE=${TERRAGRID_SOURCE_DIR} -DWORK=${CMAKE_CURRENT_BINARY_DIR}/eval_cli
          -P ${CMAKE_CURRENT_SOURCE_DIR}/eval_cli.cmake)

# No allocation per scan in steady state (its own program: it replaces the global operator new).
add_executable(terragrid_alloc_tests steady_state_allocations.cpp)
target_link_libraries(terragrid_alloc_tests PRIVATE terragrid_core GTest::gtest_main)
target_include_directories(terragrid_alloc_tests PRIVATE ${CMAKE_SOURCE_DIR}/bench)
gtest_discover_tests(terragrid_alloc_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
