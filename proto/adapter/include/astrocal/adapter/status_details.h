// What a client reads of a server's refusal beyond its code and words: the typed reason
// (google.rpc.ErrorInfo.reason in the status details, e.g. "HELD_ELSEWHERE", "STORAGE_UNAVAILABLE"; the
// server's reasons are listed in server/src/reasons.h) and the retry hint (google.rpc.RetryInfo). Used by the
// command line and the tests alike.
#pragma once

#include <string>

namespace astrocal::adapter {

// The reason, or "" when the status has none (a transport failure has none).
std::string ReasonOf(const std::string& grpc_error_details);
// The retry hint in seconds, or 0 without one.
double RetryAfterOf(const std::string& grpc_error_details);

}  // namespace astrocal::adapter
