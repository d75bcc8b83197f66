# Project-wide helpers. Warnings are set per target, never globally (DESIGN habit 10).

function(astrocal_set_warnings target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic -Wshadow -Wnon-virtual-dtor
                                           -Wold-style-cast -Wcast-align -Woverloaded-virtual
                                           # GCC 12 reports std::string concatenation at -O3 as overlapping
                                           # memcpy (a false positive, GCC bug 105329).
                                           $<$<CXX_COMPILER_ID:GNU>:-Wno-restrict>)
  if(ASTROCAL_WARNINGS_AS_ERRORS)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
endfunction()

# astrocal_add_test(NAME name SOURCES a.cpp b.cpp LIBS lib1 lib2 [LABELS l] [OWN_MAIN])
# One GoogleTest executable registered with CTest; the test data folder is passed in
# ASTROCAL_TEST_DATA_DIR. OWN_MAIN: the test has its own main (for flags such as --seed).
function(astrocal_add_test)
  cmake_parse_arguments(T "OWN_MAIN" "NAME" "SOURCES;LIBS;LABELS" ${ARGN})
  add_executable(${T_NAME} ${T_SOURCES})
  target_link_libraries(${T_NAME} PRIVATE ${T_LIBS} GTest::gtest GTest::gmock)
  if(NOT T_OWN_MAIN)
    target_link_libraries(${T_NAME} PRIVATE GTest::gtest_main)
  endif()
  target_compile_definitions(${T_NAME} PRIVATE
    ASTROCAL_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/tests/data")
  astrocal_set_warnings(${T_NAME})
  include(GoogleTest)
  gtest_discover_tests(${T_NAME} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS "${T_LABELS}")
endfunction()
