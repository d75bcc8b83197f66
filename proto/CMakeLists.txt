# astrocal::proto — generated C++ for the service contract (protoc + grpc_cpp_plugin).
# The standard protos it builds on, from Debian's golang-github-gogo-googleapis-dev (deploy/install-deps.sh;
# packages google.api and google.rpc, nothing of Go or gogo is used): google/api/annotations.proto and http.proto
# (the REST routes, google.api.http on each RPC), google/rpc/status.proto and error_details.proto (the typed
# reasons of the service's errors, README "Errors").
find_path(ASTROCAL_GOOGLEAPIS_DIR google/rpc/status.proto
          PATHS /usr/share/gocode/src/github.com/gogo/googleapis NO_DEFAULT_PATH REQUIRED)
set(ASTROCAL_GOOGLEAPIS_PROTOS google/api/annotations.proto google/api/http.proto google/rpc/status.proto
    google/rpc/error_details.proto)
set(ASTROCAL_PROTO ${CMAKE_CURRENT_SOURCE_DIR}/astrocal/v1/calibration.proto)
set(ASTROCAL_PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${ASTROCAL_PROTO_OUT})
set(ASTROCAL_PROTO_SRCS
  ${ASTROCAL_PROTO_OUT}/astrocal/v1/calibration.pb.cc ${ASTROCAL_PROTO_OUT}/astrocal/v1/calibration.pb.h
  ${ASTROCAL_PROTO_OUT}/astrocal/v1/calibration.grpc.pb.cc ${ASTROCAL_PROTO_OUT}/astrocal/v1/calibration.grpc.pb.h)
add_custom_command(
  OUTPUT ${ASTROCAL_PROTO_SRCS}
  COMMAND protobuf::protoc --proto_path=${CMAKE_CURRENT_SOURCE_DIR} --proto_path=${ASTROCAL_GOOGLEAPIS_DIR}
          --cpp_out=${ASTROCAL_PROTO_OUT} --grpc_out=${ASTROCAL_PROTO_OUT}
          --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin> ${ASTROCAL_PROTO}
  DEPENDS ${ASTROCAL_PROTO}
  COMMENT "Generating C++ from calibration.proto")
set(ASTROCAL_RPC_SRCS)
set(ASTROCAL_GOOGLEAPIS_DEPENDS)
foreach(p IN LISTS ASTROCAL_GOOGLEAPIS_PROTOS)
  string(REGEX REPLACE "\\.proto$" "" stem ${p})
  list(APPEND ASTROCAL_RPC_SRCS ${ASTROCAL_PROTO_OUT}/${stem}.pb.cc ${ASTROCAL_PROTO_OUT}/${stem}.pb.h)
  list(APPEND ASTROCAL_GOOGLEAPIS_DEPENDS ${ASTROCAL_GOOGLEAPIS_DIR}/${p})
endforeach()
add_custom_command(
  OUTPUT ${ASTROCAL_RPC_SRCS}
  COMMAND protobuf::protoc --proto_path=${ASTROCAL_GOOGLEAPIS_DIR} --cpp_out=${ASTROCAL_PROTO_OUT}
          ${ASTROCAL_GOOGLEAPIS_PROTOS}
  DEPENDS ${ASTROCAL_GOOGLEAPIS_DEPENDS}
  COMMENT "Generating C++ from google/api and google/rpc")
# calibration.proto with its comments (its source info), built into the library as bytes: the server's OpenAPI
# description takes its descriptions from them (server/src/openapi.cpp).
set(ASTROCAL_PROTO_COMMENTS ${ASTROCAL_PROTO_OUT}/calibration_with_comments.pb)
set(ASTROCAL_PROTO_COMMENTS_CPP ${ASTROCAL_PROTO_OUT}/calibration_with_comments.cpp)
add_custom_command(
  OUTPUT ${ASTROCAL_PROTO_COMMENTS_CPP}
  COMMAND protobuf::protoc --proto_path=${CMAKE_CURRENT_SOURCE_DIR} --proto_path=${ASTROCAL_GOOGLEAPIS_DIR}
          --include_source_info --descriptor_set_out=${ASTROCAL_PROTO_COMMENTS} ${ASTROCAL_PROTO}
  COMMAND ${CMAKE_COMMAND} -DIN=${ASTROCAL_PROTO_COMMENTS} -DOUT=${ASTROCAL_PROTO_COMMENTS_CPP}
          -P ${PROJECT_SOURCE_DIR}/cmake/embed_descriptor.cmake
  DEPENDS ${ASTROCAL_PROTO} ${PROJECT_SOURCE_DIR}/cmake/embed_descriptor.cmake
  COMMENT "Embedding calibration.proto's comments")
# gRPC's own protos, from Debian's grpc-proto (deploy/install-deps.sh): grpc/health/v1/health.proto, compiled so
# that the health service's descriptor is in the server's pool (gRPC's health service itself has none: server
# reflection could not describe it), and grpc/reflection/v1/reflection.proto (the server answers reflection v1
# beside gRPC's v1alpha plugin, which is all Debian's gRPC 1.51 has: server/src/reflection_v1.cpp).
find_path(ASTROCAL_GRPC_PROTO_DIR grpc/reflection/v1/reflection.proto PATHS /usr/share/grpc-proto NO_DEFAULT_PATH
          REQUIRED)
