#include "grpc_client.h"

#include <fmt/format.h>
#include <google/protobuf/util/json_util.h>
#include <grpc/support/log.h>
#include <grpcpp/generic/generic_stub.h>

#include <algorithm>
#include <atomic>
#include <cctype>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <future>
#include <iostream>
#include <mutex>

#include "astrocal/adapter/status_details.h"
#include "exit_codes.h"
#include "tls_files.h"

namespace astrocal::cli {

namespace {

constexpr const char* kExitCodesHelp =
    "Exit codes: 0 done; 1 anything else; 2 the two-distinct-axes condition fails; 3 bad input or options "
    "(also a --ca, --cert or --key file that cannot be read or is wrong); 4 the server cannot be reached, or "
    "the TLS handshake fails; 5 the estimator did not converge; 6 the server refused the caller: no token or "
    "one it does not know (UNAUTHENTICATED), or the token's role may not do this (PERMISSION_DENIED); 7 the "
    "server could not store the data (its database or disk is full or failing, or its database was deleted).";

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

bool Has(const std::string& lower_text, std::initializer_list<const char*> words) {
  for (const char* w : words)
    if (lower_text.find(w) != std::string::npos) return true;
  return false;
}

bool LooksLikeTls(const std::string& message) {
  return Has(Lower(message), {"ssl", "tls", "handshake", "certificate"});
}

// The host of "HOST:PORT" or "[V6]:PORT", as a server certificate must name it.
std::string HostOf(const std::string& server) {
  if (!server.empty() && server.front() == '[') return server.substr(1, server.find(']') - 1);
  return server.substr(0, server.rfind(':'));
}

// What to check when a connection failed with `reason` (the transport's words); empty when nothing is known.
std::string ConnectAdvice(const std::string& reason, const ConnectionOptions& o, const std::string& server) {
  const std::string m = Lower(reason);
  if (!o.tls()) {
    if (Has(m, {"socket closed", "connection reset", "end of file"}))
      return "; the server closed the connection: if it uses TLS, give --ca FILE (and --cert FILE --key FILE "
             "when it wants a client certificate)";
    return "";
  }
  if (Has(m, {"wrong version number", "packet length too long", "http request"}))
    return "; the server does not answer TLS on this port: leave out --ca, --cert and --key if it runs "
           "without TLS, or check the port";
  if (Has(m, {"certificate verify failed", "unable to get local issuer", "self signed", "self-signed"}))
    return fmt::format("; the server's certificate is not signed by the CA of --ca {}, or has expired",
                       o.ca_file.empty() ? "(none given: the system's CAs)" : o.ca_file);
  if (Has(m, {"peer name", "not in peer certificate", "hostname", "subject alt"}))
    return fmt::format("; the server's certificate does not name {}: connect by a name it has",
                       HostOf(server));
  if (Has(m, {"socket closed", "connection reset", "alert", "end of file"}))
    return o.cert_file.empty()
               ? "; the server closed the connection during the TLS handshake: it may want a client "
                 "certificate (--cert FILE --key FILE)"
               : "; the server closed the connection during the TLS handshake: is --cert " + o.cert_file +
                     " signed by the server's client CA?";
  if (LooksLikeTls(m)) return "; the TLS handshake failed: check --ca, --cert and --key";
  return "";
}

// The transport's reason without its frame: "failed to connect to all addresses; last error: UNKNOWN:
// ipv4:127.0.0.1:50051: Ssl handshake failed: …" → "Ssl handshake failed: …".
std::string TransportReason(std::string m) {
  const std::string last = "last error: ";
  if (const auto at = m.find(last); at != std::string::npos) m = m.substr(at + last.size());
  for (const char* code : {"UNKNOWN: ", "UNAVAILABLE: ", "INTERNAL: "})
    if (m.rfind(code, 0) == 0) m = m.substr(std::strlen(code));
  if (m.rfind("ipv4:", 0) == 0 || m.rfind("ipv6:", 0) == 0 || m.rfind("unix:", 0) == 0)
    if (const auto end = m.find(": "); end != std::string::npos) m = m.substr(end + 2);
  return m;
}

// Why the channel cannot connect: the transport's last error, as a call that does not wait for the channel
// to be ready fails with it (the standard health check: open to every caller, and harmless when it does reach
// the server). Empty when the call went through.
std::string LastConnectError(const std::shared_ptr<grpc::Channel>& channel) {
  grpc::GenericStub stub(channel);
  grpc::Slice empty("");  // an empty HealthCheckRequest: the server's overall health
  grpc::ByteBuffer request(&empty, 1), response;
  grpc::ClientContext ctx;
  ctx.set_wait_for_ready(false);
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(1));
  auto done = std::make_shared<std::promise<grpc::Status>>();
  auto result = done->get_future();
  stub.UnaryCall(&ctx, "/grpc.health.v1.Health/Check", grpc::StubOptions(), &request, &response,
                 [done](grpc::Status st) { done->set_value(std::move(st)); });
  const grpc::Status st = result.get();
  if (st.ok() || st.error_code() == grpc::StatusCode::UNIMPLEMENTED ||
      st.error_code() == grpc::StatusCode::NOT_FOUND)
    return "";
  return TransportReason(st.error_message());
}

// gRPC's own log lines (a failed handshake, with time stamps and source lines) are left out: the command says
// what failed and why in its own words. GRPC_VERBOSITY, when set, brings them back.
void QuietGrpcLogUnlessAsked() {
  static std::once_flag once;
  std::call_once(once, [] {
    if (std::getenv("GRPC_VERBOSITY") == nullptr) gpr_set_log_function([](gpr_log_func_args*) {});
  });
}

}  // namespace

