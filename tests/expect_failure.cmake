# expect_failure(TOOL NEEDLE ARGS...): runs TOOL ARGS... (cmake -P scripts of the command-line
# tests) and stops the test unless it exits non-zero with NEEDLE in its stderr.
function(expect_failure tool needle)
  execute_process(COMMAND ${tool} ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(rc EQUAL 0)
    message(FATAL_ERROR "${tool} ${ARGN} should fail")
  endif()
  string(FIND "${err}" "${needle}" pos)
  if(pos EQUAL -1)
    message(FATAL_ERROR "${tool} ${ARGN}: expected '${needle}' in: ${err}")
  endif()
endfunction()
