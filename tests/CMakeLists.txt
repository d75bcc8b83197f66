add_library(astrocal_test_support STATIC support/synthetic_session.cpp)
target_include_directories(astrocal_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/support)
target_link_libraries(astrocal_test_support PUBLIC astrocal::core astrocal::format)
astrocal_set_warnings(astrocal_test_support)

# Precompiled headers, the one kind per side (CI time, .ci/run): the core-side tests' (GoogleTest, Eigen, JSON) and
# the service-side tests' (those and gRPC, the generated messages, cpp-httplib). Each donor links the least its
# users link, so that every user's macros are a superset of the donor's, which both GCC and clang require.
add_library(astrocal_test_pch_core STATIC support/pch.cpp)
target_link_libraries(astrocal_test_pch_core PRIVATE astrocal::core GTest::gtest nlohmann_json::nlohmann_json)
target_precompile_headers(astrocal_test_pch_core PRIVATE support/pch_core.h)
astrocal_set_warnings(astrocal_test_pch_core)
add_library(astrocal_test_pch_service STATIC support/pch.cpp)
target_include_directories(astrocal_test_pch_service PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support)
target_link_libraries(astrocal_test_pch_service PRIVATE astrocal::adapter gRPC::grpc++ PkgConfig::HTTPLIB fmt::fmt
                                                        GTest::gtest nlohmann_json::nlohmann_json)
target_precompile_headers(astrocal_test_pch_service PRIVATE support/pch_service.h)
astrocal_set_warnings(astrocal_test_pch_service)

# LABELS fast: the suites a developer runs after each change (README, "The fast inner loop"): the math, the
# formats, the session layer in process, the storage's conformance, the REST JSON reader and the policies.
astrocal_add_test(NAME core_test PCH core LABELS core fast
  SOURCES core/so3_test.cpp core/gyro_test.cpp core/star_attitude_test.cpp core/condition_test.cpp
          core/estimator_test.cpp core/estimators_test.cpp core/calibration_test.cpp
          core/model_check_test.cpp core/validation_test.cpp core/verdict_test.cpp core/type_check_test.cpp
          core/control_chart_test.cpp
  LIBS astrocal::core astrocal_test_support)

astrocal_add_test(NAME format_test PCH core LABELS format fast
  SOURCES format/session_file_test.cpp format/golden_test.cpp
  LIBS astrocal::format astrocal_test_support ZLIB::ZLIB)

astrocal_add_test(NAME cli_test PCH core LABELS cli fast
  SOURCES client/solve_cli_test.cpp
  LIBS astrocal::format astrocal_test_support)
target_compile_definitions(cli_test PRIVATE ASTROCAL_CLI="$<TARGET_FILE:astrocal>")
add_dependencies(cli_test astrocal)

astrocal_add_test(NAME sim_test PCH core LABELS sim
  SOURCES sim/station_test.cpp sim/accuracy_test.cpp sim/model_check_test.cpp sim/adaptive_test.cpp sim/line_test.cpp
  LIBS astrocal::sim astrocal::format astrocal_test_support)



# What the service tests share: a real astrocal-server process, small scripted sessions and their oracle.
add_library(astrocal_server_test_support STATIC support/server_process.cpp support/model_sessions.cpp
            support/service_client.cpp support/station_fixture.cpp support/test_flags.cpp
            support/postgres_cluster.cpp)
target_include_directories(astrocal_server_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/support)
target_link_libraries(astrocal_server_test_support PUBLIC astrocal_test_support astrocal::sim astrocal::format
                      astrocal::adapter gRPC::grpc++ fmt::fmt PkgConfig::PQXX PkgConfig::HTTPLIB
                      PRIVATE GTest::gtest)
astrocal_use_test_pch(astrocal_server_test_support astrocal_test_pch_service)
target_compile_definitions(astrocal_server_test_support PUBLIC ASTROCAL_SERVER="$<TARGET_FILE:astrocal-server>"
                                                                ASTROCAL_CLI="$<TARGET_FILE:astrocal>")
add_dependencies(astrocal_server_test_support astrocal-server astrocal)
astrocal_set_warnings(astrocal_server_test_support)

astrocal_add_test(NAME service_model_test PCH service LABELS server OWN_MAIN
  SOURCES server/service_model_test.cpp
  LIBS astrocal_server_test_support PkgConfig::HTTPLIB)

