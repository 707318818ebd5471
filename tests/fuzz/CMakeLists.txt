# The fuzz targets build in a project of their own (tests/fuzz/project, with clang and
# libFuzzer, by scripts/fuzz.sh). Here only the bounded smoke run: 20 s per target on the
# committed corpus with every reproducer of issue 11; skipped (exit 77) without clang/libFuzzer.
add_test(NAME fuzz.smoke COMMAND ${CMAKE_SOURCE_DIR}/scripts/fuzz.sh --seconds 20)
set_tests_properties(fuzz.smoke PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 900
                     ENVIRONMENT "TERRAGRID_FUZZ_BUILD=${CMAKE_BINARY_DIR}/fuzz")
