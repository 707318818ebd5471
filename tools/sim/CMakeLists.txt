# drive_stream.cpp: --post, the drive streamed into servers through bench/raw_http_client.hpp,
# the probed tiles decoded with OpenCV.
find_package(OpenCV REQUIRED COMPONENTS core imgcodecs)
add_executable(terragrid-sim main.cpp drive_stream.cpp)
target_include_directories(terragrid-sim PRIVATE ${CMAKE_SOURCE_DIR}/bench
                                         SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(terragrid-sim PRIVATE terragrid_sim terragrid_core nlohmann_json::nlohmann_json
                                    ${OpenCV_LIBS} Threads::Threads)
target_compile_definitions(terragrid-sim PRIVATE TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")

# How exact the terrain hits are on the shipped drives (the figures of docs/benchmarks.md, Simulator).
add_executable(terragrid-sim-exactness exactness.cpp)
target_link_libraries(terragrid-sim-exactness PRIVATE terragrid_sim terragrid_core)
target_compile_definitions(terragrid-sim-exactness PRIVATE
                           TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")
