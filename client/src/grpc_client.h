// What the server commands share (issue 12): one set of connection options for every command that talks to a
// server (the address, the connect timeout, the bearer token, TLS and mutual TLS), one place that makes the
// channel and the call contexts (each carrying the token), and exit codes for gRPC statuses (README "Exit
// codes").
#pragma once

#include <grpcpp/grpcpp.h>

#include <CLI/CLI.hpp>
#include <memory>
#include <string>
#include <vector>

#include "astrocal/v1/calibration.grpc.pb.h"

namespace astrocal::cli {

struct ConnectionOptions {
  // HOST:PORT of astrocal-server's gRPC port, or several separated by commas (nodes on one database,
  // issue 15): each is tried in turn when the one before cannot be reached.
  std::string server = "127.0.0.1:50051";
  double connect_timeout_s = 5.0;
  std::string token{};      // --token, or $ASTROCAL_TOKEN: sent as "authorization: Bearer <token>"
  std::string ca_file{};    // --ca: TLS, trusting the CA whose PEM certificate this file holds
  std::string cert_file{};  // --cert and --key (both or neither): mutual TLS with this client certificate
  std::string key_file{};
  bool tls() const { return !ca_file.empty() || !cert_file.empty() || !key_file.empty(); }
};

// Adds --server (its default: options->server, none when that is empty), --connect-timeout-s, --token
// (default $ASTROCAL_TOKEN), --ca, --cert and --key to `command`, and the exit codes to its help.
void AddConnectionOptions(CLI::App* command, ConnectionOptions* options);

// The connection of one command: the credentials made once from the options, the channel, the contexts.
class ServerConnection {
 public:
  // Checks the options and reads the TLS files. On failure it prints "astrocal <command>: <why>" (naming the
  // flag and the file) and returns nullptr with *exit_code kExitBadInput.
  static std::unique_ptr<ServerConnection> Create(const std::string& command,
                                                  const ConnectionOptions& options, int* exit_code);

  // A channel connected within timeout_s, or nullptr with *error saying why (the transport's reason, and what
  // to check when it looks like TLS). *lasting (when given) tells a failure that retrying will not mend: a
  // TLS handshake that fails. With several addresses, the one that answered last is tried first, then the
  // others in their order, each within timeout_s / their number (at least 0.5 s); *lasting only when every
  // one failed its handshake.
  std::shared_ptr<grpc::Channel> Connect(double timeout_s, std::string* error, bool* lasting = nullptr) const;
  // The address of the last channel made (the first of --server before any).
  const std::string& current_server() const { return servers_[current_]; }
  const std::vector<std::string>& servers() const { return servers_; }
  // The next Connect starts at the address after the current one (a node that answered but cannot serve:
  // another node holds the session, or its database is unavailable).
  void MoveOn() const { current_ = (current_ + 1) % servers_.size(); }
  // The same within --connect-timeout-s; on failure it prints the reason and returns nullptr.
  std::shared_ptr<grpc::Channel> ConnectOrSay() const;

  // A context for one call, with the token's authorization metadata (the one place it is added).
  std::unique_ptr<grpc::ClientContext> NewContext() const;

  // Prints "astrocal <command>: <what>: <the server's message>" and, when the server refused the caller
  // (UNAUTHENTICATED, PERMISSION_DENIED), what to do about it; returns the exit code of the status.
  int Fail(const std::string& what, const grpc::Status& status) const;

  const ConnectionOptions& options() const { return options_; }
  const std::string& command() const { return command_; }

 private:
  ServerConnection(std::string command, ConnectionOptions options, std::vector<std::string> servers,
                   std::shared_ptr<grpc::ChannelCredentials> credentials)
      : command_(std::move(command)),
        options_(std::move(options)),
        servers_(std::move(servers)),
        credentials_(std::move(credentials)) {}
  std::shared_ptr<grpc::Channel> ConnectTo(const std::string& server, double timeout_s, std::string* error,
                                           bool* handshake_failed) const;
  std::string command_;
  ConnectionOptions options_;
  std::vector<std::string> servers_;  // --server split at commas, never empty
  mutable size_t current_ = 0;
  std::shared_ptr<grpc::ChannelCredentials> credentials_;
};

int ExitFor(const grpc::Status& status);

// The typed reason of a server's refusal (google.rpc.ErrorInfo.reason in the status details, e.g.
// "HELD_ELSEWHERE", "STORAGE_UNAVAILABLE"), or "" when it gave none (a transport failure gives none).
std::string ReasonOf(const grpc::Status& status);
// The server's retry hint (google.rpc.RetryInfo) in seconds, or 0 without one.
double RetryAfterOf(const grpc::Status& status);

// Fetches a stored calibration (version 0: the latest) into *out. On failure it prints
// "astrocal <command>: <why>" on standard error and returns the exit code; kExitOk otherwise.
int FetchCalibration(const std::string& command, const ConnectionOptions& options, const std::string& serial,
                     int version, v1::Calibration* out);
// Fetches a unit type's statistics (SPEC §20; baseline 0: the server's default), likewise.
int FetchTypeStatistics(const std::string& command, const ConnectionOptions& options,
                        const std::string& unit_type, int baseline, v1::TypeStatistics* out);
// Its JSON (the proto's mapping, field names as in the proto, every field).
std::string TypeStatisticsJson(const v1::TypeStatistics& statistics);

// Whether this process made a gRPC channel. gRPC's threads may still run a connection attempt (a TLS
// handshake, in OpenSSL) when the command is done; the process then ends without running exit handlers
// (OpenSSL's cleanup would pull its state from under such a thread: a crash at exit, seen under
// AddressSanitizer). See main.cpp.
bool GrpcChannelMade();

}  // namespace astrocal::cli
