// Exit codes of the astrocal command line; stations' scripts depend on them (README "Exit codes").
#pragma once

#include "astrocal/core/status.h"

namespace astrocal::cli {

constexpr int kExitOk = 0;
constexpr int kExitFailure = 1;          // anything else (internal error, cannot write output)
constexpr int kExitConditionFailed = 2;  // the two-distinct-axes condition fails: no calibration
constexpr int kExitBadInput = 3;         // unreadable, malformed or insufficient session data
constexpr int kExitServerUnreachable =
    4;                                // (server commands) not reached in time, or the TLS handshake failed
constexpr int kExitNotConverged = 5;  // the estimator hit its iteration cap: no calibration
// (server commands, issue 12) the server refused the caller: UNAUTHENTICATED (no token, or one it does not
// know; HTTP 401) or PERMISSION_DENIED (the token's role may not do this; HTTP 403). Nothing was done.
constexpr int kExitDenied = 6;
// (server commands, issue 23) the server was reached but could not store the data: its database or disk is
// full or failing (reason STORAGE_UNAVAILABLE, after the retries), or its database file was deleted or
// replaced under it (DATABASE_LOST). What was acknowledged before is stored; the rest was not.
constexpr int kExitStorageRefused = 7;

// The exit code of a solve that gave no calibration (`solve`, and `report`, which writes its page all the
// same).
inline int ExitForSolveStatus(StatusCode code) {
  switch (code) {
    case StatusCode::kFailedPrecondition:
      return kExitConditionFailed;
    case StatusCode::kNotConverged:
      return kExitNotConverged;
    case StatusCode::kInvalidArgument:
      return kExitBadInput;
    default:
      return kExitFailure;
  }
}

}  // namespace astrocal::cli
