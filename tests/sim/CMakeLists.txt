# The simulator: geometry, scenes, sensors, the written sequence; and long synthetic drives
# through the segmenter with accuracy and terrain-error floors.
add_executable(terragrid_sim_tests test_geometry.cpp test_road_path.cpp test_scene.cpp
                                   test_sequence.cpp)
target_link_libraries(terragrid_sim_tests PRIVATE terragrid_sim terragrid_core GTest::gtest_main)
target_compile_definitions(terragrid_sim_tests PRIVATE TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")
gtest_discover_tests(terragrid_sim_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)

add_executable(terragrid_sim_drive_tests test_drives.cpp)
target_link_libraries(terragrid_sim_drive_tests PRIVATE terragrid_sim terragrid_core GTest::gtest_main)
target_compile_definitions(terragrid_sim_drive_tests PRIVATE TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")
gtest_discover_tests(terragrid_sim_drive_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 900)

# The command lines end to end (terragrid-sim → terragrid-eval --terrain-gt), every sensor preset.
add_test(NAME terragrid_sim_cli
  COMMAND ${CMAKE_COMMAND} -DSIM=$<TARGET_FILE:terragrid-sim> -DEVAL=$<TARGET_FILE:terragrid-eval>
          -DSOURCE=${TERRAGRID_SOURCE_DIR} -DWORK=${CMAKE_CURRENT_BINARY_DIR}/sim_cli
          -P ${CMAKE_CURRENT_SOURCE_DIR}/sim_cli.cmake)
set_tests_properties(terragrid_sim_cli PROPERTIES TIMEOUT 300)
