// What the session layer's files share (session_manager.cpp, session_recovery.cpp): how a storage failure
// and a caller are told.
#pragma once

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

inline v1::Actor ActorOf(const Caller& caller) {
  v1::Actor a;
  a.set_token(caller.token);
  a.set_certificate_subject(caller.certificate_subject);
  return a;
}

}  // namespace astrocal::server
