// The one place where the project's Status meets gRPC and HTTP (DESIGN habit 3: failures are real status
// codes, mapped faithfully, each with a message that says what happened and what to do).
#pragma once

#include <grpcpp/grpcpp.h>

#include <string>

#include "astrocal/core/status.h"

namespace astrocal::server {

// The domain of the service's ErrorInfo (google.rpc.ErrorInfo.domain).
inline constexpr const char* kErrorDomain = "astrocal.v1";

// kOk → OK, kInvalidArgument → INVALID_ARGUMENT, kFailedPrecondition → FAILED_PRECONDITION, kNotConverged →
// ABORTED, kNotFound → NOT_FOUND, kAlreadyExists → ALREADY_EXISTS, kResourceExhausted → RESOURCE_EXHAUSTED,
// kUnavailable → UNAVAILABLE, kInternal → INTERNAL. A status without a message gets one. A status with a
// reason or a retry hint carries them as google.rpc.Status details: an ErrorInfo {reason, domain
// "astrocal.v1"}, a RetryInfo {retry_delay} and, for a status with a field, a BadRequest {field_violations:
// [{field, description: the message}]}.
grpc::Status ToGrpc(const Status& status);
// 200, 400, 412, 422, 404, 409, 413, 503, 500 in the same order.
int HttpStatus(StatusCode code);
// The gRPC name of a code ("INVALID_ARGUMENT"), for REST bodies and metrics.
const char* GrpcCodeName(StatusCode code);
const char* GrpcCodeName(grpc::StatusCode code);
// The gRPC name in the last error body this thread rendered (ErrorBody), taken (and forgotten): the REST port
// counts each error answer by the code its body names, where the response leaves (http_server.cpp).
std::string TakeErrorBodyCode();
// The REST error body, Google's JSON error format (AIP-193): {"error": {"code": <HTTP status>, "status":
// "<gRPC name>", "message": "…", "details": [google.rpc.ErrorInfo, google.rpc.RetryInfo as the Protobuf JSON
// mapping has them]}}, and "reason" and "retry_after_s" beside them when the status has them: always valid
// JSON (invalid UTF-8 in the message replaced).
// http_status: the answer's, when it is not HttpStatus(status.code()) (a moment's refusal over the budget of
// bodies is 503 with RESOURCE_EXHAUSTED), so that `code` is always the status line's.
std::string ErrorBody(const Status& status, int http_status = 0);
// The value of a Retry-After header for the status (whole seconds, rounded up), or "" without a hint.
std::string RetryAfterHeader(const Status& status);
std::string ErrorBody(int http_status, const std::string& code_name, const std::string& message);

}  // namespace astrocal::server
