#include "grpc_service.h"

namespace astrocal::server {

grpc::Status ToGrpc(const Outcome& o) {
  switch (o.code) {
    case Code::kOk:
      return grpc::Status::OK;
    case Code::kInvalidArgument:
      return {grpc::StatusCode::INVALID_ARGUMENT, o.message};
    case Code::kFailedPrecondition:
      return {grpc::StatusCode::FAILED_PRECONDITION, o.message};
    case Code::kNotFound:
      return {grpc::StatusCode::NOT_FOUND, o.message};
    case Code::kAlreadyExists:
      return {grpc::StatusCode::ALREADY_EXISTS, o.message};
    case Code::kResourceExhausted:
      return {grpc::StatusCode::RESOURCE_EXHAUSTED, o.message};
    case Code::kUnavailable:
      return {grpc::StatusCode::UNAVAILABLE, o.message};
    case Code::kInternal:
      return {grpc::StatusCode::INTERNAL, o.message};
  }
  return {grpc::StatusCode::UNKNOWN, o.message};
}

namespace {

template <typename T>
grpc::Status Reply(Answer<T>&& a, T* out) {
  if (a.outcome.ok()) *out = std::move(a.value);
  return ToGrpc(a.outcome);
}

const grpc::Status kStarting(grpc::StatusCode::UNAVAILABLE,
                             "astrocal-server is starting (opening its database and recovering the open "
                             "sessions): try again in a moment");

}  // namespace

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
    if (!a.outcome.ok()) return ToGrpc(a.outcome);
    if (!stream->Write(a.value)) break;
  }
  return grpc::Status::OK;
}

grpc::Status CalibrationServiceImpl::FinishSession(grpc::ServerContext*, const v1::FinishSessionRequest* req,
                                                   v1::Calibration* out) {
  SessionManager* m = manager_.load();
  if (m == nullptr) return kStarting;
  return Reply(m->Finish(req->session_id()), out);
}

grpc::Status CalibrationServiceImpl::WatchSession(grpc::ServerContext* ctx,
                                                  const v1::WatchSessionRequest* req,
                                                  grpc::ServerWriter<v1::Progress>* writer) {
  SessionManager* m = manager_.load();
  if (m == nullptr) return kStarting;
  uint64_t seen = 0;
  while (!ctx->IsCancelled()) {
    v1::Progress p;
    const Outcome o = m->WaitForProgress(req->session_id(), &seen, std::chrono::milliseconds(500), &p);
    if (!o.ok()) return ToGrpc(o);
    if (!writer->Write(p)) break;
    if (p.state() != kStateOpen) break;  // the session has ended: so does the watch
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
