add_executable(terragrid-sim main.cpp)
target_link_libraries(terragrid-sim PRIVATE terragrid_sim terragrid_core nlohmann_json::nlohmann_json)
target_compile_definitions(terragrid-sim PRIVATE TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")

# How exact the terrain hits are on the shipped drives (the figures of docs/benchmarks.md, Simulator).
add_executable(terragrid-sim-exactness exactness.cpp)
target_link_libraries(terragrid-sim-exactness PRIVATE terragrid_sim terragrid_core)
target_compile_definitions(terragrid-sim-exactness PRIVATE
                           TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")
