#include "grpc_service.h"

#include <fmt/format.h>
#include <grpcpp/security/server_credentials.h>
#include <grpcpp/support/server_interceptor.h>

#include <fstream>
#include <sstream>

#include "status_map.h"

namespace astrocal::server {

namespace {

const Status kStarting = Status(StatusCode::kUnavailable,
                                "astrocal-server is starting (opening its database and recovering the open "
                                "sessions): try again in a moment")
                             .WithReason(reason::kStarting, 1.0);

class StatusMessageInterceptor final : public grpc::experimental::Interceptor {
 public:
  StatusMessageInterceptor(std::string method, Metrics* metrics)
      : method_(std::move(method)), metrics_(metrics) {}
  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    if (methods->QueryInterceptionHookPoint(grpc::experimental::InterceptionHookPoints::PRE_SEND_STATUS)) {
      const grpc::Status st = methods->GetSendStatus();
      if (!st.ok() && st.error_message().empty()) {
        // A request gRPC could not parse: INTERNAL from a synchronous handler, UNIMPLEMENTED from a callback
        // one.
        const bool unparsed = st.error_code() == grpc::StatusCode::INTERNAL ||
                              (st.error_code() == grpc::StatusCode::UNIMPLEMENTED &&
                               method_.rfind("/astrocal.v1.CalibrationService/", 0) == 0);
        methods->ModifySendStatus(
            unparsed
                ? grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                               "the request to " + method_ +
                                   " is not a valid protobuf message of its type (a string field that is not "
                                   "UTF-8, or damaged bytes): nothing was done")
                : grpc::Status(st.error_code(), "gRPC ended " + method_ + " without a message"));
      }
      if (!st.ok() && metrics_ != nullptr)
        metrics_->CountError(GrpcCodeName(methods->GetSendStatus().error_code()), "grpc");
    }
    methods->Proceed();
  }

 private:
  std::string method_;
  Metrics* metrics_;
};

}  // namespace

