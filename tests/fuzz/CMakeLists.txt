# Fuzz targets (issue 12, item 7): each a LLVMFuzzerTestOneInput over one edge where a station's bytes enter
# astrocal — the session file reader, the REST request bodies, the ingest of a packet. Built two ways:
#   ASTROCAL_BUILD_FUZZERS=ON (clang, preset fuzz: every library with coverage) or ASTROCAL_FUZZ_COVERAGE=ON (the
#   asan preset: the edges' sources with coverage, the libraries its tests use): fuzz_<target>, the libFuzzer
#   binaries deploy/fuzz.sh runs;
#   ASTROCAL_BUILD_TESTS=ON (every other preset): fuzz_<target>_replay, the same target fed each file of its
#   corpus once, as the CTest test fuzz_<target>_corpus — so every ctest run checks the regression inputs.
set(ASTROCAL_FUZZ_TARGETS fuzz_session_file fuzz_rest_json fuzz_ingest)

if(NOT TARGET astrocal_test_support)  # a build without the test suites (the fuzz preset)
  add_library(astrocal_test_support STATIC ../support/synthetic_session.cpp)
  target_include_directories(astrocal_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/../support)
  target_link_libraries(astrocal_test_support PUBLIC astrocal::core astrocal::format)
  astrocal_set_warnings(astrocal_test_support)
endif()

# The fuzz unit (fuzz_session.h), shared by the targets and the seed generator.
add_library(astrocal_fuzz_support STATIC fuzz_session.cpp)
target_include_directories(astrocal_fuzz_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(astrocal_fuzz_support PUBLIC astrocal_test_support astrocal::adapter)
astrocal_set_warnings(astrocal_fuzz_support)

set(fuzz_session_file_LIBS astrocal::format)
set(fuzz_rest_json_LIBS astrocal_server_lib)
set(fuzz_ingest_LIBS astrocal_server_lib)

foreach(target IN LISTS ASTROCAL_FUZZ_TARGETS)
  if(ASTROCAL_BUILD_FUZZERS OR ASTROCAL_FUZZ_COVERAGE)
    add_executable(${target} ${target}.cpp)
    target_link_libraries(${target} PRIVATE ${${target}_LIBS} astrocal_fuzz_support)
    target_link_options(${target} PRIVATE -fsanitize=fuzzer)
    astrocal_set_warnings(${target})
  endif()
  if(ASTROCAL_BUILD_TESTS)
    add_executable(${target}_replay ${target}.cpp replay_main.cpp)
    target_link_libraries(${target}_replay PRIVATE ${${target}_LIBS} astrocal_fuzz_support)
    astrocal_set_warnings(${target}_replay)
    add_test(NAME ${target}_corpus COMMAND ${target}_replay ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${target})
    set_tests_properties(${target}_corpus PROPERTIES LABELS fuzz TIMEOUT 120)
  endif()
endforeach()

# The seed corpora's generator, run by hand (make_corpus.cpp says when).
add_executable(fuzz_make_corpus EXCLUDE_FROM_ALL make_corpus.cpp)
target_link_libraries(fuzz_make_corpus PRIVATE astrocal_fuzz_support)
astrocal_set_warnings(fuzz_make_corpus)
