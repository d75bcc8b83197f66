add_library(astrocal_test_support STATIC support/synthetic_session.cpp)
target_include_directories(astrocal_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/support)
target_link_libraries(astrocal_test_support PUBLIC astrocal::core astrocal::session)
astrocal_set_warnings(astrocal_test_support)

astrocal_add_test(NAME core_test LABELS core
  SOURCES core/so3_test.cpp core/gyro_test.cpp core/star_attitude_test.cpp core/condition_test.cpp
          core/estimator_test.cpp core/estimators_test.cpp core/calibration_test.cpp
  LIBS astrocal::core astrocal_test_support)

astrocal_add_test(NAME session_test LABELS session
  SOURCES session/session_file_test.cpp session/golden_test.cpp
  LIBS astrocal::session astrocal_test_support ZLIB::ZLIB)

astrocal_add_test(NAME cli_test LABELS cli
  SOURCES client/solve_cli_test.cpp
  LIBS astrocal::session astrocal_test_support)
target_compile_definitions(cli_test PRIVATE ASTROCAL_CLI="$<TARGET_FILE:astrocal>")
add_dependencies(cli_test astrocal)

astrocal_add_test(NAME sim_test LABELS sim
  SOURCES sim/station_test.cpp sim/accuracy_test.cpp
  LIBS astrocal::sim astrocal::session astrocal_cli_lib)

astrocal_add_test(NAME server_test LABELS server
  SOURCES server/server_test.cpp
  LIBS astrocal_cli_lib astrocal::proto_adapter PkgConfig::HTTPLIB gRPC::grpc++)
target_compile_definitions(server_test PRIVATE ASTROCAL_SERVER="$<TARGET_FILE:astrocal-server>"
                                               ASTROCAL_CLI="$<TARGET_FILE:astrocal>"
                                               ASTROCAL_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                               ASTROCAL_PY_STUBS="${PROJECT_BINARY_DIR}/proto/python")
add_dependencies(server_test astrocal-server astrocal astrocal_python_stubs)
