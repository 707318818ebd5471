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

# A Python test against real terragrid-servers, on tests/server/live_server.py's command line:
# --server, --sequence (default: the shared KITTI sequence 00) and --fallback-sequence (default:
# the simulated test drive), then ARGS; exit 77 is a skip.
#   terragrid_live_server_test(NAME SCRIPT [TIMEOUT s] [SEQUENCE dir] [FALLBACK dir] [ARGS ...])
set(TERRAGRID_KITTI_SEQUENCE ${TERRAGRID_SHARED_DIR}/data/semantickitti/sequences/00)
function(terragrid_live_server_test name script)
  cmake_parse_arguments(T "" "TIMEOUT;SEQUENCE;FALLBACK" "ARGS" ${ARGN})
  if(NOT DEFINED T_TIMEOUT)
    set(T_TIMEOUT 300)
  endif()
  if(NOT DEFINED T_SEQUENCE)
    set(T_SEQUENCE ${TERRAGRID_KITTI_SEQUENCE})
  endif()
  if(NOT DEFINED T_FALLBACK)
    set(T_FALLBACK ${TERRAGRID_TEST_DRIVE})
  endif()
  add_test(NAME ${name}
           COMMAND /usr/bin/python3 ${script} --server $<TARGET_FILE:terragrid-server>
                   --sequence ${T_SEQUENCE} --fallback-sequence "${T_FALLBACK}" ${T_ARGS})
  set_tests_properties(${name} PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT ${T_TIMEOUT})
endfunction()

# Each suite lives in its own folder with its own CMakeLists.txt.
foreach(suite IN ITEMS core store server e2e browser sim docs fuzz)
  if(suite STREQUAL "server" AND NOT TARGET terragrid-server)
    continue()  # built with TERRAGRID_BUILD_SERVER=OFF
  endif()
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${suite}/CMakeLists.txt)
    add_subdirectory(${suite})
  endif()
endforeach()
