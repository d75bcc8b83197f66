# astrocal::proto_adapter — proto ↔ core conversions, used by the server and the client alike.
add_library(astrocal_proto_adapter STATIC src/convert.cpp)
add_library(astrocal::proto_adapter ALIAS astrocal_proto_adapter)
target_include_directories(astrocal_proto_adapter PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(astrocal_proto_adapter PUBLIC astrocal::core astrocal::proto PRIVATE astrocal::session)
astrocal_set_warnings(astrocal_proto_adapter)
