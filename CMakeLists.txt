cmake_minimum_required(VERSION 3.25)
project(astrocal VERSION 0.3.0 LANGUAGES CXX
        DESCRIPTION "Calibration of the star unit against the IMU of strapdown astro-inertial navigation systems")

option(ASTROCAL_BUILD_TESTS "Build the GoogleTest suites" ON)
option(ASTROCAL_BUILD_BENCHMARKS "Build the Google Benchmark programs" ON)
option(ASTROCAL_WARNINGS_AS_ERRORS "Treat compiler warnings as errors" OFF)
option(ASTROCAL_BUILD_FUZZERS "Build the libFuzzer targets of tests/fuzz (clang; every library under ASan + UBSan)" OFF)
option(ASTROCAL_FUZZ_COVERAGE
       "Build the libFuzzer targets beside the tests too, the edges' sources with coverage (clang; the asan preset)" OFF)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)
include(AstrocalHelpers)

find_package(Eigen3 3.4 REQUIRED CONFIG)
find_package(Ceres REQUIRED CONFIG)
find_package(PkgConfig REQUIRED)
pkg_check_modules(ERFA REQUIRED IMPORTED_TARGET erfa)
find_package(simdjson REQUIRED CONFIG)
find_package(nlohmann_json 3.10 REQUIRED CONFIG)
find_package(ZLIB REQUIRED)
find_package(CLI11 REQUIRED CONFIG)
find_package(fmt REQUIRED CONFIG)
find_package(Threads REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_package(spdlog REQUIRED CONFIG)
find_package(SQLite3 REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)
pkg_check_modules(PQXX REQUIRED IMPORTED_TARGET libpqxx)  # PostgreSQL storage (issue 15)

if(ASTROCAL_BUILD_FUZZERS OR ASTROCAL_FUZZ_COVERAGE)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "ASTROCAL_BUILD_FUZZERS and ASTROCAL_FUZZ_COVERAGE need clang's libFuzzer: cmake --preset fuzz "
                        "or asan (clang++-14)")
  endif()
endif()
if(ASTROCAL_BUILD_FUZZERS)
  # Every library a fuzz target links is instrumented for libFuzzer's coverage and checked by ASan and UBSan;
  # the targets themselves link libFuzzer (tests/fuzz/CMakeLists.txt). Instrumented, clang does not vectorise
  # the integrator's `omp simd` loops and says so (-Wpass-failed): that is the build, not the code.
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined
                      -fno-omit-frame-pointer -Wno-pass-failed)
  add_link_options(-fsanitize=address,undefined)
endif()

# Each folder its own targets with their own dependency rule (docs/DESIGN.md): core (and inside it core/sim and
# core/format), proto (and inside it proto/adapter), server, client.
add_subdirectory(core)
add_subdirectory(proto)
add_subdirectory(server)
add_subdirectory(client)
include(Packaging)  # install rules and the .deb (cpack -G DEB)

if(ASTROCAL_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED CONFIG)
  add_subdirectory(tests)
endif()
if(ASTROCAL_BUILD_TESTS OR ASTROCAL_BUILD_FUZZERS)
  add_subdirectory(tests/fuzz)  # the fuzz targets, and their corpora replayed by CTest
endif()
if(ASTROCAL_BUILD_BENCHMARKS)
  find_package(benchmark REQUIRED CONFIG)
  add_subdirectory(bench)
endif()