grpc::experimental::Interceptor* StatusMessageInterceptorFactory::CreateServerInterceptor(
    grpc::experimental::ServerRpcInfo* info) {
  return new StatusMessageInterceptor(info->method() ? info->method() : "?", metrics_);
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

static std::string CertificateSubject(const grpc::CallbackServerContext& ctx) {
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

grpc::Status CalibrationServiceImpl::Enter(grpc::CallbackServerContext* ctx, SessionManager** manager,
                                           Caller* caller,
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

template <typename Response, typename Start>
grpc::ServerUnaryReactor* CalibrationServiceImpl::Unary(grpc::CallbackServerContext* ctx, Response* out,
                                                        Start start) {
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  SessionManager* m;
  Caller caller;
  if (grpc::Status st = Enter(ctx, &m, &caller); !st.ok()) {
    reactor->Finish(st);
    return reactor;
  }
  // The answer comes from a thread of the session layer; the response lives until Finish.
  start(*m, caller, [reactor, out](Result<Response> r) {
    if (!r.ok()) return reactor->Finish(ToGrpc(r.status()));
    *out = std::move(r).value();
    reactor->Finish(grpc::Status::OK);
  });
  return reactor;
}

grpc::ServerUnaryReactor* CalibrationServiceImpl::OpenSession(grpc::CallbackServerContext* ctx,
                                                              const v1::OpenSessionRequest* req,
                                                              v1::OpenSessionResponse* out) {
  return Unary(ctx, out, [req](SessionManager& m, const Caller& caller, auto reply) {
    m.OpenAsync(caller, *req, std::move(reply));
  });
}

grpc::ServerUnaryReactor* CalibrationServiceImpl::FinishSession(grpc::CallbackServerContext* ctx,
                                                                const v1::FinishSessionRequest* req,
                                                                v1::Calibration* out) {
  return Unary(ctx, out, [req](SessionManager& m, const Caller& caller, auto reply) {
    m.FinishAsync(caller, req->session_id(), std::move(reply));
  });
}

grpc::ServerUnaryReactor* CalibrationServiceImpl::CancelSession(grpc::CallbackServerContext* ctx,
                                                                const v1::CancelSessionRequest* req,
                                                                v1::Progress* out) {
  return Unary(ctx, out, [req](SessionManager& m, const Caller& caller, auto reply) {
    m.CancelAsync(caller, req->session_id(), req->reason(), std::move(reply));
  });
}

grpc::ServerUnaryReactor* CalibrationServiceImpl::GetSession(grpc::CallbackServerContext* ctx,
                                                             const v1::GetSessionRequest* req,
                                                             v1::Progress* out) {
  return Unary(ctx, out, [req](SessionManager& m, const Caller& caller, auto reply) {
    m.GetAsync(caller, req->session_id(), std::move(reply));
  });
}

grpc::ServerUnaryReactor* CalibrationServiceImpl::GetSessionHistory(grpc::CallbackServerContext* ctx,
                                                                    const v1::GetSessionHistoryRequest* req,
                                                                    v1::SessionHistory* out) {
  return Unary(ctx, out, [req](SessionManager& m, const Caller& caller, auto reply) {
    m.HistoryAsync(caller, req->session_id(), std::move(reply));
  });
}

grpc::ServerUnaryReactor* CalibrationServiceImpl::GetCalibration(grpc::CallbackServerContext* ctx,
                                                                 const v1::GetCalibrationRequest* req,
                                                                 v1::Calibration* out) {
  return Unary(ctx, out, [req](SessionManager& m, const Caller& caller, auto reply) {
    m.GetCalibrationAsync(caller, req->serial(), req->version(), std::move(reply));
  });
}

grpc::ServerUnaryReactor* CalibrationServiceImpl::GetTypeStatistics(grpc::CallbackServerContext* ctx,
                                                                    const v1::GetTypeStatisticsRequest* req,
                                                                    v1::TypeStatistics* out) {
  return Unary(ctx, out, [req](SessionManager& m, const Caller& caller, auto reply) {
    m.TypeStatisticsAsync(caller, *req, std::move(reply));
  });
}

grpc::ServerUnaryReactor* CalibrationServiceImpl::ListCalibrations(grpc::CallbackServerContext* ctx,
                                                                   const v1::ListCalibrationsRequest* req,
                                                                   v1::ListCalibrationsResponse* out) {
  return Unary(ctx, out, [req](SessionManager& m, const Caller& caller, auto reply) {
    m.ListCalibrationsAsync(caller, req->serial(), std::move(reply));
  });
}

grpc::ServerUnaryReactor* CalibrationServiceImpl::ListSessions(grpc::CallbackServerContext* ctx,
                                                               const v1::ListSessionsRequest* req,
                                                               v1::ListSessionsResponse* out) {
  return Unary(ctx, out, [req](SessionManager& m, const Caller& caller, auto reply) {
    m.ListAsync(caller, *req, std::move(reply));
  });
}

namespace {

// A station's stream of packets: one packet at a time (the next is read once the last one's acknowledgement
// is written), each handed to the session layer, whose answer is written back. No thread waits for it.
class IngestReactor final : public grpc::ServerBidiReactor<v1::IngestRequest, v1::IngestResponse> {
 public:
  IngestReactor(SessionManager* manager, std::unique_ptr<StreamCaller> who, BodyBudget& budget)
      : manager_(manager), who_(std::move(who)), budget_(budget) {
    StartRead(&request_);
  }
  void OnReadDone(bool ok) override {
    if (!ok) return Finish(grpc::Status::OK);  // the station is done writing (or gone)
    // A token removed from the tokens file (SIGHUP) is refused on its stream's next packet.
    auto current = who_->Current();
    if (!current.ok()) return Finish(ToGrpc(current.status()));
    // The packet's share of the bodies in flight, while it is checked and stored.
    auto share = std::make_shared<BodyBudget::Share>(budget_.Open());
    if (!share->Grow(static_cast<int64_t>(request_.ByteSizeLong())))
      return Finish(
          ToGrpc(Status(StatusCode::kResourceExhausted,
                        fmt::format("the server holds {} MiB of request bodies already, its budget "
                                    "(limits.max_inflight_body_bytes): packet {} is not stored; send it "
                                    "again in a moment",
                                    budget_.limit() >> 20, request_.sequence()))
                     .WithReason(reason::kOverloaded, 1.0)));
    // request_ stays as it is until the answer (the layer reads it till then); the next packet is read into
    // it, and the answer written from response_, both reused, so that a packet allocates no message.
    manager_->IngestAsync(*current, request_, [this, share](Result<SessionManager::IngestAck> r) {
      // A refused packet ends the stream with its status; everything acknowledged before it stays.
      if (!r.ok()) return Finish(ToGrpc(r.status()));
      SessionManager::FillResponse(*r, &response_);
      StartWrite(&response_);
    });
  }
  void OnWriteDone(bool ok) override {
    if (!ok) return Finish(grpc::Status(grpc::StatusCode::CANCELLED, "the station went away"));
    request_.Clear();
    StartRead(&request_);
  }
  void OnDone() override { delete this; }

 private:
  SessionManager* manager_;
  std::unique_ptr<StreamCaller> who_;
  BodyBudget& budget_;
  v1::IngestRequest request_;
  v1::IngestResponse response_;
};

// A watch: each new progress of the session is written once the one before has been (a slow watcher gets the
// latest, not every one); the watch ends after the session's leaving OPEN, or with UNAVAILABLE after a final
// event when the server stops. Its state outlives the reactor: a publication under way may still call it.
// What to do is decided under the state's lock, and done (StartWrite, Finish) outside it.
class WatchReactor final : public grpc::ServerWriteReactor<v1::Progress> {
 public:
  struct State : CalibrationServiceImpl::WatchState {
    WatchReactor* reactor = nullptr;  // null once the call is done
  };
  WatchReactor(SessionManager* manager, std::unique_ptr<StreamCaller> who)
      : manager_(manager), who_(std::move(who)), state_(std::make_shared<State>()) {
    state_->reactor = this;
    state_->check = [this] { return CheckCallerLocked(); };
  }
  void Start(const std::string& id) {
    auto current = who_->Current();
    if (!current.ok()) return Do(EndLocked(ToGrpc(current.status())));
    std::weak_ptr<State> weak = state_;
    auto token = manager_->Watch(*current, id, [weak](const PublishedProgress& p, bool last) {
      auto state = weak.lock();
      if (!state) return;
      std::unique_lock<std::mutex> lock(state->mutex);
      if (!state->reactor) return;
      WatchReactor* r = state->reactor;
      const Step step = r->OnProgressLocked(p, last);
      lock.unlock();
      r->Do(step);
    });
    std::unique_lock<std::mutex> lock(state_->mutex);
    if (!token.ok()) {
      const Step step = EndLocked(ToGrpc(token.status()));
      lock.unlock();
      return Do(step);
    }
    token_ = *token;
  }
  void OnWriteDone(bool ok) override {
    std::unique_lock<std::mutex> lock(state_->mutex);
    writing_ = false;
    const Step step =
        ok ? NextLocked() : EndLocked(grpc::Status(grpc::StatusCode::CANCELLED, "the watcher went away"));
    lock.unlock();
    Do(step);
  }
  void OnCancel() override {
    std::unique_lock<std::mutex> lock(state_->mutex);
    const Step step = EndLocked(grpc::Status(grpc::StatusCode::CANCELLED, "the watcher went away"));
    lock.unlock();
    Do(step);
  }
  void OnDone() override {
    {
      std::lock_guard<std::mutex> lock(state_->mutex);
      state_->reactor = nullptr;
      state_->check = nullptr;
      state_->done = true;
    }
    manager_->Unwatch(token_);
    delete this;
  }
  std::shared_ptr<CalibrationServiceImpl::WatchState> state() const { return state_; }

 private:
  // What to do once the lock is let go.
  struct Step {
    bool write = false;
    std::optional<grpc::Status> finish;
  };
  // The ticker's, under the state's lock: a revoked token's watch ends.
  std::function<void()> CheckCallerLocked() {
    auto current = who_->Current();
    if (current.ok()) return {};
    const Step step = EndLocked(ToGrpc(current.status()));
    return [this, step] { Do(step); };
  }
  Step OnProgressLocked(const PublishedProgress& p, bool last) {
    if (p.progress && p.version > latest_.version) latest_ = p;
    if (last) ending_ = true;
    // The server stops: a final event (the progress as it is), then UNAVAILABLE.
    if (last && manager_->shutting_down()) final_event_ = true;
    return NextLocked();
  }
  Step NextLocked() {
    Step step;
    if (writing_ || finished_) return step;
    if (latest_.progress && (latest_.version > written_ || final_event_)) {
      final_event_ = false;
      written_ = latest_.version;
      response_ = *latest_.progress;
      writing_ = true;
      step.write = true;
      return step;
    }
    if (pending_finish_) return EndLocked(*pending_finish_);
    if (ending_)
      return EndLocked(manager_->shutting_down()
                           ? grpc::Status(grpc::StatusCode::UNAVAILABLE,
                                          "astrocal-server is stopping: watch again when it is back")
                           : grpc::Status::OK);
    return step;
  }
  // Finish once no write is under way (else after it).
  Step EndLocked(const grpc::Status& st) {
    Step step;
    if (finished_) return step;
    if (writing_) {
      if (!pending_finish_) pending_finish_ = st;
      return step;
    }
    finished_ = true;
    step.finish = st;
    return step;
  }
  void Do(const Step& step) {
    if (step.write) StartWrite(&response_);
    if (step.finish) Finish(*step.finish);  // nothing of this reactor is touched after it
  }
  SessionManager* manager_;
  std::unique_ptr<StreamCaller> who_;
  std::shared_ptr<State> state_;
  SessionManager::WatchToken token_;
  PublishedProgress latest_;
  uint64_t written_ = 0;
  bool writing_ = false, ending_ = false, finished_ = false, final_event_ = false;
  std::optional<grpc::Status> pending_finish_;
  v1::Progress response_;
};

}  // namespace

grpc::ServerBidiReactor<v1::IngestRequest, v1::IngestResponse>* CalibrationServiceImpl::Ingest(
    grpc::CallbackServerContext* ctx) {
  SessionManager* m;
  Caller caller;
  std::unique_ptr<StreamCaller> who;
  if (grpc::Status st = Enter(ctx, &m, &caller, &who); !st.ok()) {
    // A reactor that only answers the refusal.
    class Refused final : public grpc::ServerBidiReactor<v1::IngestRequest, v1::IngestResponse> {
     public:
      explicit Refused(const grpc::Status& st) { Finish(st); }
      void OnDone() override { delete this; }
    };
    return new Refused(st);
  }
  return new IngestReactor(m, std::move(who), budget_);
}

grpc::ServerWriteReactor<v1::Progress>* CalibrationServiceImpl::WatchSession(
    grpc::CallbackServerContext* ctx, const v1::WatchSessionRequest* req) {
  SessionManager* m;
  Caller caller;
  std::unique_ptr<StreamCaller> who;
  if (grpc::Status st = Enter(ctx, &m, &caller, &who); !st.ok()) {
    class Refused final : public grpc::ServerWriteReactor<v1::Progress> {
     public:
      explicit Refused(const grpc::Status& st) { Finish(st); }
      void OnDone() override { delete this; }
    };
    return new Refused(st);
  }
  auto* reactor = new WatchReactor(m, std::move(who));
  {
    std::lock_guard<std::mutex> lock(watches_mutex_);
    watches_.push_back(reactor->state());
  }
  reactor->Start(req->session_id());
  return reactor;
}

CalibrationServiceImpl::CalibrationServiceImpl(const Authenticator& authenticator, BodyBudget& budget)
    : authenticator_(authenticator), budget_(budget), ticker_([this] { TickWatches(); }) {}

CalibrationServiceImpl::~CalibrationServiceImpl() {
  {
    std::lock_guard<std::mutex> lock(watches_mutex_);
    ticker_stop_ = true;
  }
  ticker_cv_.notify_all();
  ticker_.join();
}

void CalibrationServiceImpl::TickWatches() {
  std::unique_lock<std::mutex> lock(watches_mutex_);
  while (!ticker_stop_) {
    ticker_cv_.wait_for(lock, std::chrono::milliseconds(500), [&] { return ticker_stop_; });
    std::vector<std::shared_ptr<WatchState>> all;
    all.swap(watches_);
    lock.unlock();
    std::vector<std::shared_ptr<WatchState>> live;
    for (auto& w : all) {  // a call done leaves the list; the others check their caller again
      std::function<void()> then;
      {
        std::lock_guard<std::mutex> state_lock(w->mutex);
        if (w->done) continue;
        if (w->check) then = w->check();
      }
      if (then) then();
      live.push_back(w);
    }
    lock.lock();
    watches_.insert(watches_.end(), live.begin(), live.end());
  }
}

}  // namespace astrocal::server
