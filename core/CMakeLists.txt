# terragrid_core: the algorithm and the map. No HTTP, no process-wide state.
file(GLOB TERRAGRID_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(terragrid_core STATIC ${TERRAGRID_CORE_SOURCES})
target_include_directories(terragrid_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                          PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(terragrid_core PUBLIC Eigen3::Eigen Threads::Threads
                                     PRIVATE nlohmann_json::nlohmann_json)
# Point indexing, cell statistics, classification, patch sums, the cone's sweeps and the seen-low
# bound run on vector lanes or in tight loops, also compiled for AVX2 (target_clones; the bound
# for x86-64-v4 too, whose FMA GCC would otherwise contract into its multiply-adds):
# without FMA contraction every instruction set rounds alike, so the labels are the same on every
# CPU. -Wno-psabi: their vector helpers are internal and inlined, no ABI crosses a boundary.
set_source_files_properties(src/point_indexing.cpp src/cell_statistics.cpp
                            src/point_classification.cpp src/patch_sums.cpp src/cone_sweeps.cpp
                            src/seen_low_bound.cpp
                            PROPERTIES COMPILE_OPTIONS
                            "-ffp-contract=off;-fno-math-errno;-Wno-psabi")
# The statistics loop carries a cell's record in scalar registers: GCC's SLP vectorizer packed it
# into vector lanes and paid shuffles for every point.
set_property(SOURCE src/cell_statistics.cpp APPEND PROPERTY COMPILE_OPTIONS "-fno-tree-slp-vectorize")
# The cone's column sweeps on sixteen lanes: this file alone is built for AVX-512 (chosen at load
# time on a CPU that has it, cone_sweeps.cpp); the same floats as eight lanes or one.
# So are RayShadows::cast's look-ups of a row.
# So is point indexing's eight-lane loop (point_indexing_wide.cpp, chosen by point_indexing.cpp).
# So is the terragrid mode's fit of the touched cells, eight at a time (cell_fit_wide.cpp, chosen
# by ground_segmenter.cpp).
set_property(SOURCE src/cone_sweeps_wide.cpp src/ray_shadows_wide.cpp src/point_indexing_wide.cpp
             src/cell_fit_wide.cpp
             APPEND PROPERTY COMPILE_OPTIONS "-ffp-contract=off;-fno-math-errno;-Wno-psabi")
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
  set_property(SOURCE src/cone_sweeps_wide.cpp src/ray_shadows_wide.cpp
               src/point_indexing_wide.cpp src/cell_fit_wide.cpp APPEND PROPERTY
               COMPILE_OPTIONS "-mavx512f;-mavx512bw;-mavx512dq;-mavx512vl")
endif()

# terragrid_mapping: the map behind the server (TerrainMapper, ObstacleOctree, TileRenderer, scan
# decoding). Still no HTTP; OctoMap and OpenCV stay out of terragrid_core.
if(TERRAGRID_BUILD_SERVER)
  find_package(octomap REQUIRED)
  find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
  file(GLOB TERRAGRID_MAPPING_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/mapping/*.cpp)
  add_library(terragrid_mapping STATIC ${TERRAGRID_MAPPING_SOURCES})
  target_include_directories(terragrid_mapping PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                               SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS} ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(terragrid_mapping PUBLIC terragrid_core Threads::Threads
                                          PRIVATE ${OCTOMAP_LIBRARIES} opencv_core opencv_imgproc
                                                  opencv_imgcodecs nlohmann_json::nlohmann_json)
  # libdeflate only in png_encode.cpp and png_chunks.cpp (our PNG writer's IDAT, every chunk's CRC).
  find_package(PkgConfig REQUIRED)
  pkg_check_modules(LIBDEFLATE REQUIRED IMPORTED_TARGET libdeflate)
  target_link_libraries(terragrid_mapping PRIVATE PkgConfig::LIBDEFLATE)
  # PROJ only in geo_anchor.cpp (map.geo: the map frame on the Earth).
  find_package(PROJ CONFIG REQUIRED)
  target_link_libraries(terragrid_mapping PRIVATE PROJ::proj)
endif()
