# The `astrocal` command line (CLI11). Its commands live in a library so tests can use the same adapters.
find_package(OpenSSL REQUIRED)  # to read and check the TLS files of --ca, --cert and --key (tls_files.cpp)
add_library(astrocal_cli_lib STATIC src/solve_command.cpp src/simulate_command.cpp src/sim_args.cpp src/line_command.cpp src/adaptive_command.cpp
            src/server_commands.cpp src/type_command.cpp src/session_key.cpp src/grpc_client.cpp src/watch_command.cpp
            src/report_command.cpp src/calibration_text.cpp src/tls_files.cpp src/acceptance_options.cpp)
target_include_directories(astrocal_cli_lib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(astrocal_cli_lib PUBLIC astrocal::core astrocal::format astrocal::sim astrocal::report astrocal::proto
                      astrocal::adapter gRPC::grpc++ CLI11::CLI11 fmt::fmt OpenSSL::Crypto Threads::Threads)
astrocal_set_warnings(astrocal_cli_lib)
# Precompiled headers (src/pch.h), the command line's own.
astrocal_precompile_headers(astrocal_cli_lib PRIVATE src/pch.h)

add_executable(astrocal src/main.cpp)
target_link_libraries(astrocal PRIVATE astrocal_cli_lib astrocal_build_info)
astrocal_set_warnings(astrocal)
astrocal_precompile_headers(astrocal REUSE_FROM astrocal_cli_lib)
install(TARGETS astrocal RUNTIME DESTINATION bin)
