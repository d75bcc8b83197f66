// The session layer's frame: its pools, the registry, the way a task gets a session to itself, the
// synchronous forms of the operations, and OpenSession.
#include "session_manager.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <future>
#include <random>

#include "astrocal/adapter/convert.h"
#include "astrocal/core/so3.h"
#include "ownership.h"
#include "session_support.h"
#include "status_map.h"

namespace astrocal::server {

namespace {

constexpr size_t kMaxSessionKeyBytes = 128;
constexpr int kRequestThreads = 4;

int Cores() {
  return std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
}

std::string NewSessionId() {
  static std::mutex mutex;
  static std::mt19937_64 rng(std::random_device{}());
  std::lock_guard<std::mutex> lock(mutex);
  return fmt::format("s-{:016x}", rng());
}

bool PrintableAscii(const std::string& s) {
  for (const char c : s)
    if (c < 0x20 || c > 0x7e) return false;
  return true;
}

// The synchronous form of an asynchronous operation: waits for its one reply.
template <typename T, typename Start>
Result<T> Wait(Start start) {
  auto promise = std::make_shared<std::promise<Result<T>>>();
  auto answer = promise->get_future();
  start([promise](Result<T> r) { promise->set_value(std::move(r)); });
  return answer.get();
}

}  // namespace

SessionManager::SessionManager(Storage& storage, ServerConfig config, Metrics& metrics)
    : storage_(storage),
      ownership_(Ownership::For(storage)),
      config_(std::move(config)),
      metrics_(metrics),
      places_(config_.limits.max_open_sessions, config_.limits.max_open_sessions_per_caller,
              !config_.tokens_file.empty(), config_.limits.abandon_after_s, &metrics_.open_sessions),
      workers_(Cores(), "astrocal-strand"),
      // The solves give way to the packets and reads (nice 10), so that a node busy solving still
      // acknowledges in time. Not SCHED_IDLE, although it measured better (docs/PERFORMANCE.md): a solve
      // thread holds locks the packets need too (malloc's arenas, a strand's, the pools'), and starved in
      // SCHED_IDLE on a saturated node it would hold them up as long.
      solves_(Cores(), "astrocal-solve", 10),
      requests_(kRequestThreads, "astrocal-request") {}

SessionManager::~SessionManager() {
  Shutdown();
  // What is under way finishes (every reply is called), then the pools end.
  for (int i = 0; i < 500 && in_flight_.load() > 0; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  workers_.Stop();
  solves_.Stop();
  requests_.Stop();
}

void SessionManager::Shutdown() {
  if (shutting_down_.exchange(true)) return;
  {
    std::lock_guard<std::mutex> lock(background_mutex_);
    background_cv_.notify_all();
  }
  if (background_.joinable() && background_.get_id() != std::this_thread::get_id()) background_.join();
  std::vector<std::shared_ptr<Session>> all;
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    for (auto& [id, s] : sessions_) all.push_back(s);
  }
  for (auto& s : all) s->EndWatches();
  NotifyAnyWatchers();
}

void SessionManager::WaitUntilIdle() {
  // A task that starts another counts it before it ends (a commit its refresh, a refresh the next), so the
  // count seen at zero twice, a little apart, is a layer at rest.
  for (int quiet = 0; quiet < 2;) {
    std::this_thread::sleep_for(std::chrono::microseconds(50));
    quiet = in_flight_.load() == 0 ? quiet + 1 : 0;
  }
}

// --- the registry and a session to oneself
// ------------------------------------------------------------------

std::shared_ptr<Session> SessionManager::Find(const std::string& id) {
  std::lock_guard<std::mutex> lock(sessions_mutex_);
  auto it = sessions_.find(id);
  return it == sessions_.end() ? nullptr : it->second;
}

std::shared_ptr<Session> SessionManager::Adopt(std::shared_ptr<Session> s) {
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    auto [it, inserted] = sessions_.emplace(s->id(), s);
    if (!inserted) return it->second;
  }
  NotifyAnyWatchers();
  return s;
}

Result<std::shared_ptr<Session>> SessionManager::FindFor(const Caller& caller, Action action,
                                                         const std::string& id) {
  auto s = Find(id);
  if (!s) {  // an ended session (it leaves memory), or one made through another server: as stored
    auto r = storage_.GetSession(id);
    if (r.ok())
      s = Adopt(Loaded(*r));
    else if (r.status().code() != StatusCode::kNotFound)
      return StorageFailure(r.status(), "session " + Quoted(id) + " could not be read", "try again");
  }
  if (!s) {
    // An operator may not write any session: that, rather than whether this one exists.
    static const std::string kNobody;
    if (caller.role == Role::kOperator && action != Action::kReadSession)
      return Check(caller, action, &kNobody, "session " + Quoted(id));
    return Status(StatusCode::kNotFound, fmt::format("no session {}", Quoted(id)));
  }
  if (Status st = Check(caller, action, &s->owner(), "session " + id); !st.ok()) return st;
  return s;
}

