cmake_minimum_required(VERSION 3.22)
# C is enabled on purpose: PCL's CMake config pulls in VTK, whose VTK::mpi target needs MPI's C
# target (ARCHITECTURE, known traps).
project(terragrid VERSION 0.1.0 LANGUAGES C CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

set(TERRAGRID_SANITIZE "" CACHE STRING "Sanitizer to build with: address, undefined, thread or empty")
option(TERRAGRID_BUILD_TESTS "Build the GoogleTest suites" ON)
option(TERRAGRID_BUILD_BENCHMARKS "Build the Google Benchmark programs" ON)
option(TERRAGRID_BUILD_SERVER "Build terragrid-server (OctoMap, OpenCV, PCL, cpp-httplib)" ON)

add_compile_options(-Wall -Wextra -Werror)
if(TERRAGRID_SANITIZE)
  # -g1: the line tables a sanitizer report's stack needs; full -g doubles the compile time of
  # the template-heavy files (nlohmann, Eigen, httplib) without adding to a report.
  add_compile_options(-fsanitize=${TERRAGRID_SANITIZE} -fno-omit-frame-pointer -g1)
  # GCC's -Wmaybe-uninitialized misfires under the sanitizers' instrumentation (e.g. on an
  # std::optional assigned std::nullopt); the plain build keeps the warning as an error.
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    add_compile_options(-Wno-maybe-uninitialized)
  endif()
  add_link_options(-fsanitize=${TERRAGRID_SANITIZE})
endif()

find_package(Threads REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.9 REQUIRED)

# Where tests find the shared KITTI scans and the project's config files.
set(TERRAGRID_SHARED_DIR "${CMAKE_SOURCE_DIR}/../shared" CACHE PATH "The shared/ folder beside the repository")
set(TERRAGRID_SOURCE_DIR "${CMAKE_SOURCE_DIR}")

add_subdirectory(core)
if(EXISTS ${CMAKE_SOURCE_DIR}/store/CMakeLists.txt)
  add_subdirectory(store)
endif()
if(EXISTS ${CMAKE_SOURCE_DIR}/sim/CMakeLists.txt)
  add_subdirectory(sim)
endif()
add_subdirectory(tools)
if(TERRAGRID_BUILD_SERVER AND EXISTS ${CMAKE_SOURCE_DIR}/server/CMakeLists.txt)
  add_subdirectory(server)
endif()
if(TERRAGRID_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()
if(TERRAGRID_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
