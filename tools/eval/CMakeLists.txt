add_executable(terragrid-eval main.cpp)
target_link_libraries(terragrid-eval PRIVATE terragrid_core nlohmann_json::nlohmann_json)
