# astrocal-server: the service. Its session layer, storage and gateways form a library so tests can use them in
# process.
find_package(OpenSSL REQUIRED)
# The operator's console (issue 14): one page built into the binary.
set(ASTROCAL_CONSOLE_HTML ${CMAKE_CURRENT_SOURCE_DIR}/web/console.html)
set(ASTROCAL_CONSOLE_CPP ${CMAKE_CURRENT_BINARY_DIR}/console_page.cpp)
add_custom_command(
  OUTPUT ${ASTROCAL_CONSOLE_CPP}
  COMMAND ${CMAKE_COMMAND} -DIN=${ASTROCAL_CONSOLE_HTML} -DOUT=${ASTROCAL_CONSOLE_CPP}
          -P ${CMAKE_CURRENT_SOURCE_DIR}/embed_console.cmake
  DEPENDS ${ASTROCAL_CONSOLE_HTML} ${CMAKE_CURRENT_SOURCE_DIR}/embed_console.cmake
  COMMENT "Embedding the operator's console")
set_source_files_properties(${ASTROCAL_CONSOLE_CPP} PROPERTIES COMPILE_OPTIONS "-Wno-overlength-strings")
add_library(astrocal_server_lib STATIC
  src/config.cpp src/status_map.cpp src/storage.cpp src/sqlite_support.cpp src/sqlite_files.cpp src/sqlite_schema.cpp src/sqlite_connections.cpp src/sqlite_storage.cpp src/sqlite_writer.cpp src/sqlite_health.cpp src/memory_storage.cpp
  src/calibration_document.cpp src/session_job.cpp src/strand.cpp src/session.cpp src/session_manager.cpp src/session_ingest.cpp src/session_finish.cpp src/session_reads.cpp src/type_statistics.cpp src/session_recovery.cpp src/session_ownership.cpp src/session_verdict.cpp src/session_history.cpp src/metrics.cpp
  src/grpc_service.cpp src/reflection_v1.cpp src/http_server.cpp src/rest_gateway.cpp src/rest_routes.cpp src/openapi.cpp src/rest_json.cpp src/proto_json.cpp src/json_cursor.cpp src/rest_console.cpp src/auth.cpp src/postgres_storage.cpp src/postgres_writer.cpp src/postgres_schema.cpp src/postgres_nodes.cpp
  ${ASTROCAL_CONSOLE_CPP})
# The REST bodies' reader and the packet's path through the session layer, fuzzed (AstrocalHelpers.cmake).
astrocal_fuzz_coverage(src/rest_json.cpp src/rest_routes.cpp src/proto_json.cpp src/json_cursor.cpp
                       src/session_ingest.cpp src/session_job.cpp src/session_manager.cpp)
target_include_directories(astrocal_server_lib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(astrocal_server_lib PUBLIC astrocal::core astrocal::format astrocal::report astrocal::proto
                      astrocal::adapter SQLite::SQLite3 PkgConfig::PQXX spdlog::spdlog PkgConfig::HTTPLIB gRPC::grpc++
                      OpenSSL::SSL OpenSSL::Crypto Threads::Threads simdjson::simdjson)
astrocal_set_warnings(astrocal_server_lib)
# Precompiled headers (src/pch.h), the server's own.
astrocal_precompile_headers(astrocal_server_lib PRIVATE src/pch.h)
set_source_files_properties(${ASTROCAL_CONSOLE_CPP} PROPERTIES SKIP_PRECOMPILE_HEADERS ON)

add_executable(astrocal-server src/main.cpp)
target_link_libraries(astrocal-server PRIVATE astrocal_server_lib astrocal_build_info gRPC::grpc++_reflection CLI11::CLI11)
astrocal_set_warnings(astrocal-server)
astrocal_precompile_headers(astrocal-server REUSE_FROM astrocal_server_lib)
install(TARGETS astrocal-server RUNTIME DESTINATION bin)
# The REST port's OpenAPI description, written at each build from the program itself (what GET /openapi.json
# answers): build/<preset>/openapi.json, checked by the OpenApi tests (tests/CMakeLists.txt).
# In a sanitizer build the program is the instrumented one: its leak check is off here (the test preset sets the
# sanitizers' options only for the tests), and a failed run leaves no half-written file behind.
add_custom_command(
  OUTPUT ${PROJECT_BINARY_DIR}/openapi.json
  COMMAND ${CMAKE_COMMAND} -E env ASAN_OPTIONS=detect_leaks=0 $<TARGET_FILE:astrocal-server> --openapi
          > ${PROJECT_BINARY_DIR}/openapi.json.part
  COMMAND ${CMAKE_COMMAND} -E rename ${PROJECT_BINARY_DIR}/openapi.json.part ${PROJECT_BINARY_DIR}/openapi.json
  DEPENDS astrocal-server
  COMMENT "Writing the REST port's OpenAPI description (astrocal-server --openapi)")
add_custom_target(astrocal_openapi ALL DEPENDS ${PROJECT_BINARY_DIR}/openapi.json)
