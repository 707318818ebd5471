# terragrid_sim: a procedural LiDAR world with ground truth (terrain height, per-point classes).
# No I/O besides the sequence writer and the scene loader; no process-wide state.
file(GLOB TERRAGRID_SIM_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(terragrid_sim STATIC ${TERRAGRID_SIM_SOURCES})
# The height function is compiled for several instruction sets (target_clones): without FMA
# contraction they all round alike, so a scene is the same world on every CPU.
# -Wno-psabi: its 4-wide vector helpers are internal and inlined, no ABI crosses a boundary.
set_source_files_properties(src/terrain_function.cpp PROPERTIES COMPILE_OPTIONS
                            "-ffp-contract=off;-Wno-psabi")
target_include_directories(terragrid_sim PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(terragrid_sim PUBLIC terragrid_core Eigen3::Eigen
                                    PRIVATE nlohmann_json::nlohmann_json)
