find_package(GTest REQUIRED)
include(GoogleTest)
# Each suite lives in its own folder with its own CMakeLists.txt.
foreach(suite IN ITEMS core store server e2e browser sim)
  if(suite STREQUAL "server" AND NOT TARGET terragrid-server)
    continue()  # built with TERRAGRID_BUILD_SERVER=OFF
  endif()
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${suite}/CMakeLists.txt)
    add_subdirectory(${suite})
  endif()
endforeach()
