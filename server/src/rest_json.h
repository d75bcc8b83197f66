// A REST body → its Protobuf message: what every POST route parses, apart from the HTTP layer (so that it can
// be fuzzed alone: tests/fuzz/). The proto3 JSON mapping (proto field names or their json_name), read by
// proto_json.h in one pass and about the message's own size in memory; unknown fields and a key given twice
// are errors.
#pragma once

#include <google/protobuf/message.h>

#include <string_view>

#include "astrocal/core/status.h"

namespace astrocal::server {

// The offset of the first byte that is not part of valid UTF-8, or npos.
size_t FirstInvalidUtf8(std::string_view text);

// Parses `body` (UTF-8 JSON; empty: every field at its default) into `message`. INVALID_ARGUMENT naming the
// byte that is not UTF-8, or where the body is not the message and why ($.epochs[3].stars[0].b[1]: …).
Status ParseRequestBody(std::string_view body, google::protobuf::Message* message);

}  // namespace astrocal::server