void AddConnectionOptions(CLI::App* cmd, ConnectionOptions* o) {
  CLI::Option* server = cmd->add_option("--server", o->server,
                                        "gRPC address of astrocal-server (HOST:PORT), or several separated "
                                        "by commas: each is tried in turn when one cannot be reached");
  if (!o->server.empty()) server->capture_default_str();
  cmd->add_option("--connect-timeout-s", o->connect_timeout_s, "how long to wait for the server")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 3600.0));
  cmd->add_option("--token", o->token,
                  "bearer token the server knows this caller by (prefer the environment: a command line is "
                  "visible to other users)")
      ->envname("ASTROCAL_TOKEN");
  cmd->add_option("--ca", o->ca_file,
                  "PEM file of the CA that signed the server's certificate: turns TLS on");
  cmd->add_option("--cert", o->cert_file,
                  "PEM client certificate, for a server that wants mutual TLS (with --key)");
  cmd->add_option("--key", o->key_file, "PEM private key of --cert");
  cmd->footer(kExitCodesHelp);
}

std::unique_ptr<ServerConnection> ServerConnection::Create(const std::string& command,
                                                           const ConnectionOptions& given, int* exit_code) {
  const auto refuse = [&](const std::string& why) {
    std::cerr << "astrocal " << command << ": " << why << "\n";
    *exit_code = kExitBadInput;
    return nullptr;
  };
  QuietGrpcLogUnlessAsked();
  ConnectionOptions o = given;
  // The token goes into a header: surrounding white space (a file's newline) is dropped, anything else that a
  // header cannot carry is refused here rather than by the transport. The token itself is never printed.
  const auto first = o.token.find_first_not_of(" \t\r\n");
  o.token = first == std::string::npos
                ? ""
                : o.token.substr(first, o.token.find_last_not_of(" \t\r\n") - first + 1);
  if (o.token.size() > 4096 ||
      std::any_of(o.token.begin(), o.token.end(), [](unsigned char c) { return c <= 0x20 || c >= 0x7f; }))
    return refuse(
        "the token (--token or ASTROCAL_TOKEN) must be printable ASCII without spaces, at most 4096 "
        "characters");
  std::vector<std::string> servers;
  for (size_t at = 0;;) {
    const size_t comma = o.server.find(',', at);
    std::string one = o.server.substr(at, comma == std::string::npos ? std::string::npos : comma - at);
    const auto b = one.find_first_not_of(' '), e = one.find_last_not_of(' ');
    one = b == std::string::npos ? "" : one.substr(b, e - b + 1);
    if (one.empty() || one.find(':') == std::string::npos)
      return refuse(
          fmt::format("--server \"{}\": \"{}\" is not HOST:PORT (several addresses are separated by commas)",
                      o.server, one));
    servers.push_back(one);
    if (comma == std::string::npos) break;
    at = comma + 1;
  }
  if (o.cert_file.empty() != o.key_file.empty())
    return refuse(
        o.cert_file.empty()
            ? "--key needs --cert: give the client certificate and its key together (the session key of "
              "`astrocal stream` is --session-key)"
            : "--cert needs --key: give the client certificate and its key together");
  if (!o.tls())
    return std::unique_ptr<ServerConnection>(
        new ServerConnection(command, std::move(o), std::move(servers), grpc::InsecureChannelCredentials()));
  grpc::SslCredentialsOptions ssl;
  std::string error;
  if (!ReadTlsFiles({o.ca_file, o.cert_file, o.key_file}, &ssl, &error)) return refuse(error);
  auto credentials = grpc::SslCredentials(ssl);
  if (!credentials) return refuse("the TLS credentials of --ca, --cert and --key cannot be made");
  return std::unique_ptr<ServerConnection>(
      new ServerConnection(command, std::move(o), std::move(servers), std::move(credentials)));
}

