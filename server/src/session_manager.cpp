#include "session_manager.h"

#include <fmt/format.h>
#include <malloc.h>
#include <spdlog/spdlog.h>

#include <ctime>
#include <random>

#include "astrocal/adapter/convert.h"
#include "astrocal/core/covariance.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/version.h"
#include "calibration_document.h"
#include "session_support.h"
#include "status_map.h"

namespace astrocal::server {

namespace {

using Clock = std::chrono::steady_clock;

constexpr size_t kMaxSessionKeyBytes = 128;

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

bool SameActor(const v1::Actor& a, const v1::Actor& b) {
  return a.token() == b.token() && a.certificate_subject() == b.certificate_subject();
}

}  // namespace

SessionManager::SessionManager(Storage& storage, ServerConfig config, Metrics& metrics)
    : storage_(storage),
      config_(std::move(config)),
      metrics_(metrics),
      places_(config_.limits.max_open_sessions, config_.limits.max_open_sessions_per_caller,
              !config_.tokens_file.empty(), config_.limits.abandon_after_s, &metrics_.open_sessions) {}

SessionManager::~SessionManager() {
  Shutdown();
}

void SessionManager::Shutdown() {
  shutting_down_ = true;
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    for (auto& [id, s] : sessions_) {
      std::lock_guard<std::mutex> session_lock(s->mutex);  // no watcher misses the wake-up
      s->changed.notify_all();
    }
  }
  NotifyAnyWatchers();
  {
    std::lock_guard<std::mutex> lock(background_mutex_);
    background_cv_.notify_all();
  }
  if (background_.joinable() && background_.get_id() != std::this_thread::get_id()) background_.join();
}

std::shared_ptr<SessionManager::Session> SessionManager::Find(const std::string& id) {
  std::lock_guard<std::mutex> lock(sessions_mutex_);
  auto it = sessions_.find(id);
  return it == sessions_.end() ? nullptr : it->second;
}

