// gRPC handlers (DESIGN habit 9: each parses, calls one SessionManager function, maps its status).
#pragma once

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <condition_variable>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

#include "astrocal/v1/calibration.grpc.pb.h"
#include "body_budget.h"
#include "session_manager.h"

namespace astrocal::server {

// The service on gRPC's callback API (issue 24: a stream or a watch waits without holding a thread). It
// listens before the database is open (so that a port in use is found first); until Attach, every call is
// UNAVAILABLE "starting". Each call's caller is found from its "authorization" metadata and the client
// certificate (auth.h); the session layer decides what it may do, and answers through the call's reactor.
class CalibrationServiceImpl final : public v1::CalibrationService::CallbackService {
 public:
  // budget: the bytes of messages in flight (limits.max_inflight_body_bytes), shared with REST.
  CalibrationServiceImpl(const Authenticator& authenticator, BodyBudget& budget);
  ~CalibrationServiceImpl() override;
  void Attach(SessionManager& manager) { manager_.store(&manager); }

  // What the ticker knows of an open watch: `check` (under `mutex`) finds whether its token was revoked and
  // returns what ends the watch then, to run once the lock is let go.
  struct WatchState {
    std::mutex mutex;
    std::function<std::function<void()>()> check;
    bool done = false;
  };

  grpc::ServerUnaryReactor* OpenSession(grpc::CallbackServerContext*, const v1::OpenSessionRequest*,
                                        v1::OpenSessionResponse*) override;
  grpc::ServerBidiReactor<v1::IngestRequest, v1::IngestResponse>* Ingest(
      grpc::CallbackServerContext*) override;
  grpc::ServerUnaryReactor* FinishSession(grpc::CallbackServerContext*, const v1::FinishSessionRequest*,
                                          v1::Calibration*) override;
  grpc::ServerUnaryReactor* CancelSession(grpc::CallbackServerContext*, const v1::CancelSessionRequest*,
                                          v1::Progress*) override;
  grpc::ServerWriteReactor<v1::Progress>* WatchSession(grpc::CallbackServerContext*,
                                                       const v1::WatchSessionRequest*) override;
  grpc::ServerUnaryReactor* GetSession(grpc::CallbackServerContext*, const v1::GetSessionRequest*,
                                       v1::Progress*) override;
  grpc::ServerUnaryReactor* GetSessionHistory(grpc::CallbackServerContext*,
                                              const v1::GetSessionHistoryRequest*,
                                              v1::SessionHistory*) override;
  grpc::ServerUnaryReactor* GetTypeStatistics(grpc::CallbackServerContext*,
                                              const v1::GetTypeStatisticsRequest*,
                                              v1::TypeStatistics*) override;
  grpc::ServerUnaryReactor* GetCalibration(grpc::CallbackServerContext*, const v1::GetCalibrationRequest*,
                                           v1::Calibration*) override;
  grpc::ServerUnaryReactor* ListCalibrations(grpc::CallbackServerContext*, const v1::ListCalibrationsRequest*,
                                             v1::ListCalibrationsResponse*) override;
  grpc::ServerUnaryReactor* ListSessions(grpc::CallbackServerContext*, const v1::ListSessionsRequest*,
                                         v1::ListSessionsResponse*) override;

 private:
  // The session layer and the caller, or the status to answer (starting, UNAUTHENTICATED); for a long call
  // also the caller as it will be checked again (stream_caller).
  grpc::Status Enter(grpc::CallbackServerContext* ctx, SessionManager** manager, Caller* caller,
                     std::unique_ptr<StreamCaller>* stream_caller = nullptr) const;
  // A unary call answered by the session layer: `start` gets the caller and a reply that fills *out and
  // finishes the call.
  template <typename Response, typename Start>
  grpc::ServerUnaryReactor* Unary(grpc::CallbackServerContext* ctx, Response* out, Start start);

  // Every half second the open watches check their caller (a revoked token's watch ends within a second).
  void TickWatches();

  const Authenticator& authenticator_;
  BodyBudget& budget_;
  std::atomic<SessionManager*> manager_{nullptr};
  std::mutex watches_mutex_;
  std::condition_variable ticker_cv_;
  bool ticker_stop_ = false;
  std::vector<std::shared_ptr<WatchState>> watches_;
  std::thread ticker_;  // last: started once the rest is made
};

// TLS credentials of the gRPC port from the PEM files (with client_ca: client certificates required and
// verified); an error names the file that cannot be read.
Result<std::shared_ptr<grpc::ServerCredentials>> GrpcServerCredentials(const TlsSettings& tls);

// Replaces a status gRPC itself makes without a message (a request that is not a valid protobuf message, for
// example a string field that is not UTF-8: INTERNAL with an empty message) by INVALID_ARGUMENT naming the
// method and what is wrong. Every other status passes as it is.
// And counts every call that ends with an error in `metrics` (astrocal_errors_total, transport "grpc"), by
// the status it leaves with: refused opens, NOT_FOUND, UNAUTHENTICATED as much as a failed solve.
class StatusMessageInterceptorFactory final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  explicit StatusMessageInterceptorFactory(Metrics* metrics) : metrics_(metrics) {}
  grpc::experimental::Interceptor* CreateServerInterceptor(grpc::experimental::ServerRpcInfo* info) override;

 private:
  Metrics* metrics_;
};

}  // namespace astrocal::server
