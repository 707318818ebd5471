find_package(benchmark REQUIRED)
add_executable(bench_segmentation bench_segmentation.cpp)
target_link_libraries(bench_segmentation PRIVATE terragrid_core benchmark::benchmark)
target_compile_definitions(bench_segmentation PRIVATE
  TERRAGRID_SHARED_DIR="${TERRAGRID_SHARED_DIR}" TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")
# The spiral wavefront and the thread pool's hand-off on their own (internal parts of the core).
add_executable(bench_threading bench_threading.cpp)
target_link_libraries(bench_threading PRIVATE terragrid_core benchmark::benchmark)
target_include_directories(bench_threading PRIVATE ${CMAKE_SOURCE_DIR}/core/src)
