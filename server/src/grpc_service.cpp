#include "grpc_service.h"

#include <fmt/format.h>
#include <grpcpp/security/server_credentials.h>
#include <grpcpp/support/server_interceptor.h>

#include <fstream>
#include <sstream>

#include "status_map.h"

namespace astrocal::server {

namespace {

template <typename T>
grpc::Status Reply(Result<T>&& r, T* out) {
  if (!r.ok()) return ToGrpc(r.status());
  *out = std::move(r).value();
  return grpc::Status::OK;
}

const Status kStarting = Status(StatusCode::kUnavailable,
                                "astrocal-server is starting (opening its database and recovering the open "
                                "sessions): try again in a moment")
                             .WithReason(reason::kStarting, 1.0);

class StatusMessageInterceptor final : public grpc::experimental::Interceptor {
 public:
  explicit StatusMessageInterceptor(std::string method) : method_(std::move(method)) {}
  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    if (methods->QueryInterceptionHookPoint(grpc::experimental::InterceptionHookPoints::PRE_SEND_STATUS)) {
      const grpc::Status st = methods->GetSendStatus();
      if (!st.ok() && st.error_message().empty()) {
        methods->ModifySendStatus(
            st.error_code() == grpc::StatusCode::INTERNAL
                ? grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                               "the request to " + method_ +
                                   " is not a valid protobuf message of its type (a string field that is not "
                                   "UTF-8, or damaged bytes): nothing was done")
                : grpc::Status(st.error_code(), "gRPC ended " + method_ + " without a message"));
      }
    }
    methods->Proceed();
  }

 private:
  std::string method_;
};

}  // namespace

grpc::experimental::Interceptor* StatusMessageInterceptorFactory::CreateServerInterceptor(
    grpc::experimental::ServerRpcInfo* info) {
  return new StatusMessageInterceptor(info->method() ? info->method() : "?");
}

Result<std::shared_ptr<grpc::ServerCredentials>> GrpcServerCredentials(const TlsSettings& tls) {
  const auto read = [](const std::string& path, const char* key, std::string* out) -> Status {
    std::ifstream in(path, std::ios::binary);
    std::ostringstream text;
    if (in) text << in.rdbuf();
    *out = text.str();
    if (!in || out->find("-----BEGIN") == std::string::npos)
      return InvalidArgument(
          fmt::format("gRPC TLS: {} ({}) is not a readable PEM file", Quoted(path, 256), key));
    return Status::Ok();
  };
  grpc::SslServerCredentialsOptions options(tls.client_ca.empty()
                                                ? GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE
                                                : GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY);
  grpc::SslServerCredentialsOptions::PemKeyCertPair pair;
  if (Status st = read(tls.cert, "tls.cert", &pair.cert_chain); !st.ok()) return st;
  if (Status st = read(tls.key, "tls.key", &pair.private_key); !st.ok()) return st;
  options.pem_key_cert_pairs.push_back(pair);
  if (!tls.client_ca.empty())
    if (Status st = read(tls.client_ca, "tls.client_ca", &options.pem_root_certs); !st.ok()) return st;
  return grpc::SslServerCredentials(options);
}

static std::string CertificateSubject(const grpc::ServerContext& ctx) {
  const std::shared_ptr<const grpc::AuthContext> auth = ctx.auth_context();
  if (!auth || !auth->IsPeerAuthenticated()) return {};
  // The subject as gRPC gives it ("x509_subject", e.g. "CN=station-1,O=Line 3"), or else the common name.
  for (const char* property : {"x509_subject", "x509_common_name"}) {
    const auto values = auth->FindPropertyValues(property);
    if (!values.empty()) {
      const std::string v(values.front().data(), values.front().size());
      return std::string(property) == "x509_common_name" ? "CN=" + v : v;
    }
  }
  return {};
}

grpc::Status CalibrationServiceImpl::Enter(grpc::ServerContext* ctx, SessionManager** manager, Caller* caller,
                                           std::unique_ptr<StreamCaller>* stream_caller) const {
  *manager = manager_.load();
  if (*manager == nullptr) return ToGrpc(kStarting);
  std::optional<std::string> authorization;
  const auto& metadata = ctx->client_metadata();
  if (auto it = metadata.find("authorization"); it != metadata.end())
    authorization = std::string(it->second.data(), it->second.size());
  const std::string subject = CertificateSubject(*ctx);
  auto who = authenticator_.Authenticate(
      authorization ? std::optional<std::string_view>(*authorization) : std::nullopt, subject);
  if (!who.ok()) return ToGrpc(who.status());
  *caller = std::move(who).value();
  if (stream_caller)
    *stream_caller =
        std::make_unique<StreamCaller>(authenticator_, std::move(authorization), subject, *caller);
  return grpc::Status::OK;
}

grpc::Status CalibrationServiceImpl::OpenSession(grpc::ServerContext* ctx, const v1::OpenSessionRequest* req,
                                                 v1::OpenSessionResponse* out) {
  SessionManager* m;
  Caller caller;
  if (grpc::Status st = Enter(ctx, &m, &caller); !st.ok()) return st;
  return Reply(m->Open(caller, *req), out);
}