namespace {
std::atomic<bool> g_channel_made{false};
}  // namespace

bool GrpcChannelMade() {
  return g_channel_made.load();
}

std::shared_ptr<grpc::Channel> ServerConnection::Connect(double timeout_s, std::string* error,
                                                         bool* lasting) const {
  const size_t n = servers_.size();
  const double each_s = n == 1 ? timeout_s : std::max(std::min(0.5, timeout_s), timeout_s / n);
  bool every_handshake_failed = true;
  std::string errors;
  for (size_t k = 0; k < n; ++k) {
    const size_t i = (current_ + k) % n;
    std::string why;
    bool handshake_failed = false;
    if (auto channel = ConnectTo(servers_[i], each_s, &why, &handshake_failed)) {
      current_ = i;
      return channel;
    }
    every_handshake_failed = every_handshake_failed && handshake_failed;
    errors += (errors.empty() ? "" : "; ") + why;
  }
  *error = n == 1 ? errors : fmt::format("none of the {} servers could be reached: {}", n, errors);
  if (lasting) *lasting = every_handshake_failed;
  return nullptr;
}

std::shared_ptr<grpc::Channel> ServerConnection::ConnectTo(const std::string& server, double timeout_s,
                                                           std::string* error, bool* lasting) const {
  g_channel_made = true;
  bool handshake_failed = false;
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(64 << 20);
  auto channel = grpc::CreateCustomChannel(server, credentials_, args);
  const auto deadline =
      std::chrono::system_clock::now() + std::chrono::milliseconds(static_cast<int64_t>(timeout_s * 1000));
  std::string reason;
  grpc_connectivity_state state = channel->GetState(/*try_to_connect=*/true);
  while (state != GRPC_CHANNEL_READY) {
    if (state == GRPC_CHANNEL_TRANSIENT_FAILURE || state == GRPC_CHANNEL_SHUTDOWN) {
      // A failed handshake fails again: say so now instead of waiting out the timeout (and the retries).
      reason = LastConnectError(channel);
      handshake_failed = options_.tls() && LooksLikeTls(reason);
      if (handshake_failed) break;
    }
    if (!channel->WaitForStateChange(state, deadline)) break;
    state = channel->GetState(true);
  }
  if (state == GRPC_CHANNEL_READY) return channel;
  if (handshake_failed) {
    *error = fmt::format("cannot connect to the server at {}: {}", server, reason);
  } else {
    if (reason.empty() && state == GRPC_CHANNEL_TRANSIENT_FAILURE) reason = LastConnectError(channel);
    // Nobody answering is the likely reason unless the transport says otherwise.
    const bool nobody = reason.empty() || Has(Lower(reason), {"refused", "unreachable", "no route"});
    *error = fmt::format("cannot reach the server at {} within {:g} s{}{}", server, timeout_s,
                         nobody ? " (is astrocal-server running there?)" : "",
                         reason.empty() ? "" : ": " + reason);
  }
  *error += ConnectAdvice(reason, options_, server);
  *lasting = handshake_failed;
  return nullptr;
}

std::shared_ptr<grpc::Channel> ServerConnection::ConnectOrSay() const {
  std::string error;
  auto channel = Connect(options_.connect_timeout_s, &error);
  if (!channel) std::cerr << "astrocal " << command_ << ": " << error << "\n";
  return channel;
}

std::unique_ptr<grpc::ClientContext> ServerConnection::NewContext() const {
  auto ctx = std::make_unique<grpc::ClientContext>();
  if (!options_.token.empty()) ctx->AddMetadata("authorization", "Bearer " + options_.token);
  return ctx;
}