set(ASTROCAL_GRPC_SRCS
  ${ASTROCAL_PROTO_OUT}/grpc/health/v1/health.pb.cc ${ASTROCAL_PROTO_OUT}/grpc/health/v1/health.pb.h
  ${ASTROCAL_PROTO_OUT}/grpc/reflection/v1/reflection.pb.cc ${ASTROCAL_PROTO_OUT}/grpc/reflection/v1/reflection.pb.h
  ${ASTROCAL_PROTO_OUT}/grpc/reflection/v1/reflection.grpc.pb.cc
  ${ASTROCAL_PROTO_OUT}/grpc/reflection/v1/reflection.grpc.pb.h)
add_custom_command(
  OUTPUT ${ASTROCAL_GRPC_SRCS}
  COMMAND protobuf::protoc --proto_path=${ASTROCAL_GRPC_PROTO_DIR} --cpp_out=${ASTROCAL_PROTO_OUT}
          grpc/health/v1/health.proto
  COMMAND protobuf::protoc --proto_path=${ASTROCAL_GRPC_PROTO_DIR} --cpp_out=${ASTROCAL_PROTO_OUT}
          --grpc_out=${ASTROCAL_PROTO_OUT} --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>
          grpc/reflection/v1/reflection.proto
  DEPENDS ${ASTROCAL_GRPC_PROTO_DIR}/grpc/health/v1/health.proto
          ${ASTROCAL_GRPC_PROTO_DIR}/grpc/reflection/v1/reflection.proto
  COMMENT "Generating C++ from grpc/health/v1 and grpc/reflection/v1"
  VERBATIM)
set_source_files_properties(${ASTROCAL_GRPC_SRCS} PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON)
add_library(astrocal_proto STATIC ${ASTROCAL_PROTO_SRCS} ${ASTROCAL_RPC_SRCS} ${ASTROCAL_PROTO_COMMENTS_CPP}
                                  ${ASTROCAL_GRPC_SRCS})
# protoc's sources each define file-local tables of the same names: never joined in a unity build.
set_source_files_properties(${ASTROCAL_PROTO_SRCS} ${ASTROCAL_RPC_SRCS} ${ASTROCAL_PROTO_COMMENTS_CPP}
                            PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON)
add_library(astrocal::proto ALIAS astrocal_proto)
target_include_directories(astrocal_proto SYSTEM PUBLIC ${ASTROCAL_PROTO_OUT})
target_link_libraries(astrocal_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)

# Python stubs for station scripts (client/examples/station.py): build/<preset>/proto/python/astrocal/v1/.
find_program(ASTROCAL_GRPC_PYTHON_PLUGIN grpc_python_plugin)
if(ASTROCAL_GRPC_PYTHON_PLUGIN)
  set(ASTROCAL_PY_OUT ${CMAKE_CURRENT_BINARY_DIR}/python)
  file(MAKE_DIRECTORY ${ASTROCAL_PY_OUT}/astrocal/v1)
  # The google.api modules the stubs import (annotations_pb2, http_pb2) beside them: Debian has no
  # python3-googleapis-common-protos, and `google` is a namespace package (python3-protobuf's google.protobuf
  # and these share it).
  file(MAKE_DIRECTORY ${ASTROCAL_PY_OUT}/google/api)
  add_custom_command(
    OUTPUT ${ASTROCAL_PY_OUT}/astrocal/v1/calibration_pb2.py ${ASTROCAL_PY_OUT}/astrocal/v1/calibration_pb2_grpc.py
           ${ASTROCAL_PY_OUT}/google/api/annotations_pb2.py ${ASTROCAL_PY_OUT}/google/api/http_pb2.py
    COMMAND protobuf::protoc --proto_path=${CMAKE_CURRENT_SOURCE_DIR} --proto_path=${ASTROCAL_GOOGLEAPIS_DIR}
            --python_out=${ASTROCAL_PY_OUT} --grpc_out=${ASTROCAL_PY_OUT}
            --plugin=protoc-gen-grpc=${ASTROCAL_GRPC_PYTHON_PLUGIN} ${ASTROCAL_PROTO}
    COMMAND protobuf::protoc --proto_path=${ASTROCAL_GOOGLEAPIS_DIR} --python_out=${ASTROCAL_PY_OUT}
            google/api/annotations.proto google/api/http.proto
    COMMAND ${CMAKE_COMMAND} -E touch ${ASTROCAL_PY_OUT}/astrocal/__init__.py ${ASTROCAL_PY_OUT}/astrocal/v1/__init__.py
    DEPENDS ${ASTROCAL_PROTO}
    COMMENT "Generating Python stubs from calibration.proto (protoc 3.21 with grpc_python_plugin)")
  add_custom_target(astrocal_python_stubs ALL DEPENDS ${ASTROCAL_PY_OUT}/astrocal/v1/calibration_pb2_grpc.py)
endif()

# The one place where proto messages and core data meet.
add_subdirectory(adapter)
