#include "grpc_service.h"

#include <grpcpp/support/server_interceptor.h>

#include "status_map.h"

namespace astrocal::server {

namespace {

template <typename T>
grpc::Status Reply(Result<T>&& r, T* out) {
  if (!r.ok()) return ToGrpc(r.status());
  *out = std::move(r).value();
  return grpc::Status::OK;
}

const grpc::Status kStarting(grpc::StatusCode::UNAVAILABLE,
                             "astrocal-server is starting (opening its database and recovering the open "
                             "sessions): try again in a moment");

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

grpc::Status CalibrationServiceImpl::OpenSession(grpc::ServerContext*, const v1::OpenSessionRequest* req,
                                                 v1::OpenSessionResponse* out) {
  SessionManager* m = manager_.load();
  if (m == nullptr) return kStarting;
  return Reply(m->Open(*req), out);
}

grpc::Status CalibrationServiceImpl::Ingest(
    grpc::ServerContext* ctx, grpc::ServerReaderWriter<v1::IngestResponse, v1::IngestRequest>* stream) {
  SessionManager* m = manager_.load();
  if (m == nullptr) return kStarting;
  v1::IngestRequest req;
  while (!ctx->IsCancelled() && stream->Read(&req)) {
    auto a = m->Ingest(req);
    // A refused packet ends the stream with its status; everything acknowledged before it stays.
    if (!a.ok()) return ToGrpc(a.status());
    if (!stream->Write(*a)) break;
  }
  return grpc::Status::OK;
}

grpc::Status CalibrationServiceImpl::FinishSession(grpc::ServerContext*, const v1::FinishSessionRequest* req,
                                                   v1::Calibration* out) {
  SessionManager* m = manager_.load();
  if (m == nullptr) return kStarting;
  return Reply(m->Finish(req->session_id()), out);
}

grpc::Status CalibrationServiceImpl::CancelSession(grpc::ServerContext*, const v1::CancelSessionRequest* req,
                                                   v1::Progress* out) {
  SessionManager* m = manager_.load();
  if (m == nullptr) return kStarting;
  return Reply(m->Cancel(req->session_id(), req->reason()), out);
}

grpc::Status CalibrationServiceImpl::WatchSession(grpc::ServerContext* ctx,
                                                  const v1::WatchSessionRequest* req,
                                                  grpc::ServerWriter<v1::Progress>* writer) {
  SessionManager* m = manager_.load();
  if (m == nullptr) return kStarting;
  uint64_t seen = 0;
  while (!ctx->IsCancelled()) {
    v1::Progress p;
    auto r = m->WaitForProgress(req->session_id(), &seen, std::chrono::milliseconds(500), &p);
    if (!r.ok()) return ToGrpc(r.status());
    if (*r == SessionManager::WaitResult::kTimeout) continue;  // nothing new: nothing sent
    if (!writer->Write(p)) break;
    if (*r == SessionManager::WaitResult::kStopping)
      return {grpc::StatusCode::UNAVAILABLE, "astrocal-server is stopping: watch again when it is back"};
    if (p.state() != v1::OPEN) break;  // the session has ended: so does the watch
  }
  return grpc::Status::OK;
}

grpc::Status CalibrationServiceImpl::GetSession(grpc::ServerContext*, const v1::GetSessionRequest* req,
                                                v1::Progress* out) {
  SessionManager* m = manager_.load();
  if (m == nullptr) return kStarting;
  return Reply(m->Get(req->session_id()), out);
}

grpc::Status CalibrationServiceImpl::GetCalibration(grpc::ServerContext*,
                                                    const v1::GetCalibrationRequest* req,
                                                    v1::Calibration* out) {
  SessionManager* m = manager_.load();
  if (m == nullptr) return kStarting;
  return Reply(m->GetCalibration(req->serial(), req->version()), out);
}

grpc::Status CalibrationServiceImpl::ListCalibrations(grpc::ServerContext*,
                                                      const v1::ListCalibrationsRequest* req,
                                                      v1::ListCalibrationsResponse* out) {
  SessionManager* m = manager_.load();
  if (m == nullptr) return kStarting;
  return Reply(m->ListCalibrations(req->serial()), out);
}

grpc::Status CalibrationServiceImpl::ListSessions(grpc::ServerContext*, const v1::ListSessionsRequest*,
                                                  v1::ListSessionsResponse* out) {
  SessionManager* m = manager_.load();
  if (m == nullptr) return kStarting;
  return Reply(m->List(), out);
}

}  // namespace astrocal::server
