#include "status_map.h"

#include <google/protobuf/util/json_util.h>

#include <cmath>
#include <iterator>
#include <nlohmann/json.hpp>
#include <utility>

#include "google/rpc/error_details.pb.h"
#include "google/rpc/status.pb.h"

namespace astrocal::server {

namespace {

std::string MessageOf(const Status& s) {
  if (!s.message().empty()) return s.message();
  return std::string(GrpcCodeName(s.code())) +
         " without a message (a bug of astrocal-server: please report it)";
}

grpc::Status Plain(const Status& s);

}  // namespace

namespace {

// The standard error model: google.rpc.Status with an ErrorInfo (the reason, domain astrocal.v1) and a
// RetryInfo (the hint) and a BadRequest (the field that was wrong), as gRPC clients of every language read
// them; the REST body carries the same details.
google::rpc::Status RichStatus(const Status& s, const grpc::Status& plain) {
  google::rpc::Status detail;
  detail.set_code(static_cast<int>(plain.error_code()));
  detail.set_message(plain.error_message());
  if (!s.reason().empty()) {
    google::rpc::ErrorInfo info;
    info.set_reason(s.reason());
    info.set_domain(kErrorDomain);
    detail.add_details()->PackFrom(info);
  }
  if (s.retry_after_s() > 0.0) {
    google::rpc::RetryInfo retry;
    const double whole = std::floor(s.retry_after_s());
    retry.mutable_retry_delay()->set_seconds(static_cast<int64_t>(whole));
    retry.mutable_retry_delay()->set_nanos(static_cast<int32_t>((s.retry_after_s() - whole) * 1e9));
    detail.add_details()->PackFrom(retry);
  }
  if (!s.field().empty()) {
    google::rpc::BadRequest bad;
    google::rpc::BadRequest::FieldViolation* v = bad.add_field_violations();
    v->set_field(s.field());
    v->set_description(s.message());
    detail.add_details()->PackFrom(bad);
  }
  return detail;
}

}  // namespace

grpc::Status ToGrpc(const Status& s) {
  grpc::Status plain = Plain(s);
  if (s.ok() || (s.reason().empty() && s.retry_after_s() <= 0.0 && s.field().empty())) return plain;
  // In the trailer grpc-status-details-bin.
  return {plain.error_code(), plain.error_message(), RichStatus(s, plain).SerializeAsString()};
}

namespace {

grpc::Status Plain(const Status& s) {
  switch (s.code()) {
    case StatusCode::kOk:
      return grpc::Status::OK;
    case StatusCode::kInvalidArgument:
      return {grpc::StatusCode::INVALID_ARGUMENT, MessageOf(s)};
    case StatusCode::kFailedPrecondition:
      return {grpc::StatusCode::FAILED_PRECONDITION, MessageOf(s)};
    case StatusCode::kNotConverged:
      return {grpc::StatusCode::ABORTED, MessageOf(s)};
    case StatusCode::kNotFound:
      return {grpc::StatusCode::NOT_FOUND, MessageOf(s)};
    case StatusCode::kAlreadyExists:
      return {grpc::StatusCode::ALREADY_EXISTS, MessageOf(s)};
    case StatusCode::kResourceExhausted:
      return {grpc::StatusCode::RESOURCE_EXHAUSTED, MessageOf(s)};
    case StatusCode::kUnavailable:
      return {grpc::StatusCode::UNAVAILABLE, MessageOf(s)};
    case StatusCode::kInternal:
      return {grpc::StatusCode::INTERNAL, MessageOf(s)};
    case StatusCode::kUnauthenticated:
      return {grpc::StatusCode::UNAUTHENTICATED, MessageOf(s)};
    case StatusCode::kPermissionDenied:
      return {grpc::StatusCode::PERMISSION_DENIED, MessageOf(s)};
  }
  return {grpc::StatusCode::UNKNOWN, MessageOf(s)};
}

}  // namespace

int HttpStatus(StatusCode code) {
  switch (code) {
    case StatusCode::kOk:
      return 200;
    case StatusCode::kInvalidArgument:
      return 400;
    case StatusCode::kFailedPrecondition:
      return 412;
    case StatusCode::kNotConverged:
      return 422;
    case StatusCode::kNotFound:
      return 404;
    case StatusCode::kAlreadyExists:
      return 409;
    case StatusCode::kResourceExhausted:
      return 413;
    case StatusCode::kUnavailable:
      return 503;
    case StatusCode::kInternal:
      return 500;
    case StatusCode::kUnauthenticated:
      return 401;
    case StatusCode::kPermissionDenied:
      return 403;
  }
  return 500;
}

const char* GrpcCodeName(StatusCode code) {
  // The core's names are gRPC's, but for the estimator that did not converge (gRPC ABORTED).
  return code == StatusCode::kNotConverged ? "ABORTED" : StatusCodeName(code);
}

namespace {
thread_local std::string t_error_body_code;
}  // namespace

std::string TakeErrorBodyCode() {
  return std::exchange(t_error_body_code, std::string());
}

const char* GrpcCodeName(grpc::StatusCode code) {
  static constexpr const char* kNames[] = {
      "OK",        "CANCELLED",      "UNKNOWN",           "INVALID_ARGUMENT",   "DEADLINE_EXCEEDED",
      "NOT_FOUND", "ALREADY_EXISTS", "PERMISSION_DENIED", "RESOURCE_EXHAUSTED", "FAILED_PRECONDITION",
      "ABORTED",   "OUT_OF_RANGE",   "UNIMPLEMENTED",     "INTERNAL",           "UNAVAILABLE",
      "DATA_LOSS", "UNAUTHENTICATED"};
  const int i = static_cast<int>(code);
  return i >= 0 && i < static_cast<int>(std::size(kNames)) ? kNames[i] : "UNKNOWN";
}

std::string ErrorBody(int http_status, const std::string& code_name, const std::string& message) {
  t_error_body_code = code_name;
  const nlohmann::json body = {{"error",
                                {{"code", http_status},
                                 {"status", code_name},
                                 {"message", message},
                                 {"details", nlohmann::json::array()}}}};
  return body.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

std::string ErrorBody(const Status& s, int http_status) {
  t_error_body_code = GrpcCodeName(s.code());
  nlohmann::json error = {{"code", http_status > 0 ? http_status : HttpStatus(s.code())},
                          {"status", GrpcCodeName(s.code())},
                          {"message", MessageOf(s)},
                          {"details", nlohmann::json::array()}};
  if (!s.reason().empty() || s.retry_after_s() > 0.0 || !s.field().empty()) {
    // The details as the Protobuf JSON mapping renders them ({"@type": "type.googleapis.com/…", …}), the same
    // messages as gRPC's trailer.
    std::string rich;
    if (google::protobuf::util::MessageToJsonString(RichStatus(s, Plain(s)), &rich).ok())
      error["details"] =
          nlohmann::json::parse(rich, nullptr, false).value("details", nlohmann::json::array());
  }
  if (!s.reason().empty()) error["reason"] = s.reason();
  if (s.retry_after_s() > 0.0) error["retry_after_s"] = s.retry_after_s();
  return nlohmann::json{{"error", error}}.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

std::string RetryAfterHeader(const Status& s) {
  if (s.retry_after_s() <= 0.0) return {};
  return std::to_string(static_cast<int64_t>(std::ceil(s.retry_after_s())));
}

}  // namespace astrocal::server
