find_package(benchmark REQUIRED)
add_executable(bench_segmentation bench_segmentation.cpp)
target_link_libraries(bench_segmentation PRIVATE terragrid_core benchmark::benchmark)
target_compile_definitions(bench_segmentation PRIVATE
  TERRAGRID_SHARED_DIR="${TERRAGRID_SHARED_DIR}" TERRAGRID_SOURCE_DIR="${TERRAGRID_SOURCE_DIR}")
