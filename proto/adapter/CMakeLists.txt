# astrocal::adapter — proto ↔ core conversions, used by the server and the client alike.
add_library(astrocal_adapter STATIC src/convert.cpp src/document_json.cpp src/packets.cpp src/status_details.cpp src/grpc_runtime.cpp)
add_library(astrocal::adapter ALIAS astrocal_adapter)
astrocal_fuzz_coverage(src/convert.cpp src/packets.cpp)  # the edge's conversions, fuzzed (AstrocalHelpers.cmake)
target_include_directories(astrocal_adapter PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(astrocal_adapter PUBLIC astrocal::core astrocal::proto nlohmann_json::nlohmann_json PRIVATE absl::synchronization fmt::fmt)
astrocal_set_warnings(astrocal_adapter)
