// The reasons (Status::reason) the service gives its clients with a failure: google.rpc.ErrorInfo.reason over
// gRPC (domain "astrocal.v1", status_map.h) and "reason" in a REST error body.
#pragma once

namespace astrocal::server {

// So that a station acts on a type and not on words (DESIGN habit 21). Each goes with kUnavailable unless
// said otherwise.
namespace reason {
// Another astrocal-server holds the session (a shared database, issue 15): open it again with its key,
// through the server that answers for it.
inline constexpr const char* kHeldElsewhere = "HELD_ELSEWHERE";
// The database cannot be written now (a full disk, an I/O error, PostgreSQL down): nothing was stored; send
// it again later.
inline constexpr const char* kStorageUnavailable = "STORAGE_UNAVAILABLE";
// The database's file was deleted or replaced under the server, or its PostgreSQL database made again:
// nothing more is stored until the server is restarted.
inline constexpr const char* kDatabaseLost = "DATABASE_LOST";
// This server could not renew its lease on a shared database in time: it does not acknowledge; another server
// may hold the session now.
inline constexpr const char* kLeaseLapsed = "LEASE_LAPSED";
// The server is starting (its database is being opened, its open sessions recovered).
inline constexpr const char* kStarting = "STARTING";
// The server cannot take more now (request bodies in flight, open sessions of the caller): try again after
// the retry hint. With kResourceExhausted or kUnavailable.
inline constexpr const char* kOverloaded = "OVERLOADED";
// The session's stored packets cannot be replayed (or its stored header is refused): it is kept for repair
// (state NEEDS_REPAIR, the reason in its state_reason); with kFailedPrecondition.
inline constexpr const char* kNeedsRepair = "NEEDS_REPAIR";
// The caller's token was removed from the tokens file while its stream or watch was open (kUnauthenticated).
inline constexpr const char* kTokenRevoked = "TOKEN_REVOKED";
}  // namespace reason

}  // namespace astrocal::server
