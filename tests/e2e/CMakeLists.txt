# End-to-end tests: scripts/kitti_replay.py against a real terragrid-server, compared with
# terragrid-eval on the shared KITTI scans. Python (standard library + Debian's numpy).
set(TERRAGRID_E2E_PYTHON /usr/bin/python3)
set(TERRAGRID_E2E_SEQUENCE ${TERRAGRID_KITTI_SEQUENCE})

# The replay client alone: scan lists, poses, file checks, scoring, HTTP behaviour against a
# scripted loopback server.
add_test(NAME e2e.replay_unit
         COMMAND ${TERRAGRID_E2E_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_replay_unit.py)
set_tests_properties(e2e.replay_unit PROPERTIES
                     ENVIRONMENT "TERRAGRID_SEQUENCE=${TERRAGRID_E2E_SEQUENCE}"
                     TIMEOUT 300)

if(TARGET terragrid-server AND TARGET terragrid-eval AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/test_replay_e2e.py)
  # Also runs scripts/demo.sh --no-setup on this build. Without the shared KITTI data it runs on
  # the simulated test drive; exit code 77 only when neither is there (the test prints why).
  terragrid_live_server_test(e2e.replay_server ${CMAKE_CURRENT_SOURCE_DIR}/test_replay_e2e.py
                             TIMEOUT 900 ARGS --eval $<TARGET_FILE:terragrid-eval>)
endif()

# The long-drive benchmark in its short mode (1 km of the long_loop scene streamed at 20 Hz into
# real servers, store on and off when the build has the store): the pipeline end to end, about a
# minute. The figures are printed, not judged here (docs/benchmarks.md has the full run).
if(TARGET terragrid-server AND TARGET terragrid-sim)
  add_test(NAME e2e.long_drive_smoke
           COMMAND ${CMAKE_SOURCE_DIR}/scripts/bench_long_drive.sh ${CMAKE_BINARY_DIR} --km 1 --quiet)
  set_tests_properties(e2e.long_drive_smoke PROPERTIES TIMEOUT 900
                       PASS_REGULAR_EXPRESSION "complete: True")
endif()

# Registered clouds (POST /scans?origin=) and the sensor->base extrinsic (pose.frame=base)
# against real servers, on the scans kitti_replay.py sends (KITTI, else the simulated drive).
if(TARGET terragrid-server)
  terragrid_live_server_test(e2e.registered_clouds
                             ${CMAKE_CURRENT_SOURCE_DIR}/test_registered_clouds.py)
endif()

# scripts/bag_replay.py: ROS 1 bags written by the test (rosbag's writer) from the scans and poses
# kitti_replay.py sends, replayed into real servers: labels byte-identical to kitti_replay.py's.
if(TARGET terragrid-server)
  terragrid_live_server_test(e2e.bag_replay ${CMAKE_CURRENT_SOURCE_DIR}/test_bag_replay.py
                             TIMEOUT 600)
endif()

# scripts/mcap_replay.mjs: ROS 2 .mcap files written by the test (@mcap/core's writer,
# tests/e2e/write_mcap.mjs) from the same scans and poses, replayed into real servers: labels
# byte-identical to kitti_replay.py's. Needs scripts/node_modules (scripts/setup.sh: npm ci).
find_program(TERRAGRID_NODE node)
if(TARGET terragrid-server AND TERRAGRID_NODE)
  terragrid_live_server_test(e2e.mcap_replay ${CMAKE_CURRENT_SOURCE_DIR}/test_mcap_replay.py
                             TIMEOUT 600)
endif()

# The two bag clients' PointCloud2 decoding and pose arithmetic on the same inputs, no server:
# every layout decoded alike, broken clouds refused, the same bytes and bits from Python and node.
add_test(NAME e2e.point_cloud2_unit
         COMMAND ${TERRAGRID_E2E_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_point_cloud2_unit.py)
set_tests_properties(e2e.point_cloud2_unit PROPERTIES TIMEOUT 120)
