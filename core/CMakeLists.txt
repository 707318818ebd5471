# terragrid_core: the algorithm and the map. No HTTP, no process-wide state.
file(GLOB TERRAGRID_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(terragrid_core STATIC ${TERRAGRID_CORE_SOURCES})
target_include_directories(terragrid_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                          PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(terragrid_core PUBLIC Eigen3::Eigen Threads::Threads
                                     PRIVATE nlohmann_json::nlohmann_json)
