// gRPC handlers (DESIGN habit 9: each parses, calls one SessionManager function, maps its status).
#pragma once

#include <grpcpp/grpcpp.h>

#include <atomic>

#include "astrocal/v1/calibration.grpc.pb.h"
#include "body_budget.h"
#include "session_manager.h"

namespace astrocal::server {

// The service listens before the database is open (so that a port in use is found first); until Attach, every
// call is UNAVAILABLE "starting". Each call's caller is found from its "authorization" metadata and the
// client certificate (auth.h); the session layer decides what it may do.
class CalibrationServiceImpl final : public v1::CalibrationService::Service {
 public:
  // budget: the bytes of messages in flight (limits.max_inflight_body_bytes), shared with REST.
  CalibrationServiceImpl(const Authenticator& authenticator, BodyBudget& budget)
      : authenticator_(authenticator), budget_(budget) {}
  void Attach(SessionManager& manager) { manager_.store(&manager); }

  grpc::Status OpenSession(grpc::ServerContext*, const v1::OpenSessionRequest*,
                           v1::OpenSessionResponse*) override;
  grpc::Status Ingest(grpc::ServerContext*,
                      grpc::ServerReaderWriter<v1::IngestResponse, v1::IngestRequest>*) override;
  grpc::Status FinishSession(grpc::ServerContext*, const v1::FinishSessionRequest*,
                             v1::Calibration*) override;
  grpc::Status CancelSession(grpc::ServerContext*, const v1::CancelSessionRequest*, v1::Progress*) override;
  grpc::Status WatchSession(grpc::ServerContext*, const v1::WatchSessionRequest*,
                            grpc::ServerWriter<v1::Progress>*) override;
  grpc::Status GetSession(grpc::ServerContext*, const v1::GetSessionRequest*, v1::Progress*) override;
  grpc::Status GetCalibration(grpc::ServerContext*, const v1::GetCalibrationRequest*,
                              v1::Calibration*) override;
  grpc::Status ListCalibrations(grpc::ServerContext*, const v1::ListCalibrationsRequest*,
                                v1::ListCalibrationsResponse*) override;
  grpc::Status ListSessions(grpc::ServerContext*, const v1::ListSessionsRequest*,
                            v1::ListSessionsResponse*) override;

 private:
  // The session layer and the caller, or the status to answer (starting, UNAUTHENTICATED); for a long call
  // also the caller as it will be checked again (stream_caller).
  grpc::Status Enter(grpc::ServerContext* ctx, SessionManager** manager, Caller* caller,
                     std::unique_ptr<StreamCaller>* stream_caller = nullptr) const;

  const Authenticator& authenticator_;
  BodyBudget& budget_;
  std::atomic<SessionManager*> manager_{nullptr};
};

// TLS credentials of the gRPC port from the PEM files (with client_ca: client certificates required and
// verified); an error names the file that cannot be read.
Result<std::shared_ptr<grpc::ServerCredentials>> GrpcServerCredentials(const TlsSettings& tls);

// Replaces a status gRPC itself makes without a message (a request that is not a valid protobuf message, for
// example a string field that is not UTF-8: INTERNAL with an empty message) by INVALID_ARGUMENT naming the
// method and what is wrong. Every other status passes as it is.
class StatusMessageInterceptorFactory final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  grpc::experimental::Interceptor* CreateServerInterceptor(grpc::experimental::ServerRpcInfo* info) override;
};

}  // namespace astrocal::server
