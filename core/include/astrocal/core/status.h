// Two tiers of errors (DESIGN habit 2): anything the data or the user can cause is a Status with a message
// that says what and where; assertions are kept for programmer bugs only.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <variant>

namespace astrocal {

enum class StatusCode {
  kOk = 0,
  kInvalidArgument,     // the data are malformed or inconsistent (field, index named in the message)
  kFailedPrecondition,  // the data are well formed but cannot give an answer (e.g. the §6 condition fails)
  kNotConverged,        // an iterative estimator hit its iteration cap
  kNotFound,
  kAlreadyExists,      // the thing exists already, with other content (a session key, a packet's sequence)
  kResourceExhausted,  // over a documented limit
  kUnavailable,        // a resource (the database) cannot be used now; the same request may succeed later
  kInternal,
  kUnauthenticated,   // the caller is not known (no token, an unknown token)
  kPermissionDenied,  // the caller is known, and its role may not do this
};

const char* StatusCodeName(StatusCode code);

// Text from outside (a serial, a key, a reason) as a message or a log line may quote it: in double quotes,
// control characters, quotes, backslashes and bytes that are not printable ASCII escaped (\n, \xNN), cut
// after max_bytes with the length named. A quoted text can never forge a log line.
std::string Quoted(std::string_view text, size_t max_bytes = 64);

class [[nodiscard]] Status {
 public:
  Status() = default;
  Status(StatusCode code, std::string message) : code_(code), message_(std::move(message)) {}
  static Status Ok() { return {}; }

  bool ok() const { return code_ == StatusCode::kOk; }
  StatusCode code() const { return code_; }
  const std::string& message() const { return message_; }
  // "INVALID_ARGUMENT: epoch 14: star 3: ..." for logs.
  std::string ToString() const;

  // A fact a client acts on, as a type rather than words (google.rpc.ErrorInfo's reason, UPPER_SNAKE_CASE,
  // e.g. "HELD_ELSEWHERE"), and how long to wait before the same request may succeed (0: no hint). Empty for
  // most statuses; the transports carry both (gRPC status details, REST error body and Retry-After).
  Status&& WithReason(std::string reason, double retry_after_s = 0.0) && {
    reason_ = std::move(reason);
    retry_after_s_ = retry_after_s;
    return std::move(*this);
  }
  const std::string& reason() const { return reason_; }
  double retry_after_s() const { return retry_after_s_; }
  // The field of the request that was wrong, as a path into it ("epochs[2].stars[0].sigma_rad", "page_size"),
  // for an INVALID_ARGUMENT the transports carry as a google.rpc.BadRequest field violation. Empty when the
  // fault is not one field's.
  Status&& WithField(std::string field) && {
    field_ = std::move(field);
    return std::move(*this);
  }
  const std::string& field() const { return field_; }

 private:
  StatusCode code_ = StatusCode::kOk;
  std::string message_;
  std::string reason_;
  double retry_after_s_ = 0.0;
  std::string field_;
};

inline Status InvalidArgument(std::string message) {
  return {StatusCode::kInvalidArgument, std::move(message)};
}
inline Status FailedPrecondition(std::string message) {
  return {StatusCode::kFailedPrecondition, std::move(message)};
}

// A value or the Status that explains why there is none.
template <typename T>
class [[nodiscard]] Result {
 public:
  Result(T value) : data_(std::move(value)) {}         // NOLINT(google-explicit-constructor)
  Result(Status status) : data_(std::move(status)) {}  // NOLINT(google-explicit-constructor)

  bool ok() const { return std::holds_alternative<T>(data_); }
  const Status& status() const {
    static const Status kOk;
    return ok() ? kOk : std::get<Status>(data_);
  }
  const T& value() const& { return std::get<T>(data_); }
  T& value() & { return std::get<T>(data_); }
  T&& value() && { return std::get<T>(std::move(data_)); }
  const T& operator*() const& { return value(); }
  T& operator*() & { return value(); }
  const T* operator->() const { return &value(); }
  T* operator->() { return &value(); }

 private:
  std::variant<T, Status> data_;
};

}  // namespace astrocal