void SessionManager::WithSession(const Caller& caller, Action action, const std::string& id,
                                 std::function<void(Result<std::shared_ptr<Session>>)> body) {
  if (auto s = Find(id)) {  // in memory: no storage to wait for
    if (Status st = Check(caller, action, &s->owner(), "session " + id); !st.ok()) return body(st);
    return body(std::move(s));
  }
  ++in_flight_;
  requests_.Post([this, caller, action, id, body = std::move(body)] {
    body(FindFor(caller, action, id));
    --in_flight_;
  });
}

void SessionManager::Exclusive(const std::shared_ptr<Session>& s, std::function<void()> task) {
  ExclusiveUntil(s, [task = std::move(task)](Release release) {
    task();
    release();
  });
}

void SessionManager::ExclusiveUntil(const std::shared_ptr<Session>& s, std::function<void(Release)> task) {
  ++in_flight_;
  s->strand().Post([this, s, task = std::move(task)]() mutable {
    s->strand().Hold();
    requests_.Post([this, s, task = std::move(task)] {
      task([this, s] { s->strand().Resume([this] { --in_flight_; }); });
    });
  });
}

CalibrationOptions SessionManager::JobOptions() const {
  CalibrationOptions o;
  o.estimator.kind = config_.estimator;
  o.acceptance = config_.acceptance;
  return o;
}

Vector3d SessionManager::PlannerTarget(const std::string& stored_header) const {
  v1::SessionHeader h;
  Vector3d arcsec = config_.planner_target_sigma_arcsec;
  if (h.ParseFromString(stored_header) && h.target_sigma_arcsec_size() == 1)
    arcsec = Vector3d::Constant(h.target_sigma_arcsec(0));
  else if (h.target_sigma_arcsec_size() == 3)
    arcsec = Vector3d(h.target_sigma_arcsec(0), h.target_sigma_arcsec(1), h.target_sigma_arcsec(2));
  return arcsec * so3::kArcsecToRad;
}

void SessionManager::Publish(Session& s) {
  s.set_open_here(s.held && s.record.state == kStateOpen);
  s.Publish(SharedProgressOf(s), s.record.state != kStateOpen);
  NotifyAnyWatchers();
}

// --- the synchronous forms
// ----------------------------------------------------------------------------------

Result<v1::OpenSessionResponse> SessionManager::Open(const Caller& caller,
                                                     const v1::OpenSessionRequest& req) {
  return Wait<v1::OpenSessionResponse>([&](auto reply) { OpenAsync(caller, req, std::move(reply)); });
}
Result<v1::IngestResponse> SessionManager::Ingest(const Caller& caller, const v1::IngestRequest& packet) {
  Result<IngestAck> ack = Wait<IngestAck>([&](auto reply) { IngestAsync(caller, packet, std::move(reply)); });
  if (!ack.ok()) return ack.status();
  v1::IngestResponse out;
  FillResponse(*ack, &out);
  return out;
}
Result<v1::Calibration> SessionManager::Finish(const Caller& caller, const std::string& id) {
  return Wait<v1::Calibration>([&](auto reply) { FinishAsync(caller, id, std::move(reply)); });
}
Result<v1::Progress> SessionManager::Cancel(const Caller& caller, const std::string& id,
                                            const std::string& reason) {
  return Wait<v1::Progress>([&](auto reply) { CancelAsync(caller, id, reason, std::move(reply)); });
}
Result<v1::Progress> SessionManager::Get(const Caller& caller, const std::string& id) {
  return Wait<v1::Progress>([&](auto reply) { GetAsync(caller, id, std::move(reply)); });
}
Result<v1::SessionHistory> SessionManager::History(const Caller& caller, const std::string& id) {
  return Wait<v1::SessionHistory>([&](auto reply) { HistoryAsync(caller, id, std::move(reply)); });
}
Result<v1::ListSessionsResponse> SessionManager::List(const Caller& caller,
                                                      const v1::ListSessionsRequest& req) {
  return Wait<v1::ListSessionsResponse>([&](auto reply) { ListAsync(caller, req, std::move(reply)); });
}
Result<v1::Calibration> SessionManager::GetCalibration(const Caller& caller, const std::string& serial,
                                                       int version) {
  return Wait<v1::Calibration>(
      [&](auto reply) { GetCalibrationAsync(caller, serial, version, std::move(reply)); });
}
Result<v1::ListCalibrationsResponse> SessionManager::ListCalibrations(const Caller& caller,
                                                                      const std::string& serial) {
  return Wait<v1::ListCalibrationsResponse>(
      [&](auto reply) { ListCalibrationsAsync(caller, serial, std::move(reply)); });
}
Result<v1::TypeStatistics> SessionManager::GetTypeStatistics(const Caller& caller,
                                                             const v1::GetTypeStatisticsRequest& req) {
  return Wait<v1::TypeStatistics>([&](auto reply) { TypeStatisticsAsync(caller, req, std::move(reply)); });
}

