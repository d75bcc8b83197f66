# Project-wide helpers. Warnings are set per target, never globally (DESIGN habit 10).

function(astrocal_set_warnings target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic -Wshadow -Wnon-virtual-dtor
                                           -Wold-style-cast -Wcast-align -Woverloaded-virtual
                                           # GCC 12 reports std::string concatenation at -O3 as overlapping
                                           # memcpy or out of bounds (false positives, GCC bugs 105329 and
                                           # 105651), more often where a unity build inlines more; the
                                           # sanitizer pass checks the real bounds.
                                           $<$<CXX_COMPILER_ID:GNU>:-Wno-restrict -Wno-array-bounds
                                           -Wno-stringop-overflow>)
  if(ASTROCAL_WARNINGS_AS_ERRORS)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
endfunction()

# astrocal_precompile_headers(target PRIVATE header… | REUSE_FROM donor): target_precompile_headers, and a
# precompiled header GCC cannot use is an error (-Winvalid-pch), never a silent full parse (clang refuses one).
function(astrocal_precompile_headers target)
  target_precompile_headers(${target} ${ARGN})
  target_compile_options(${target} PRIVATE $<$<CXX_COMPILER_ID:GNU>:-Winvalid-pch>)
endfunction()

# A test target that reuses a precompiled header (astrocal_add_test's PCH, below).
function(astrocal_use_test_pch target donor)
  astrocal_precompile_headers(${target} REUSE_FROM ${donor})
  target_compile_options(${target} PRIVATE $<$<CXX_COMPILER_ID:GNU>:-Wno-array-bounds -Wno-stringop-overflow>)
endfunction()

# astrocal_add_test(NAME name SOURCES a.cpp b.cpp LIBS lib1 lib2 [LABELS l] [OWN_MAIN] [PCH core|service])
# One GoogleTest executable registered with CTest; the test data folder is passed in
# ASTROCAL_TEST_DATA_DIR. OWN_MAIN: the test has its own main (for flags such as --seed). PCH: reuse the
# precompiled headers of target astrocal_test_pch_<PCH> (tests/CMakeLists.txt); a precompiled header the
# compiler cannot use is an error (-Winvalid-pch), never a silent full parse. -DCMAKE_DISABLE_PRECOMPILE_HEADERS=ON
# turns them off (for clang-tidy and other tools that read compile_commands.json). With the precompiled headers
# GCC 12 inlines libstdc++'s strings differently at -O3 and reports a test's `std::string(DIR) + "/file"` as out
# of bounds (-Warray-bounds, -Wstringop-overflow: the false positives of GCC bugs 105329 and 105651, like
# -Wrestrict above); the tests run under ASan, which checks the real bounds.
function(astrocal_add_test)
  cmake_parse_arguments(T "OWN_MAIN" "NAME;PCH" "SOURCES;LIBS;LABELS" ${ARGN})
  add_executable(${T_NAME} ${T_SOURCES})
  target_link_libraries(${T_NAME} PRIVATE ${T_LIBS} GTest::gtest GTest::gmock)
  if(T_PCH)
    astrocal_use_test_pch(${T_NAME} astrocal_test_pch_${T_PCH})
  endif()
  if(NOT T_OWN_MAIN)
    target_link_libraries(${T_NAME} PRIVATE GTest::gtest_main)
  endif()
  target_compile_definitions(${T_NAME} PRIVATE
    ASTROCAL_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/tests/data")
  astrocal_set_warnings(${T_NAME})
  include(GoogleTest)
  # One label per test (gtest_discover_tests passes a list of labels on as separate words): several are joined,
  # "server-fast", which `ctest -L server` and `ctest -L fast` both select (-L is a regular expression).
  list(JOIN T_LABELS "-" labels)
  gtest_discover_tests(${T_NAME} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS "${labels}")
endfunction()

# astrocal_fuzz_coverage(source…): with ASTROCAL_FUZZ_COVERAGE (the asan preset) these sources of the current
# folder's targets carry libFuzzer's coverage (what -fsanitize=fuzzer-no-link turns on, written out so that a
# precompiled header made without it is still usable), so that the libFuzzer targets are linked in the ASan tree
# from its own libraries instead of a third build of them (issue 27). They are the edges a station's bytes cross
# (the readers, the checks, the session layer's packet path), each compiled on its own, outside the unity batches;
# the math behind them is not instrumented (its tests run faster under ASan without it). The preset fuzz instruments
# every library, for long campaigns (deploy/fuzz.sh, ASTROCAL_FUZZ_PRESET=fuzz).
function(astrocal_fuzz_coverage)
  if(ASTROCAL_FUZZ_COVERAGE)
    set_source_files_properties(${ARGN} PROPERTIES
      COMPILE_OPTIONS "-fsanitize-coverage=inline-8bit-counters,indirect-calls,trace-cmp,pc-table"
      SKIP_UNITY_BUILD_INCLUSION ON)
  endif()
endfunction()
