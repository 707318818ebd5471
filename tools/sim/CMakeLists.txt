add_executable(terragrid-sim main.cpp)
target_link_libraries(terragrid-sim PRIVATE terragrid_sim terragrid_core nlohmann_json::nlohmann_json)
target_compile_definitions(terragrid-sim PRIVATE TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")
