#include "status_map.h"

#include <nlohmann/json.hpp>

namespace astrocal::server {

namespace {

std::string MessageOf(const Status& s) {
  if (!s.message().empty()) return s.message();
  return std::string(GrpcCodeName(s.code())) +
         " without a message (a bug of astrocal-server: please report it)";
}

}  // namespace

grpc::Status ToGrpc(const Status& s) {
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

std::string ErrorBody(int, const std::string& code_name, const std::string& message) {
  const nlohmann::json body = {{"error", {{"code", code_name}, {"message", message}}}};
  return body.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

std::string ErrorBody(const Status& s) {
  return ErrorBody(HttpStatus(s.code()), GrpcCodeName(s.code()), MessageOf(s));
}

}  // namespace astrocal::server
