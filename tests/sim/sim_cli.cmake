# terragrid-sim and terragrid-eval --terrain-gt as a user runs them: every sensor preset
# simulates a short drive that terragrid-eval reads (with the preset's config fragment) and
# scores against the labels and the terrain truth; bad arguments fail with a message.
file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK})

include(${CMAKE_CURRENT_LIST_DIR}/../expect_failure.cmake)

expect_failure(${SIM} "--scene, --sensor and one of --out or --post are required" --scene urban)
expect_failure(${SIM} "--scene, --sensor and one of --out or --post are required" --scene urban
               --sensor hdl64e --out ${WORK}/x --post http://127.0.0.1:9)
expect_failure(${SIM} "go with --post" --scene urban --sensor hdl64e --out ${WORK}/x --rate 20)
expect_failure(${SIM} "--rate" --scene urban --sensor hdl64e --post http://127.0.0.1:9 --rate -1)
expect_failure(${SIM} "only http://" --scene urban --sensor hdl64e --post ftp://127.0.0.1:9 --scans 1)
expect_failure(${SIM} "unknown sensor" --scene urban --sensor hdl16 --out ${WORK}/x)
expect_failure(${SIM} "cannot open the scene file" --scene ${WORK}/none.json --sensor hdl64e --out ${WORK}/x)
expect_failure(${SIM} "--scans" --scene urban --sensor hdl64e --out ${WORK}/x --scans 0)
expect_failure(${SIM} "runs off the end of the path" --scene urban --sensor hdl64e --out ${WORK}/x --scans 100000)

foreach(sensor hdl64e hdl32e os1-64 os-128)
  set(seq ${WORK}/${sensor})
  execute_process(COMMAND ${SIM} --scene urban --sensor ${sensor} --scans 3 --out ${seq} --quiet
                  RESULT_VARIABLE rc ERROR_VARIABLE err)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "terragrid-sim --sensor ${sensor} failed: ${err}")
  endif()
  foreach(f velodyne/000002.bin labels/000002.label poses.txt calib.txt times.txt terrain_gt.bin scene.json)
    if(NOT EXISTS ${seq}/${f})
      message(FATAL_ERROR "terragrid-sim --sensor ${sensor}: ${f} was not written")
    endif()
  endforeach()
  execute_process(COMMAND ${EVAL} --sequence ${seq} --config ${SOURCE}/config/${sensor}.json
                          --terrain-gt ${seq}/terrain_gt.bin --json
                  RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "terragrid-eval on the ${sensor} drive failed: ${err}")
  endif()
  foreach(key terrain_rmse_m terrain_mae_m terrain_p95_m terrain_coverage terrain_by_band)
    string(JSON value ERROR_VARIABLE missing GET "${out}" ${key})
    if(missing)
      message(FATAL_ERROR "terragrid-eval --terrain-gt --json: no '${key}'")
    endif()
  endforeach()
  string(JSON bands LENGTH "${out}" terrain_by_band)
  string(JSON f1 GET "${out}" f1)
  string(JSON evaluated LENGTH "${out}" evaluated)
  string(JSON rmse GET "${out}" terrain_rmse_m)
  if(NOT bands EQUAL 4 OR NOT evaluated EQUAL 3)
    message(FATAL_ERROR "${sensor}: expected 4 distance bands and 3 scored scans, got ${bands} and ${evaluated}")
  endif()
  # Three scans of a street are enough for the segmenter to get most points right; a broken
  # pose conversion or label layout would not be.
  if(f1 LESS 0.9 OR rmse GREATER 1.0)
    message(FATAL_ERROR "${sensor}: F1 ${f1}, terrain RMSE ${rmse} m: the simulated drive does not read back sensibly")
  endif()
  message(STATUS "${sensor}: F1 ${f1}, terrain RMSE ${rmse} m")
endforeach()

expect_failure(${EVAL} "cannot open the terrain raster" --sequence ${WORK}/hdl64e --terrain-gt ${WORK}/none.bin)
expect_failure(${EVAL} "--terrain-min-confidence" --sequence ${WORK}/hdl64e --terrain-gt ${WORK}/hdl64e/terrain_gt.bin
               --terrain-min-confidence 1.5)
file(WRITE ${WORK}/bad_gt.bin "not a header\n")
expect_failure(${EVAL} "not a JSON header" --sequence ${WORK}/hdl64e --terrain-gt ${WORK}/bad_gt.bin)
file(REMOVE_RECURSE ${WORK})
