# The simulator: geometry, scenes, sensors, the written sequence; and long synthetic drives
# through the segmenter with accuracy and terrain-error floors.
add_executable(terragrid_sim_tests test_geometry.cpp test_scene.cpp test_sequence.cpp)
target_link_libraries(terragrid_sim_tests PRIVATE terragrid_sim terragrid_core GTest::gtest_main)
target_compile_definitions(terragrid_sim_tests PRIVATE TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")
gtest_discover_tests(terragrid_sim_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)

add_executable(terragrid_sim_drive_tests test_drives.cpp)
target_link_libraries(terragrid_sim_drive_tests PRIVATE terragrid_sim terragrid_core GTest::gtest_main)
target_compile_definitions(terragrid_sim_drive_tests PRIVATE TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")
gtest_discover_tests(terragrid_sim_drive_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 900)
