// gRPC handlers (DESIGN habit 9: each parses, calls one SessionManager function, maps its status).
#pragma once

#include <grpcpp/grpcpp.h>

#include <atomic>

#include "astrocal/v1/calibration.grpc.pb.h"
#include "session_manager.h"

namespace astrocal::server {

// The service listens before the database is open (so that a port in use is found first); until Attach, every
// call is UNAVAILABLE "starting".
class CalibrationServiceImpl final : public v1::CalibrationService::Service {
 public:
  CalibrationServiceImpl() = default;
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
  std::atomic<SessionManager*> manager_{nullptr};
};

// Replaces a status gRPC itself makes without a message (a request that is not a valid protobuf message, for
// example a string field that is not UTF-8: INTERNAL with an empty message) by INVALID_ARGUMENT naming the
// method and what is wrong. Every other status passes as it is.
class StatusMessageInterceptorFactory final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  grpc::experimental::Interceptor* CreateServerInterceptor(grpc::experimental::ServerRpcInfo* info) override;
};

}  // namespace astrocal::server
