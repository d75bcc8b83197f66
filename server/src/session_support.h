// What the session layer's files share (session_manager.cpp, session_recovery.cpp): how a storage failure
// and a caller are told.
#pragma once

#include <chrono>
#include <ctime>
#include <string>

#include "astrocal/core/status.h"
#include "astrocal/v1/calibration.pb.h"
#include "auth.h"

namespace astrocal::server {

constexpr size_t kMaxReasonBytes = 256;  // of a cancel's reason

// A storage failure as a client is told it: the storage's own code (UNAVAILABLE when the database cannot be
// written now, NOT_FOUND, INTERNAL) and what to do.
inline Status StorageFailure(const Status& st, const std::string& what, const std::string& advice) {
  return Status(st.code() == StatusCode::kOk ? StatusCode::kInternal : st.code(),
                what + " (" + st.message() + ")" + (advice.empty() ? "" : "; " + advice))
      .WithReason(st.reason(), st.retry_after_s());
}

// How long ago a stored "YYYY-MM-DDTHH:MM:SSZ" was (0 when it cannot be read).
inline std::chrono::steady_clock::duration AgeOf(const std::string& utc) {
  std::tm tm{};
  if (!strptime(utc.c_str(), "%Y-%m-%dT%H:%M:%SZ", &tm)) return std::chrono::steady_clock::duration::zero();
  const std::time_t then = timegm(&tm);
  const std::time_t now = std::time(nullptr);
  return now > then ? std::chrono::seconds(now - then) : std::chrono::steady_clock::duration::zero();
}

// "YYYY-MM-DDTHH:MM:SSZ" of a time in seconds since 1970 (UTC).
inline std::string UtcOfUnixSeconds(int64_t unix_s) {
  const std::time_t t = static_cast<std::time_t>(unix_s);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char text[32];
  std::strftime(text, sizeof text, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return text;
}

inline v1::Actor ActorOf(const Caller& caller) {
  v1::Actor a;
  a.set_token(caller.token);
  a.set_certificate_subject(caller.certificate_subject);
  return a;
}

}  // namespace astrocal::server
