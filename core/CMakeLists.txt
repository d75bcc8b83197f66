# astrocal::core — the math of SPEC.md. Links Eigen, Ceres and ERFA only: no files, no protobuf, no clocks.
add_library(astrocal_core
  src/status.cpp
  src/so3.cpp
  src/gyro.cpp
  src/star_attitude.cpp
  src/increment.cpp
  src/condition.cpp
  src/estimator.cpp
  src/estimators.cpp
  src/rotation_manifold.cpp
  src/factors.cpp
  src/cramer_rao.cpp
  src/systematic_budget.cpp
  src/hand_eye.cpp
  src/estimator_weighted.cpp
  src/estimator_batch.cpp
  src/model_check.cpp
  src/planner.cpp
  src/calibration.cpp
  src/validation.cpp
  src/utc.cpp
  src/stream_order.cpp
  src/verdict.cpp
  src/version_change.cpp
  src/type_check.cpp
  src/control_chart.cpp)
add_library(astrocal::core ALIAS astrocal_core)
# The packet's and the header's checks, with libFuzzer's coverage in the asan preset (AstrocalHelpers.cmake).
astrocal_fuzz_coverage(src/validation.cpp src/calibration.cpp src/stream_order.cpp src/utc.cpp)
configure_file(version.h.in ${CMAKE_CURRENT_BINARY_DIR}/include/astrocal/core/version.h @ONLY)
# What was built (astrocal/core/build_info.h): made again at every build, linked by the two programs only.
set(ASTROCAL_BUILD_INFO_CPP ${CMAKE_CURRENT_BINARY_DIR}/build_info.cpp)
add_custom_target(astrocal_build_info_source
  COMMAND ${CMAKE_COMMAND} -DSRC=${PROJECT_SOURCE_DIR} -DOUT=${ASTROCAL_BUILD_INFO_CPP}
          -P ${PROJECT_SOURCE_DIR}/cmake/build_info.cmake
  BYPRODUCTS ${ASTROCAL_BUILD_INFO_CPP}
  COMMENT "astrocal: the commit and date of this build"
  VERBATIM)
add_library(astrocal_build_info STATIC ${ASTROCAL_BUILD_INFO_CPP})
add_dependencies(astrocal_build_info astrocal_build_info_source)
target_include_directories(astrocal_build_info PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                                      ${CMAKE_CURRENT_BINARY_DIR}/include)
target_include_directories(astrocal_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                                ${CMAKE_CURRENT_BINARY_DIR}/include)
target_link_libraries(astrocal_core PUBLIC Eigen3::Eigen Ceres::ceres PRIVATE PkgConfig::ERFA)
# The gyro integrator vectorises its per-sample sums with `#pragma omp simd` (no OpenMP runtime).
set_source_files_properties(src/gyro.cpp PROPERTIES COMPILE_OPTIONS "-fopenmp-simd")
astrocal_set_warnings(astrocal_core)

# The station simulator and the session file format: libraries of their own beside the math, each with its own
# dependency rule (sim: core only; format: core and sim, and the files it reads and writes).
add_subdirectory(sim)
add_subdirectory(format)
add_subdirectory(report)
