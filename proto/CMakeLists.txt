# astrocal::proto — generated C++ for the service contract (protoc + grpc_cpp_plugin).
set(ASTROCAL_PROTO ${CMAKE_CURRENT_SOURCE_DIR}/astrocal/v1/calibration.proto)
set(ASTROCAL_PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${ASTROCAL_PROTO_OUT})
set(ASTROCAL_PROTO_SRCS
  ${ASTROCAL_PROTO_OUT}/astrocal/v1/calibration.pb.cc ${ASTROCAL_PROTO_OUT}/astrocal/v1/calibration.pb.h
  ${ASTROCAL_PROTO_OUT}/astrocal/v1/calibration.grpc.pb.cc ${ASTROCAL_PROTO_OUT}/astrocal/v1/calibration.grpc.pb.h)
add_custom_command(
  OUTPUT ${ASTROCAL_PROTO_SRCS}
  COMMAND protobuf::protoc --proto_path=${CMAKE_CURRENT_SOURCE_DIR} --cpp_out=${ASTROCAL_PROTO_OUT}
          --grpc_out=${ASTROCAL_PROTO_OUT} --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>
          ${ASTROCAL_PROTO}
  DEPENDS ${ASTROCAL_PROTO}
  COMMENT "Generating C++ from calibration.proto")
add_library(astrocal_proto STATIC ${ASTROCAL_PROTO_SRCS})
add_library(astrocal::proto ALIAS astrocal_proto)
target_include_directories(astrocal_proto SYSTEM PUBLIC ${ASTROCAL_PROTO_OUT})
target_link_libraries(astrocal_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