astrocal_add_test(NAME storage_truth_test PCH service LABELS server
  SOURCES server/storage_truth_test.cpp
  LIBS astrocal_server_test_support PkgConfig::HTTPLIB SQLite::SQLite3)

astrocal_add_test(NAME storage_test PCH service LABELS server fast
  SOURCES server/storage_conformance_test.cpp server/document_migration_test.cpp
  LIBS astrocal_server_lib astrocal_server_test_support ZLIB::ZLIB)

# When the ground moves under a running server (issue 23): files deleted or replaced, a full disk freed, damage,
# a session to repair, many opens of one key, ten thousand sessions listed.
astrocal_add_test(NAME ground_moves_test PCH service LABELS server
  SOURCES server/ground_moves_test.cpp
  LIBS astrocal_server_test_support PkgConfig::HTTPLIB SQLite::SQLite3)

astrocal_add_test(NAME crash_campaign_test PCH service LABELS server OWN_MAIN
  SOURCES server/crash_campaign_test.cpp
  LIBS astrocal_server_test_support SQLite::SQLite3)

astrocal_add_test(NAME cluster_failover_test PCH service LABELS server
  SOURCES server/cluster_failover_test.cpp server/cluster_ground_test.cpp
  LIBS astrocal_server_lib astrocal_server_test_support PkgConfig::PQXX)

astrocal_add_test(NAME session_layer_test PCH service LABELS server fast
  SOURCES server/session_layer_test.cpp server/planner_config_test.cpp server/strand_test.cpp
          server/verdict_history_test.cpp
  LIBS astrocal_server_lib astrocal_server_test_support)