CalibrationOptions SessionManager::JobOptions() const {
  CalibrationOptions o;
  o.estimator.kind = config_.estimator;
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

Result<std::shared_ptr<SessionManager::Session>> SessionManager::FindFor(const Caller& caller, Action action,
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
  if (Status st = Check(caller, action, &s->owner, "session " + id); !st.ok()) return st;
  return s;
}

// --- the operations
// -----------------------------------------------------------------------------------------

Result<v1::OpenSessionResponse> SessionManager::Open(const Caller& caller,
                                                     const v1::OpenSessionRequest& req) {
  const std::string& key = req.session_key();
  if (caller.role == Role::kOperator)
    return Check(caller, Action::kOpenSession, nullptr, "open of key " + Quoted(key));
  if (key.empty())
    return InvalidArgument("session_key is empty: choose one per session and reuse it on retries");
  if (key.size() > kMaxSessionKeyBytes || !PrintableAscii(key))
    return InvalidArgument(fmt::format("session_key {} must be 1 to {} printable ASCII characters",
                                       Quoted(key), kMaxSessionKeyBytes));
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
  // one session, and a second open finds it registered). It is never held while a session's lock is waited
  // for or a session replayed, so a long solve or replay of one unit never holds up another's open.
  std::shared_ptr<Session> s;
  bool created = false;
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
      if (Status st = places_.Take(caller.token); !st.ok()) {
        metrics_.CountError(GrpcCodeName(st.code()));
        return st;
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
      auto record = storage_.CreateOrGetSession(proposed, &created);
      if (!record.ok() || !created) places_.Give(caller.token);
      if (!record.ok())
        return StorageFailure(record.status(), "the session could not be stored", "open it again");
      if (!created) {  // another server sharing the database stored this key a moment ago
        known = std::move(record);
      } else {
        s = std::make_shared<Session>();
        s->record = *record;
        s->audit = audit;
        s->owner = caller.token;
        s->device = *device;
        s->job = std::move(job).value();
        s->last_activity = Clock::now();
        {
          std::lock_guard<std::mutex> lock(sessions_mutex_);
          sessions_[record->id] = s;  // before open_mutex_ is let go: a second open of the key finds it here
        }
        NotifyAnyWatchers();
        spdlog::info("session {} ({}): opened by {}, key {}", record->id, record->serial, caller.ToString(),
                     Quoted(key));
      }
    }
  }
  if (!s) {  // a known key: always answered
    if (known->header != header)
      return Status(
          StatusCode::kAlreadyExists,
          fmt::format("session_key {} belongs to session {} with another header; use a new key for a "
                      "new session",
                      Quoted(key), known->id));
    s = Find(known->id);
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
    if (Status st = Check(caller, Action::kOpenSession, &s->owner, "open of session " + s->record.id);
        !st.ok())
      return st;
    std::lock_guard<std::mutex> lock(s->mutex);
    // Through another server until now (a station that failed over): taken over once that server is gone.
    if (Status st = Hold(*s); !st.ok()) {
      metrics_.CountError(GrpcCodeName(st.code()));
      return st;
    }
    if (s->record.state == kStateAbandoned || s->record.state == kStateNeedsRepair) {
      // Opened again: the job comes back from storage (a session that needs repair, once it can be replayed).
      if (Status st = places_.Take(s->owner); !st.ok()) {
        metrics_.CountError(GrpcCodeName(st.code()));
        return st;
      }
      const std::string was = s->record.state;
      Status st = RebuildJob(*s);
      if (!st.ok() && was == kStateNeedsRepair)
        st = FailedPrecondition(fmt::format("session {} needs repair ({}); it cannot be streamed until it is "
                                            "repaired: {}",
                                            s->record.id, s->record.state_reason, st.message()))
                 .WithReason(reason::kNeedsRepair);
      if (st.ok()) {
        st = storage_.SetSessionState(s->record.id, kStateOpen, "", "");
        if (!st.ok()) st = StorageFailure(st, "the session could not be opened again", "try again");
      }
      if (!st.ok()) {
        ReleaseJob(*s);
        places_.Give(s->owner);
        metrics_.CountError(GrpcCodeName(st.code()));
        return st;
      }
      s->record.state = kStateOpen;
      s->record.state_reason.clear();
      s->last_activity = Clock::now();
      Touch(*s);
      spdlog::info("session {} ({}): opened again by {} after it was {}; resume after {}", s->record.id,
                   s->record.serial, caller.ToString(), was == kStateAbandoned ? "abandoned" : "repaired",
                   s->record.last_sequence);
    }
  }
  std::lock_guard<std::mutex> lock(s->mutex);
  v1::OpenSessionResponse out;
  out.set_session_id(s->record.id);
  out.set_created(created);
  out.set_last_acknowledged_sequence(s->record.last_sequence);
  out.set_state(ToProtoState(s->record.state));
  if (s->record.last_sample_k) out.set_last_sample_k(*s->record.last_sample_k);
  if (s->record.last_epoch_n) out.set_last_epoch_n(*s->record.last_epoch_n);
  s->changed.notify_all();
  return out;
}

