# The fuzz targets, a project of their own (scripts/fuzz.sh configures it into build-fuzz/ with
# clang): libFuzzer + ASan + UBSan, and only the sources each parser needs, so that the fuzz
# build needs none of PCL, OpenCV or OctoMap (Eigen, nlohmann-json and cpp-httplib only).
cmake_minimum_required(VERSION 3.22)
project(terragrid_fuzz LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.9 REQUIRED)
find_package(Threads REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)

get_filename_component(ROOT ${CMAKE_CURRENT_SOURCE_DIR}/../../.. ABSOLUTE)
set(FUZZ_DIR ${ROOT}/tests/fuzz)
# Warnings as in the main build, but not errors: the gcc build is the gate, and a clang-only
# warning must not hide the fuzz run.
add_compile_options(-Wall -Wextra -g -O1 -fno-omit-frame-pointer
                    -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all)
add_link_options(-fsanitize=fuzzer,address,undefined)

# The parsers' sources (no HTTP, no OctoMap/OpenCV/PCL) as one instrumented static library.
add_library(fuzz_parsers STATIC ${ROOT}/core/src/pose.cpp ${ROOT}/core/src/mapping/scan_decoder.cpp
                                ${ROOT}/core/src/mapping/pcd_reader.cpp
                                ${ROOT}/core/src/mapping/lzf.cpp
                                ${ROOT}/core/src/mapping/pose_history.cpp)
target_include_directories(fuzz_parsers PUBLIC ${ROOT}/core/include)
target_link_libraries(fuzz_parsers PUBLIC Eigen3::Eigen nlohmann_json::nlohmann_json
                                          Threads::Threads)

function(fuzz_target name lib)
  add_executable(fuzz_${name} ${FUZZ_DIR}/fuzz_${name}.cpp ${ARGN})
  target_include_directories(fuzz_${name} PRIVATE ${ROOT}/server ${FUZZ_DIR})
  target_link_libraries(fuzz_${name} PRIVATE ${lib})
endfunction()

fuzz_target(raw_scan fuzz_parsers)
fuzz_target(pcd fuzz_parsers)
fuzz_target(pose_query fuzz_parsers)
fuzz_target(pose_json fuzz_parsers ${ROOT}/server/pose_json.cpp)
fuzz_target(route_params fuzz_parsers ${ROOT}/server/http_util.cpp)
target_link_libraries(fuzz_route_params PRIVATE PkgConfig::HTTPLIB)
# A stored obstacle region's bytes (OctoMap's key header only: no OctoMap library is linked).
fuzz_target(ot_leaf fuzz_parsers ${ROOT}/core/src/mapping/ot_leaf_reader.cpp)
target_include_directories(fuzz_ot_leaf PRIVATE ${ROOT}/core/src)

# The segmenter: the whole core (globbed, so that split or added files need no list). The
# segmentation kernels use vector builtins (__builtin_shufflevector, __builtin_convertvector)
# that GCC 12 and clang share; the check stays so that a compiler without them says so (fuzz.sh
# prints the reason) instead of failing the whole fuzz build.
include(CheckCXXSourceCompiles)
check_cxx_source_compiles("
typedef float F __attribute__((vector_size(16)));
typedef double D __attribute__((vector_size(32)));
int main() { F a = {1, 2, 3, 4}; F b = __builtin_shufflevector(a, a, 0, 4, 1, 5);
  D d = __builtin_convertvector(b, D); return d[0] > 0 ? 0 : 1; }"
  TERRAGRID_HAS_SHUFFLEVECTOR)
if(TERRAGRID_HAS_SHUFFLEVECTOR)
  file(GLOB CORE_SOURCES CONFIGURE_DEPENDS ${ROOT}/core/src/*.cpp)
  add_library(fuzz_core STATIC ${CORE_SOURCES})
  target_include_directories(fuzz_core PUBLIC ${ROOT}/core/include PRIVATE ${ROOT}/core/src)
  target_link_libraries(fuzz_core PUBLIC Eigen3::Eigen nlohmann_json::nlohmann_json
                                         Threads::Threads)
  fuzz_target(segmenter fuzz_core)
else()
  message(STATUS "fuzz_segmenter not built: the core's segmentation kernels need "
                 "__builtin_shufflevector/__builtin_convertvector, which "
                 "${CMAKE_CXX_COMPILER_ID} lacks")
endif()
