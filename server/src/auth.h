// Who may do what (issue 12): callers are named by a bearer token (its name in the tokens file) and, with
// mutual TLS, by their client certificate's subject. One policy for gRPC and REST: the transports only find
// the caller (Authenticate); the session layer asks Permit, with the session's owner, before it acts.
//
// Roles:        open · ingest · finish · cancel    read a session, watch       list sessions   calibrations,
// metrics
//   station     its own sessions                   its own                     its own         no
//   operator    no                                 every session               every session   yes
//   admin       every session                      every session               every session   yes
// Without a tokens file there is no authorization: every caller is "anonymous" with the admin role (the
// server then listens on loopback only, unless --insecure). /healthz and the gRPC health service are open.
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "astrocal/core/status.h"

namespace astrocal::server {

enum class Role { kStation, kOperator, kAdmin };
const char* RoleName(Role role);

struct Caller {
  std::string token;                // the token's name; "anonymous" when the server has no tokens file
  std::string certificate_subject;  // of the verified client certificate (mTLS); empty without one
  Role role = Role::kAdmin;
  // "line-3-station-1" or "line-3-station-1 (CN=station-1)", for log lines and messages.
  std::string ToString() const;
};

// The caller every request has when the server has no tokens file.
Caller AnonymousCaller(std::string certificate_subject = {});

enum class Action {
  kOpenSession,  // open a new session, or reopen one by its key
  kIngest,
  kFinish,
  kCancel,
  kReadSession,  // get, watch
  kListSessions,
  kReadCalibrations,  // get, versions, report
  kReadMetrics,
};
const char* ActionName(Action action);

// OK, or PERMISSION_DENIED saying who may not do what. `owner` is the token name that opened the session the
// action is on (empty for sessions stored before tokens); nullptr for actions not on one session.
Status Permit(const Caller& caller, Action action, const std::string* owner);
// Whether the caller sees the session in ListSessions (a station sees its own).
bool MaySee(const Caller& caller, const std::string& owner);

// The tokens file: {"tokens": [{"name": "line-3-station-1", "role": "station", "sha256": "<hex>"}, …]}. Only
// digests are on disk; a presented token is hashed and compared with each digest in constant time.
class TokenRegistry {
 public:
  // Reads the file; an error names the file and the entry (index, field) that is wrong.
  static Result<std::shared_ptr<TokenRegistry>> Load(const std::string& path);
  // From the file's text (tests).
  static Result<std::shared_ptr<TokenRegistry>> Parse(std::string_view text, const std::string& source);

  // The caller named by the Authorization header's value ("Bearer <token>"): UNAUTHENTICATED when it is
  // missing, not of that form, or no token of the file.
  Result<Caller> Authenticate(std::optional<std::string_view> authorization,
                              const std::string& certificate_subject) const;
  size_t size() const { return entries_.size(); }

 private:
  struct Entry {
    std::string name;
    Role role;
    std::array<unsigned char, 32> digest;
  };
  std::vector<Entry> entries_;
};

// What the transports hold: the registry (or none), replaced as a whole on SIGHUP.
class Authenticator {
 public:
  Authenticator() = default;
  explicit Authenticator(std::string tokens_file) : tokens_file_(std::move(tokens_file)) {}
  // Loads (or reloads) the tokens file; on error the registry in use stays.
  Status Reload();
  bool enabled() const { return !tokens_file_.empty(); }
  const std::string& tokens_file() const { return tokens_file_; }
  Result<Caller> Authenticate(std::optional<std::string_view> authorization,
                              const std::string& certificate_subject) const;
  // Advances at every reload that took: a long call authenticates its caller again when it has changed.
  uint64_t generation() const { return generation_.load(); }

 private:
  std::string tokens_file_;
  mutable std::mutex mutex_;
  std::shared_ptr<const TokenRegistry> registry_;
  std::atomic<uint64_t> generation_{0};
};

// The caller of a long call (an Ingest stream, a watch), authenticated again on its next packet or wake-up
// whenever the tokens file has been reloaded since (issue 23, item 4): a token removed is refused there
// (UNAUTHENTICATED, reason TOKEN_REVOKED) and the call ends; a changed role applies from then on.
class StreamCaller {
 public:
  StreamCaller(const Authenticator& authenticator, std::optional<std::string> authorization,
               std::string certificate_subject, Caller caller);
  Result<Caller> Current();

 private:
  const Authenticator& authenticator_;
  std::optional<std::string> authorization_;
  std::string certificate_subject_;
  Caller caller_;
  uint64_t generation_;
};

// The SHA-256 of `text` in lower-case hex (what the tokens file keeps of a token).
std::string Sha256Hex(std::string_view text);

}  // namespace astrocal::server