// --- OpenSession
// --------------------------------------------------------------------------------------------

void SessionManager::OpenAsync(const Caller& caller, v1::OpenSessionRequest req,
                               Reply<v1::OpenSessionResponse> reply) {
  const std::string& key = req.session_key();
  if (caller.role == Role::kOperator)
    return reply(Check(caller, Action::kOpenSession, nullptr, "open of key " + Quoted(key)));
  if (key.empty())
    return reply(InvalidArgument("session_key is empty: choose one per session and reuse it on retries"));
  if (key.size() > kMaxSessionKeyBytes || !PrintableAscii(key))
    return reply(InvalidArgument(fmt::format("session_key {} must be 1 to {} printable ASCII characters",
                                             Quoted(key), kMaxSessionKeyBytes)));
  ++in_flight_;
  requests_.Post([this, caller, req = std::move(req), reply = std::move(reply)] {
    std::shared_ptr<Session> known;
    auto answer = OpenBlocking(caller, req, &known);
    if (!known) {  // answered: a new session, or a refusal
      reply(std::move(answer));
      --in_flight_;
      return;
    }
    // A known key: the rest is the session's to do (taken over from another server, opened again).
    Exclusive(known, [this, s = known, caller, reply] {
      const auto answer_now = [&]() -> Result<v1::OpenSessionResponse> {
        if (Status st = Check(caller, Action::kOpenSession, &s->owner(), "open of session " + s->id());
            !st.ok())
          return st;
        // Through another server until now (a station that failed over): taken over once that server is gone.
        if (Status st = Hold(*s); !st.ok()) {
          return st;
        }
        if (s->record.state == kStateAbandoned || s->record.state == kStateNeedsRepair) {
          // Opened again: the job comes back from storage (a session that needs repair, once it can be
          // replayed).
          auto place = places_.Take(s->owner());
          if (!place.ok()) {
            return place.status();
          }
          const std::string was = s->record.state;
          Status st = RebuildJob(*s);
          if (!st.ok() && was == kStateNeedsRepair)
            st = FailedPrecondition(
                     fmt::format("session {} needs repair ({}); it cannot be streamed until it is "
                                 "repaired: {}",
                                 s->id(), s->record.state_reason, st.message()))
                     .WithReason(reason::kNeedsRepair);
          if (st.ok()) {
            st = storage_.SetSessionState(s->id(), kStateOpen, "", "");
            if (!st.ok()) st = StorageFailure(st, "the session could not be opened again", "try again");
          }
          if (!st.ok()) {
            ReleaseJob(*s);
            return st;  // the place goes back with `place`
          }
          s->Become(kStateOpen, "", std::move(place).value());
          s->last_activity = Clock::now();
          s->last_activity_ns = s->last_activity.time_since_epoch().count();
          s->stalled_asked = false;
          s->abandon_asked = false;
          Publish(*s);
          spdlog::info("session {} ({}): opened again by {} after it was {}; resume after {}", s->id(),
                       s->record.serial, caller.ToString(), was == kStateAbandoned ? "abandoned" : "repaired",
                       s->record.last_sequence);
        }
        v1::OpenSessionResponse out;
        out.set_session_id(s->id());
        out.set_created(false);
        out.set_last_acknowledged_sequence(s->record.last_sequence);
        out.set_state(ToProtoState(s->record.state));
        if (s->record.last_sample_k) out.set_last_sample_k(*s->record.last_sample_k);
        if (s->record.last_epoch_n) out.set_last_epoch_n(*s->record.last_epoch_n);
        return out;
      };
      reply(answer_now());
    });
    --in_flight_;
  });
}