target_compile_definitions(session_layer_test PRIVATE ASTROCAL_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

astrocal_add_test(NAME hostile_clients_test PCH service LABELS server
  SOURCES server/hostile_clients_test.cpp
  LIBS astrocal_server_test_support PkgConfig::HTTPLIB)

# The service's API end to end, by subject (real server processes on loopback).
astrocal_add_test(NAME server_api_test PCH service LABELS server
  SOURCES server/grpc_api_test.cpp server/rest_api_test.cpp server/resume_test.cpp
          server/model_check_api_test.cpp server/plan_api_test.cpp server/metrics_test.cpp
          server/openapi_api_test.cpp server/reflection_test.cpp
  LIBS astrocal_server_test_support astrocal::sim PkgConfig::HTTPLIB)
target_compile_definitions(server_api_test PRIVATE ASTROCAL_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                                   ASTROCAL_OPENAPI_JSON="${PROJECT_BINARY_DIR}/openapi.json")
add_dependencies(server_api_test astrocal_openapi)

# The REST bodies' JSON (issue 23): the proto3 JSON reader against protobuf's own parser, and its memory; the
# calibration's document, its one rendering and reader (issue 26).
astrocal_add_test(NAME rest_json_test PCH service LABELS server fast
  SOURCES server/rest_json_test.cpp server/rest_cookie_test.cpp server/rest_routes_test.cpp
          server/status_map_test.cpp server/openapi_test.cpp server/document_json_test.cpp
  LIBS astrocal_server_lib)
target_compile_definitions(rest_json_test PRIVATE ASTROCAL_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# The console's routes (issue 14): the watches as Server-Sent Events, the reports, the page.
astrocal_add_test(NAME console_routes_test PCH service LABELS server
  SOURCES server/console_routes_test.cpp
  LIBS astrocal_server_test_support astrocal::sim PkgConfig::HTTPLIB)

# The command line and the Python station against a live server; the report in Chromium.
astrocal_add_test(NAME client_server_test PCH service LABELS client
  SOURCES client/server_commands_test.cpp client/station_example_test.cpp client/report_test.cpp
          client/connection_test.cpp client/adaptive_cli_test.cpp client/version_test.cpp
  LIBS astrocal_server_test_support astrocal_cli_lib PkgConfig::HTTPLIB)
target_compile_definitions(client_server_test PRIVATE ASTROCAL_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                                      ASTROCAL_PY_STUBS="${PROJECT_BINARY_DIR}/proto/python")
add_dependencies(client_server_test astrocal_python_stubs)

astrocal_add_test(NAME auth_policy_test LABELS server fast
  SOURCES server/auth_policy_test.cpp
  LIBS astrocal_server_lib)

astrocal_add_test(NAME auth_e2e_test PCH service LABELS server
  SOURCES server/auth_e2e_test.cpp server/tls_test.cpp
  LIBS astrocal_server_lib astrocal_server_test_support PkgConfig::HTTPLIB)
target_compile_definitions(auth_e2e_test PRIVATE ASTROCAL_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# The report's pieces alone (issue 14): round ticks against cases worked by hand, the page of a failed session.
astrocal_add_test(NAME report_unit_test LABELS client fast
  SOURCES client/report_ticks_test.cpp
  LIBS astrocal_cli_lib)
# The report's browser test (issue 14): Chromium over the DevTools protocol, screenshots under the build folder.
target_sources(client_server_test PRIVATE client/report_chromium.cpp)
target_compile_definitions(client_server_test PRIVATE
                           ASTROCAL_TEST_OUTPUT_DIR="${PROJECT_BINARY_DIR}/test-output/report")
# The operator's console in Chromium (issue 14): a session streamed while the page is open, the session's and
# the unit's pages, the token box; screenshots under the build folder.
astrocal_add_test(NAME console_browser_test PCH service LABELS client
  SOURCES client/console_browser_test.cpp client/console_verdicts_test.cpp client/report_chromium.cpp
  LIBS astrocal_server_lib astrocal_server_test_support PkgConfig::HTTPLIB)
target_compile_definitions(console_browser_test PRIVATE
                           ASTROCAL_TEST_OUTPUT_DIR="${PROJECT_BINARY_DIR}/test-output/console")

# The .deb (issue 27, cmake/Packaging.cmake): made by cpack from this build and unpacked into a throw-away root.
# Not in a sanitizer build (its programs would be the instrumented ones; docs/ROBUSTNESS.md).
if(NOT CMAKE_CXX_FLAGS MATCHES "sanitize")
  add_test(NAME Package.TheDebUnpacksIntoAThrowAwayRootAndItsProgramsRun
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/package/deb_test.sh ${PROJECT_BINARY_DIR} ${PROJECT_VERSION})
  set_tests_properties(Package.TheDebUnpacksIntoAThrowAwayRootAndItsProgramsRun PROPERTIES LABELS client TIMEOUT 600)
endif()
# A cluster node's passfile (issue 27, deploy/cluster/node-entry.sh) against a PostgreSQL that asks for a password.
add_test(NAME Package.AClusterNodesPassfileIsOneLibpqReads
         COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/package/cluster_entry_test.sh ${PROJECT_SOURCE_DIR})
set_tests_properties(Package.AClusterNodesPassfileIsOneLibpqReads PROPERTIES LABELS server TIMEOUT 300
                     SKIP_RETURN_CODE 77)
# The REST port's OpenAPI description (issue 26), the one the build wrote (server/CMakeLists.txt), against the
# OpenAPI 3.0 schema with an independent validator (tests/tools/validate_openapi.py; deploy/install-deps.sh
# provides one). Its content against the proto and a live server: tests/server/openapi_test.cpp and
# openapi_api_test.cpp.
add_test(NAME OpenApi.TheDescriptionIsValidOpenApi
         COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/tools/validate_openapi.py ${PROJECT_BINARY_DIR}/openapi.json)
set_tests_properties(OpenApi.TheDescriptionIsValidOpenApi PROPERTIES LABELS server TIMEOUT 300)
# The golden sessions' `solve --json` keep every key and number they had before the calibration's one schema
# (issue 26): tests/data/solve_json/ against this build, by tests/tools/compare_solve_json.py.
# Bit for bit; in a sanitizer build (other optimisation: the batch estimator's iterations differ in their last
# digits, its last step by 70 %) the keys and shapes only.
set(ASTROCAL_GOLDEN_MODE "")
if(CMAKE_CXX_FLAGS MATCHES "sanitize")
  set(ASTROCAL_GOLDEN_MODE --keys-only)
endif()
add_test(NAME Document.TheGoldenSolveOutputsKeepTheirKeysAndNumbers
         COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/tools/golden_solve_test.sh $<TARGET_FILE:astrocal> ${PROJECT_SOURCE_DIR}
                 ${ASTROCAL_GOLDEN_MODE})
set_tests_properties(Document.TheGoldenSolveOutputsKeepTheirKeysAndNumbers PROPERTIES LABELS cli TIMEOUT 300)