Result<v1::IngestResponse> SessionManager::Ingest(const Caller& caller, const v1::IngestRequest& p) {
  const auto t_start = Clock::now();
  const auto refuse = [&](Status st, const std::string& serial) {
    metrics_.CountError(GrpcCodeName(st.code()));
    spdlog::warn("session {} ({}): packet {} refused: {}", Quoted(p.session_id()), serial, p.sequence(),
                 st.ToString());
    return st;
  };
  if (p.sequence() < 1)
    return refuse(InvalidArgument(fmt::format("sequence = {}: packets are numbered 1, 2, 3, … per session "
                                              "(proto3 sends an unset sequence as 0)",
                                              p.sequence())),
                  "?");
  auto found = FindFor(caller, Action::kIngest, p.session_id());
  if (!found.ok())
    return refuse(
        found.status().code() == StatusCode::kNotFound
            ? Status(StatusCode::kNotFound,
                     fmt::format("no session {}: open it first (OpenSession)", Quoted(p.session_id())))
            : found.status(),
        "?");
  std::shared_ptr<Session> s = *found;
  std::unique_lock<std::mutex> lock(s->mutex);
  const std::string& serial = s->record.serial;
  const int64_t last = s->record.last_sequence;
  const std::string& state = s->record.state;
  if (state == kStateAbandoned)
    return refuse(FailedPrecondition(fmt::format("session {} was abandoned ({}): open it again with its key "
                                                 "(OpenSession) and resume after sequence {}",
                                                 s->record.id, s->record.state_reason, last)),
                  serial);
  if (state == kStateCancelled)
    return refuse(FailedPrecondition(fmt::format("session {} was cancelled ({}): it takes no more data",
                                                 s->record.id, Quoted(s->record.state_reason, 256))),
                  serial);
  if (state == kStateNeedsRepair)
    return refuse(FailedPrecondition(fmt::format("session {} needs repair ({}): open it again with its key "
                                                 "(OpenSession) once it is repaired",
                                                 s->record.id, s->record.state_reason))
                      .WithReason(reason::kNeedsRepair),
                  serial);
  if (state == kStateOpen && !s->held)
    return refuse(Status(StatusCode::kUnavailable,
                         fmt::format("{}: open session {} again with its key (OpenSession) to stream it here",
                                     kHeldElsewhere, s->record.id))
                      .WithReason(reason::kHeldElsewhere),
                  serial);
  if (state != kStateOpen || !s->job)
    return refuse(
        FailedPrecondition(fmt::format("session {} is {}: it takes no more data", s->record.id, state)),
        serial);
  const std::string payload = StoredPayload(p);
  const PacketDigest digest = DigestOf(payload);
  v1::IngestResponse out;
  out.set_session_id(s->record.id);
  if (p.sequence() <= last) {  // a repeat: acknowledged again when it is the same packet
    if (s->job->digest(p.sequence()) != digest)
      return refuse(Status(StatusCode::kAlreadyExists,
                           fmt::format("packet {} was acknowledged with other content: a sequence number is "
                                       "used once; send new data as {}",
                                       p.sequence(), last + 1)),
                    serial);
    out.set_acknowledged_sequence(last);
    *out.mutable_progress() = ProgressOf(*s);
    return out;
  }
  if (p.sequence() != last + 1)
    return refuse(
        FailedPrecondition(fmt::format("sequence {} does not follow the last acknowledged {}: send {} next",
                                       p.sequence(), last, last + 1)),
        serial);
  auto next = s->job->WithPacket(p, digest, config_.limits);
  if (!next.ok()) return refuse(next.status(), serial);
  // The first packet of a caller in this session enters the audit trail, in the packet's transaction.
  const v1::Actor actor = ActorOf(caller);
  std::optional<v1::Audit> audit;
  if (std::none_of(s->audit.fed_by().begin(), s->audit.fed_by().end(),
                   [&](const v1::Actor& a) { return SameActor(a, actor); })) {
    audit = s->audit;
    *audit->add_fed_by() = actor;
  }
  if (Status st = storage_.AppendPacket(
          s->record.id, p.sequence(), payload, (*next)->last_sample_k(), (*next)->last_epoch_n(),
          audit ? std::optional<std::string>(audit->SerializeAsString()) : std::nullopt);
      !st.ok()) {
    if (HeldElsewhere(st)) {
      LetGo(*s, st.message());
      return refuse(st, serial);
    }
    return refuse(StorageFailure(st, fmt::format("packet {} could not be stored", p.sequence()),
                                 "it is not acknowledged: send it again"),
                  serial);
  }
  s->job = std::move(next).value();
  if (audit) {
    s->audit = *audit;
    spdlog::info("session {} ({}): packets from {} stored, the first is {}", s->record.id, serial,
                 caller.ToString(), p.sequence());
  }
  spdlog::debug("session {} ({}): packet {} stored, from {}", s->record.id, serial, p.sequence(),
                caller.ToString());
  s->record.last_sequence = p.sequence();
  s->record.last_sample_k = s->job->last_sample_k();
  s->record.last_epoch_n = s->job->last_epoch_n();
  const auto now = Clock::now();
  const bool due = !s->job->estimate() || std::chrono::duration<double>(now - s->last_refresh).count() >=
                                              config_.limits.estimate_refresh_s;
  s->last_activity = now;
  if (due) {
    s->job->RefreshEstimate(NowUtc());
    s->last_refresh = now;
  }
  Touch(*s);
  metrics_.packets_acknowledged++;
  metrics_.samples_ingested += p.imu().rho_rad_size() / 3;
  metrics_.epochs_ingested += p.epochs_size();
  const ConditionReport& condition = s->job->calibration().condition();
  if (condition.holds != s->condition_reported) {
    s->condition_reported = condition.holds;
    spdlog::info("session {} ({}): {}", s->record.id, serial, condition.advice);
  }
  out.set_acknowledged_sequence(p.sequence());
  *out.mutable_progress() = ProgressOf(*s);
  lock.unlock();
  s->changed.notify_all();
  metrics_.ack_latency_s.Observe(std::chrono::duration<double>(Clock::now() - t_start).count());
  return out;
}

}  // namespace astrocal::server
