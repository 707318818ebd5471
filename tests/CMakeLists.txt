find_package(GTest REQUIRED)
include(GoogleTest)
# A short simulated drive in the KITTI format (terragrid-sim, the HDL-64E on the urban street:
# 12 scans, ~9 m, written in ~1.5 s): the server, end-to-end and browser tests run on it when the
# shared KITTI sample is absent, so they run on any clone. Only tests that compare with the
# KITTI reference skip without it.
set(TERRAGRID_TEST_DRIVE ${CMAKE_BINARY_DIR}/test_drive/urban)
if(TARGET terragrid-sim)
  add_custom_command(
    OUTPUT ${TERRAGRID_TEST_DRIVE}/scene.json
    COMMAND ${CMAKE_COMMAND} -E rm -rf ${TERRAGRID_TEST_DRIVE}
    COMMAND terragrid-sim --scene urban --sensor hdl64e --scans 12 --out ${TERRAGRID_TEST_DRIVE}
            --quiet
    DEPENDS terragrid-sim ${CMAKE_SOURCE_DIR}/config/scenes/urban.json
    COMMENT "Simulated test drive (urban, 12 scans) for the tests without ../shared")
  add_custom_target(terragrid_test_drive ALL DEPENDS ${TERRAGRID_TEST_DRIVE}/scene.json)
endif()

# Each suite lives in its own folder with its own CMakeLists.txt.
foreach(suite IN ITEMS core store server e2e browser sim docs fuzz)
  if(suite STREQUAL "server" AND NOT TARGET terragrid-server)
    continue()  # built with TERRAGRID_BUILD_SERVER=OFF
  endif()
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${suite}/CMakeLists.txt)
    add_subdirectory(${suite})
  endif()
endforeach()
