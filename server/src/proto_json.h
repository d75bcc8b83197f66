// The proto3 JSON mapping read by the message's descriptor (issue 23): what the REST bodies are parsed with
// instead of protobuf's JsonStringToMessage, which allocated 315 MB at its peak for a 16 MB ingest body of
// short numbers (tests/server/rest_json_test.cpp measures both) and took a key given twice (the last one
// won).
//
// One pass over the text, straight into the message through reflection: nothing is allocated but the message
// itself (each repeated number field reserved once, at its element count) and the strings it holds. What it
// takes is what protobuf 3.21 takes, with the same message, except where protobuf goes beyond RFC 8259 JSON
// or the mapping (single quotes, unquoted keys, trailing commas, unknown escapes, control characters in
// strings, \f and \v as space, leading zeros, a lone value for a repeated field, null inside an array or as a
// map's value, "true" for a bool, a number in a string for an enum, whitespace or hexadecimal in a number's
// string): those are refused, and so is a key given twice. tests/server/rest_json_test.cpp and tests/fuzz/
// fuzz_rest_json.cpp hold it to protobuf's parser.
#pragma once

#include <google/protobuf/message.h>

#include <string_view>

#include "astrocal/core/status.h"

namespace astrocal::server {

struct ProtoJsonOptions {
  int max_depth = 64;  // objects and arrays inside one another, the outer object included (protobuf: 100)
};

// Reads `json`, valid UTF-8 (the caller checks it: FirstInvalidUtf8), into `message`, cleared first: one JSON
// object, its keys the fields' proto names or their json_name (lowerCamelCase), each field at most once; null
// is the field's default (absent). Numbers: int32/int64/uint32/uint64 (and the sint, fixed kinds) as JSON
// numbers that are whole (1e2 too) or as strings of decimal digits, range-checked; double/float as numbers,
// as "NaN", "Infinity", "-Infinity" or as a JSON number in a string; enums by name or number; bytes as base64
// (either alphabet, padded or not). INVALID_ARGUMENT naming where ($.epochs[3].stars[0].b[1], the byte for a
// syntax error) and what is wrong, without the caller's prefix.
Status ReadProtoJson(std::string_view json, google::protobuf::Message* message,
                     const ProtoJsonOptions& options = {});

}  // namespace astrocal::server