grpc::Status CalibrationServiceImpl::Ingest(
    grpc::ServerContext* ctx, grpc::ServerReaderWriter<v1::IngestResponse, v1::IngestRequest>* stream) {
  SessionManager* m;
  Caller caller;
  std::unique_ptr<StreamCaller> who;
  if (grpc::Status st = Enter(ctx, &m, &caller, &who); !st.ok()) return st;
  v1::IngestRequest req;
  while (!ctx->IsCancelled() && stream->Read(&req)) {
    // A token removed from the tokens file (SIGHUP) is refused on its stream's next packet.
    auto current = who->Current();
    if (!current.ok()) return ToGrpc(current.status());
    // The packet's share of the bodies in flight, while it is checked and stored.
    BodyBudget::Share share = budget_.Open();
    if (!share.Grow(static_cast<int64_t>(req.ByteSizeLong())))
      return ToGrpc(
          Status(StatusCode::kResourceExhausted,
                 fmt::format("the server holds {} MiB of request bodies already, its budget "
                             "(limits.max_inflight_body_bytes): packet {} is not stored; send it again "
                             "in a moment",
                             budget_.limit() >> 20, req.sequence()))
              .WithReason(reason::kOverloaded, 1.0));
    auto a = m->Ingest(*current, req);
    // A refused packet ends the stream with its status; everything acknowledged before it stays.
    if (!a.ok()) return ToGrpc(a.status());
    if (!stream->Write(*a)) break;
  }
  return grpc::Status::OK;
}

grpc::Status CalibrationServiceImpl::FinishSession(grpc::ServerContext* ctx,
                                                   const v1::FinishSessionRequest* req,
                                                   v1::Calibration* out) {
  SessionManager* m;
  Caller caller;
  if (grpc::Status st = Enter(ctx, &m, &caller); !st.ok()) return st;
  return Reply(m->Finish(caller, req->session_id()), out);
}

grpc::Status CalibrationServiceImpl::CancelSession(grpc::ServerContext* ctx,
                                                   const v1::CancelSessionRequest* req, v1::Progress* out) {
  SessionManager* m;
  Caller caller;
  if (grpc::Status st = Enter(ctx, &m, &caller); !st.ok()) return st;
  return Reply(m->Cancel(caller, req->session_id(), req->reason()), out);
}

grpc::Status CalibrationServiceImpl::WatchSession(grpc::ServerContext* ctx,
                                                  const v1::WatchSessionRequest* req,
                                                  grpc::ServerWriter<v1::Progress>* writer) {
  SessionManager* m;
  Caller caller;
  std::unique_ptr<StreamCaller> who;
  if (grpc::Status st = Enter(ctx, &m, &caller, &who); !st.ok()) return st;
  uint64_t seen = 0;
  while (!ctx->IsCancelled()) {
    v1::Progress p;
    auto current = who->Current();  // every half second at least: a revoked token's watch ends within it
    if (!current.ok()) return ToGrpc(current.status());
    auto r = m->WaitForProgress(*current, req->session_id(), &seen, std::chrono::milliseconds(500), &p);
    if (!r.ok()) return ToGrpc(r.status());
    if (*r == SessionManager::WaitResult::kTimeout) continue;  // nothing new: nothing sent
    if (!writer->Write(p)) break;
    if (*r == SessionManager::WaitResult::kStopping)
      return {grpc::StatusCode::UNAVAILABLE, "astrocal-server is stopping: watch again when it is back"};
    if (p.state() != v1::OPEN) break;  // the session has ended: so does the watch
  }
  return grpc::Status::OK;
}

grpc::Status CalibrationServiceImpl::GetSession(grpc::ServerContext* ctx, const v1::GetSessionRequest* req,
                                                v1::Progress* out) {
  SessionManager* m;
  Caller caller;
  if (grpc::Status st = Enter(ctx, &m, &caller); !st.ok()) return st;
  return Reply(m->Get(caller, req->session_id()), out);
}

grpc::Status CalibrationServiceImpl::GetCalibration(grpc::ServerContext* ctx,
                                                    const v1::GetCalibrationRequest* req,
                                                    v1::Calibration* out) {
  SessionManager* m;
  Caller caller;
  if (grpc::Status st = Enter(ctx, &m, &caller); !st.ok()) return st;
  return Reply(m->GetCalibration(caller, req->serial(), req->version()), out);
}

grpc::Status CalibrationServiceImpl::ListCalibrations(grpc::ServerContext* ctx,
                                                      const v1::ListCalibrationsRequest* req,
                                                      v1::ListCalibrationsResponse* out) {
  SessionManager* m;
  Caller caller;
  if (grpc::Status st = Enter(ctx, &m, &caller); !st.ok()) return st;
  return Reply(m->ListCalibrations(caller, req->serial()), out);
}

grpc::Status CalibrationServiceImpl::ListSessions(grpc::ServerContext* ctx,
                                                  const v1::ListSessionsRequest* req,
                                                  v1::ListSessionsResponse* out) {
  SessionManager* m;
  Caller caller;
  if (grpc::Status st = Enter(ctx, &m, &caller); !st.ok()) return st;
  return Reply(m->List(caller, *req), out);
}

}  // namespace astrocal::server
