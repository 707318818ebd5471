# Browser tests of the web pages: the real server, real KITTI scans (without them the simulated
# test drive), Debian's Chromium driven by playwright-core from web/node_modules
# (tests/browser/harness.mjs). Each skips (with a message) when Chromium or web/node_modules is
# absent.
if(TARGET terragrid-server)
  find_program(TERRAGRID_NODE node)
  if(TERRAGRID_NODE)
    function(terragrid_browser_test name script timeout)
      add_test(NAME ${name}
               COMMAND ${TERRAGRID_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/${script}
                       --server $<TARGET_FILE:terragrid-server>
                       --web ${TERRAGRID_SOURCE_DIR}/web
                       --shared ${TERRAGRID_SHARED_DIR}
                       --fallback-sequence ${TERRAGRID_TEST_DRIVE}
                       --artifacts ${CMAKE_BINARY_DIR}/artifacts
               WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
      set_tests_properties(${name} PROPERTIES TIMEOUT ${timeout} LABELS browser
                           SKIP_REGULAR_EXPRESSION "skipped: ")
    endfunction()
    # The viewer (web/index.html): map tiles, the 3-D view, status, downloads, live updates.
    terragrid_browser_test(browser.viewer viewer_test.mjs 900)
    # The geo view: MapLibre GL's hillshade of a raster-dem source on the geo-anchored
    # Web-Mercator TileJSON (issue 16 item 4), screenshots checked.
    terragrid_browser_test(browser.geo geo_test.mjs 300)
  else()
    message(STATUS "browser tests: node not found, browser tests not registered")
  endif()
endif()