int ServerConnection::Fail(const std::string& what, const grpc::Status& st) const {
  std::cerr << "astrocal " << command_ << ": " << st.error_message() << "\n";
  if (st.error_code() == grpc::StatusCode::UNAUTHENTICATED) {
    std::cerr
        << "astrocal " << command_ << ": "
        << (options_.token.empty()
                ? "the server wants a token: pass --token TOKEN or set ASTROCAL_TOKEN"
                : "the server does not accept the token given (--token or ASTROCAL_TOKEN): check it, or "
                  "ask the server's administrator for one (deploy/make-token.sh)")
        << "\n";
  } else if (st.error_code() == grpc::StatusCode::PERMISSION_DENIED) {
    std::cerr << "astrocal " << command_ << ": this token's role may not " << what
              << ": ask the server's administrator for a token of a role that may\n";
  } else if (st.error_code() == grpc::StatusCode::UNAVAILABLE && options_.tls() &&
             LooksLikeTls(st.error_message())) {  // e.g. a client certificate refused after the handshake
    const std::string advice = ConnectAdvice(st.error_message(), options_, current_server());
    if (!advice.empty()) std::cerr << "astrocal " << command_ << ": " << advice.substr(2) << "\n";
  }
  return ExitFor(st);
}

std::string ReasonOf(const grpc::Status& status) {
  return status.ok() ? std::string() : adapter::ReasonOf(status.error_details());
}

double RetryAfterOf(const grpc::Status& status) {
  return status.ok() ? 0.0 : adapter::RetryAfterOf(status.error_details());
}

int ExitFor(const grpc::Status& s) {
  const std::string reason = ReasonOf(s);
  if (reason == "STORAGE_UNAVAILABLE" || reason == "DATABASE_LOST") return kExitStorageRefused;
  switch (s.error_code()) {
    case grpc::StatusCode::OK:
      return kExitOk;
    case grpc::StatusCode::FAILED_PRECONDITION:
      return kExitConditionFailed;
    case grpc::StatusCode::ABORTED:  // the estimator did not converge
      return kExitNotConverged;
    case grpc::StatusCode::INVALID_ARGUMENT:
    case grpc::StatusCode::NOT_FOUND:
    case grpc::StatusCode::ALREADY_EXISTS:
    case grpc::StatusCode::RESOURCE_EXHAUSTED:
      return kExitBadInput;
    case grpc::StatusCode::UNAVAILABLE:
    case grpc::StatusCode::DEADLINE_EXCEEDED:
      return kExitServerUnreachable;
    case grpc::StatusCode::UNAUTHENTICATED:
    case grpc::StatusCode::PERMISSION_DENIED:
      return kExitDenied;
    default:
      return kExitFailure;
  }
}

namespace {
// One unary call to the server: connect (or say why not), call, and the exit code of its status.
template <typename Call>
int CallOnce(const std::string& command, const ConnectionOptions& options, const std::string& what,
             Call call) {
  int code = kExitOk;
  auto connection = ServerConnection::Create(command, options, &code);
  if (!connection) return code;
  auto channel = connection->ConnectOrSay();
  if (!channel) return kExitServerUnreachable;
  auto stub = v1::CalibrationService::NewStub(channel);
  const grpc::Status st = call(*stub, connection->NewContext().get());
  if (!st.ok()) return connection->Fail(what, st);
  return kExitOk;
}
}  // namespace

int FetchCalibration(const std::string& command, const ConnectionOptions& options, const std::string& serial,
                     int version, v1::Calibration* out) {
  v1::GetCalibrationRequest req;
  req.set_serial(serial);
  req.set_version(version);
  return CallOnce(command, options, "read calibrations",
                  [&](v1::CalibrationService::Stub& stub, grpc::ClientContext* ctx) {
                    return stub.GetCalibration(ctx, req, out);
                  });
}

int FetchTypeStatistics(const std::string& command, const ConnectionOptions& options,
                        const std::string& unit_type, int baseline, v1::TypeStatistics* out) {
  v1::GetTypeStatisticsRequest req;
  req.set_unit_type(unit_type);
  req.set_baseline(baseline);
  return CallOnce(command, options, "read the unit type's statistics",
                  [&](v1::CalibrationService::Stub& stub, grpc::ClientContext* ctx) {
                    return stub.GetTypeStatistics(ctx, req, out);
                  });
}

std::string TypeStatisticsJson(const v1::TypeStatistics& statistics) {
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  options.always_print_primitive_fields = true;
  options.add_whitespace = true;
  std::string text;
  (void)google::protobuf::util::MessageToJsonString(statistics, &text,
                                                    options);  // a message of ours: it prints
  return text;
}

}  // namespace astrocal::cli
