# The documentation checked against the code: docs/configuration.md against config/default.json,
# docs/api.md against the route table of server/routes.cpp,
# the programs' --help against their argument parsers, no pointers outside the repository.
if(TARGET terragrid-server AND TARGET terragrid-eval AND TARGET terragrid-sim)
  add_test(NAME docs.consistency
           COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_docs.py
                   --source ${TERRAGRID_SOURCE_DIR} --bin ${CMAKE_BINARY_DIR}/bin)
  set_tests_properties(docs.consistency PROPERTIES TIMEOUT 120)
endif()
