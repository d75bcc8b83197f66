# Google Benchmark programs. Run: build/release/bench/astrocal_bench [--benchmark_filter=...]
add_executable(astrocal_bench core_bench.cpp session_bench.cpp sim_bench.cpp job_bench.cpp type_check_bench.cpp)
target_link_libraries(astrocal_bench PRIVATE astrocal::core astrocal::format astrocal::sim astrocal_server_lib
                      benchmark::benchmark_main ZLIB::ZLIB)
target_compile_definitions(astrocal_bench PRIVATE ASTROCAL_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/tests/data")
astrocal_set_warnings(astrocal_bench)

# The load generator for astrocal-server (run it against a server you started; it stops by itself).
add_executable(astrocal_load load_generator.cpp)
target_link_libraries(astrocal_load PRIVATE astrocal::format astrocal::sim astrocal::adapter gRPC::grpc++
                      CLI11::CLI11)
astrocal_set_warnings(astrocal_load)

# SPEC §19.1: measures the reweighted MCD's small-sample factor (the table in core/src/type_check.cpp).
add_executable(astrocal_mcd_table mcd_small_sample.cpp)
target_link_libraries(astrocal_mcd_table PRIVATE astrocal::core)
astrocal_set_warnings(astrocal_mcd_table)
