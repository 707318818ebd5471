# Browser test of the web viewer: the real server, real KITTI scans (without them the simulated
# test drive), Debian's Chromium driven by playwright-core from web/node_modules. Skips (with a
# message) when Chromium or web/node_modules is absent.
if(TARGET terragrid-server)
  find_program(TERRAGRID_NODE node)
  if(TERRAGRID_NODE)
    add_test(NAME browser.viewer
             COMMAND ${TERRAGRID_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/viewer_test.mjs
                     --server $<TARGET_FILE:terragrid-server>
                     --web ${TERRAGRID_SOURCE_DIR}/web
                     --shared ${TERRAGRID_SHARED_DIR}
                     --fallback-sequence ${TERRAGRID_TEST_DRIVE}
                     --artifacts ${CMAKE_BINARY_DIR}/artifacts
             WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
    set_tests_properties(browser.viewer PROPERTIES
                         TIMEOUT 900
                         LABELS browser
                         SKIP_REGULAR_EXPRESSION "skipped: ")
    # The geo view: MapLibre GL's hillshade of a raster-dem source on the geo-anchored
    # Web-Mercator TileJSON (issue 16 item 4), screenshots checked.
    add_test(NAME browser.geo
             COMMAND ${TERRAGRID_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/geo_test.mjs
                     --server $<TARGET_FILE:terragrid-server>
                     --web ${TERRAGRID_SOURCE_DIR}/web
                     --shared ${TERRAGRID_SHARED_DIR}
                     --fallback-sequence ${TERRAGRID_TEST_DRIVE}
                     --artifacts ${CMAKE_BINARY_DIR}/artifacts
             WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
    set_tests_properties(browser.geo PROPERTIES
                         TIMEOUT 300
                         LABELS browser
                         SKIP_REGULAR_EXPRESSION "skipped: ")
  else()
    message(STATUS "browser tests: node not found, browser.viewer not registered")
  endif()
endif()
