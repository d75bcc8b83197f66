# astrocal::format — the session interchange file of SPEC §12; the one place the format is read and written,
# used by the client and the server alike (a calibration's JSON is its proto's: proto/adapter/document_json.h).
# A simulated session becomes a session file here too (simulated_session.h), hence astrocal::sim.
add_library(astrocal_format src/session_reader.cpp src/repeated_keys.cpp src/session_writer.cpp
            src/simulated_session.cpp)
add_library(astrocal::format ALIAS astrocal_format)
astrocal_fuzz_coverage(src/session_reader.cpp src/repeated_keys.cpp)  # the reader, fuzzed (AstrocalHelpers.cmake)
target_include_directories(astrocal_format PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(astrocal_format PUBLIC astrocal::core astrocal::sim nlohmann_json::nlohmann_json
                      PRIVATE simdjson::simdjson ZLIB::ZLIB fmt::fmt)
astrocal_set_warnings(astrocal_format)
