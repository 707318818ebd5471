# Command-line programs over the core (each a thin main()).
foreach(tool_dir IN ITEMS eval sim)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${tool_dir}/CMakeLists.txt)
    add_subdirectory(${tool_dir})
  endif()
endforeach()