Result<v1::OpenSessionResponse> SessionManager::OpenBlocking(const Caller& caller,
                                                             const v1::OpenSessionRequest& req,
                                                             std::shared_ptr<Session>* opened) {
  const std::string& key = req.session_key();
  auto device = adapter::FromProto(req.header());
  if (!device.ok()) return device.status();
  // The planner's target is kept with the session's header (so that a restart plans to it too).
  const int targets = req.target_sigma_arcsec_size();
  if (targets != 0 && targets != 1 && targets != 3)
    return InvalidArgument(
        fmt::format("target_sigma_arcsec must have 1 number (every angle) or 3 (ψ, ϑ, γ), got {}", targets));
  for (int i = 0; i < targets; ++i)
    if (!(std::isfinite(req.target_sigma_arcsec(i)) && req.target_sigma_arcsec(i) >= 0.0 &&
          req.target_sigma_arcsec(i) <= 3600.0))
      return InvalidArgument(fmt::format("target_sigma_arcsec[{}] = {} must be in [0, 3600] (0: no target)",
                                         i, req.target_sigma_arcsec(i)));
  v1::SessionHeader stored_header = req.header();
  stored_header.clear_target_sigma_arcsec();  // only the request's, checked above, is kept
  if (targets > 0) *stored_header.mutable_target_sigma_arcsec() = req.target_sigma_arcsec();
  const std::string header = stored_header.SerializeAsString();

  // open_mutex_ guards only what must be exact: a new key's creation (so that two opens of one new key make
  // one session, and a second open finds it registered). It is never held while a session's strand is waited
  // for or a session replayed, so a long solve or replay of one unit never holds up another's open.
  auto known = storage_.FindSessionByKey(key);
  if (!known.ok() && known.status().code() != StatusCode::kNotFound)
    return StorageFailure(known.status(), "the session key could not be looked up", "try again");
  if (!known.ok()) {
    std::lock_guard<std::mutex> open_lock(open_mutex_);
    known = storage_.FindSessionByKey(key);  // another open of this key may have made it meanwhile
    if (!known.ok() && known.status().code() != StatusCode::kNotFound)
      return StorageFailure(known.status(), "the session key could not be looked up", "try again");
    if (!known.ok()) {
      if (Status st = Check(caller, Action::kOpenSession, nullptr, "open of key " + Quoted(key)); !st.ok())
        return st;
      auto job = SessionJob::Create(*device, JobOptions(), PlannerTarget(header));
      if (!job.ok()) return job.status();
      auto place = places_.Take(caller.token);
      if (!place.ok()) {
        return place.status();
      }
      SessionRecord proposed;
      proposed.id = NewSessionId();
      proposed.session_key = key;
      proposed.serial = device->serial;
      proposed.header = header;
      proposed.owner = caller.token;
      v1::Audit audit;
      *audit.mutable_opened_by() = ActorOf(caller);
      proposed.audit = audit.SerializeAsString();
      bool created = false;
      auto record = storage_.CreateOrGetSession(proposed, &created);
      if (!record.ok())
        return StorageFailure(record.status(), "the session could not be stored", "open it again");
      if (!created) {  // another server sharing the database stored this key a moment ago
        known = std::move(record);
      } else {
        auto s = std::make_shared<Session>(record->id, caller.token, record->created_utc, record->position,
                                           workers_);
        s->record = *record;
        s->Become(kStateOpen, "", std::move(place).value());
        s->audit = audit;
        s->device = *device;
        s->job = std::move(job).value();
        s->last_activity = Clock::now();
        s->last_activity_ns = s->last_activity.time_since_epoch().count();
        s->stalled_asked = false;
        Publish(*s);
        {
          std::lock_guard<std::mutex> lock(sessions_mutex_);
          sessions_[record->id] = s;  // before open_mutex_ is let go: a second open of the key finds it here
        }
        NotifyAnyWatchers();
        spdlog::info("session {} ({}): opened by {}, key {}", record->id, record->serial, caller.ToString(),
                     Quoted(key));
        v1::OpenSessionResponse out;
        out.set_session_id(record->id);
        out.set_created(true);
        out.set_last_acknowledged_sequence(0);
        out.set_state(v1::OPEN);
        return out;
      }
    }
  }
  // A known key: always answered.
  if (known->header != header)
    return Status(StatusCode::kAlreadyExists,
                  fmt::format("session_key {} belongs to session {} with another header; use a new key for a "
                              "new session",
                              Quoted(key), known->id));
  std::shared_ptr<Session> s = Find(known->id);
  if (!s) {
    // Not in memory: an ended session (which leaves the registry), one made through another server, or one
    // being created by another open of the same key right now (which registers it before it lets go of
    // open_mutex_).
    std::lock_guard<std::mutex> open_lock(open_mutex_);
    s = Find(known->id);
    if (!s) {
      auto stored = storage_.GetSession(known->id);
      if (!stored.ok())
        return StorageFailure(stored.status(), "session " + known->id + " could not be read",
                              "open it again");
      s = Adopt(Loaded(*stored));
    }
  }
  *opened = s;
  return Status(StatusCode::kInternal, "answered by the session");
}

}  // namespace astrocal::server
