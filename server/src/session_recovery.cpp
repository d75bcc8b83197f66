// A session's life outside the requests (issue 11): the jobs rebuilt from storage (at start, or for a session
// opened again), the sessions that leave OPEN, and the background thread that abandons idle sessions and
// refreshes live estimates at the end of each burst of packets.
#include <fmt/format.h>
#include <malloc.h>
#include <spdlog/spdlog.h>

#include <ctime>

#include "astrocal/adapter/convert.h"
#include "session_manager.h"
#include "session_support.h"

namespace astrocal::server {

namespace {

using Clock = std::chrono::steady_clock;

// The live estimate is refreshed when no packet has come for this long (the end of a burst).
constexpr auto kBurstQuiet = std::chrono::milliseconds(200);
// How long ago a stored "YYYY-MM-DDTHH:MM:SSZ" was (0 when it cannot be read).
Clock::duration AgeOf(const std::string& utc) {
  std::tm tm{};
  if (!strptime(utc.c_str(), "%Y-%m-%dT%H:%M:%SZ", &tm)) return Clock::duration::zero();
  const std::time_t then = timegm(&tm);
  const std::time_t now = std::time(nullptr);
  return now > then ? std::chrono::seconds(now - then) : Clock::duration::zero();
}

}  // namespace

// --- jobs and progress
// --------------------------------------------------------------------------------------

Status SessionManager::RebuildJob(Session& s) {
  auto job = SessionJob::Create(s.device, JobOptions(), PlannerTarget(s.record.header));
  if (!job.ok())
    return Status(StatusCode::kInternal, fmt::format("session {}: its stored header is refused today ({})",
                                                     s.record.id, job.status().message()));
  int64_t packets = 0;
  const Status st = storage_.ForEachPacket(s.record.id, [&](int64_t sequence, const std::string& payload) {
    v1::IngestRequest p;
    if (!p.ParseFromString(payload))
      return Status(StatusCode::kInternal, fmt::format("stored packet {} is unreadable", sequence));
    if (sequence != packets + 1)
      return Status(StatusCode::kInternal,
                    fmt::format("stored packet {} follows packet {}", sequence, packets));
    if (Status a = (*job)->ApplyStored(p, DigestOf(StoredPayload(p))); !a.ok())
      return Status(StatusCode::kInternal, fmt::format("stored packet {}: {}", sequence, a.message()));
    ++packets;
    return Status::Ok();
  });
  if (!st.ok())
    return Status(st.code(), fmt::format("session {}: replay failed: {}", s.record.id, st.message()));
  if (packets != s.record.last_sequence)
    return Status(StatusCode::kInternal, fmt::format("session {}: {} packets stored, {} acknowledged",
                                                     s.record.id, packets, s.record.last_sequence));
  (*job)->RefreshEstimate(NowUtc());
  s.last_refresh = Clock::now();
  s.job = std::move(job).value();
  s.record.last_sample_k = s.job->last_sample_k();
  s.record.last_epoch_n = s.job->last_epoch_n();
  spdlog::info("session {} ({}): {} packets replayed, last acknowledged {}", s.record.id, s.record.serial,
               packets, s.record.last_sequence);
  return Status::Ok();
}

v1::Progress SessionManager::ProgressOf(const Session& s) const {
  v1::Progress p;
  if (s.job)
    s.job->FillProgress(&p);
  else
    p = s.summary;
  p.set_session_id(s.record.id);
  p.set_serial(s.record.serial);
  p.set_state(ToProtoState(s.record.state));
  p.set_state_reason(s.record.state_reason);
  p.set_last_acknowledged_sequence(s.record.last_sequence);
  *p.mutable_audit() = s.audit;
  return p;
}

void SessionManager::EnsureSummary(Session& s) {
  if (s.job || s.summary_tried || s.record.last_sequence == 0 || s.summary.samples() > 0 ||
      s.summary.epochs() > 0 || (!s.held && s.record.state == kStateOpen))  // another server's to tell
    return;
  s.summary_tried = true;
  if (Status st = RebuildJob(s); !st.ok()) {
    spdlog::warn("session {} ({}): no progress summary: {}", s.record.id, s.record.serial, st.message());
    return;
  }
  ReleaseJob(s);  // the summary made from the replayed job
  s.summary.set_state(ToProtoState(s.record.state));
  s.summary.set_state_reason(s.record.state_reason);
  (void)storage_.SetSessionState(s.record.id, s.record.state, s.record.state_reason,
                                 s.summary.SerializeAsString());
}

void SessionManager::ReleaseJob(Session& s) {
  if (s.job) s.job->FillProgress(&s.summary);
  s.job.reset();
  malloc_trim(0);  // give the job's memory back to the system, not only to the allocator
}

Status SessionManager::Leave(Session& s, const std::string& state, const std::string& reason,
                             const v1::Audit* audit) {
  v1::Progress final_progress = ProgressOf(s);
  final_progress.set_state(ToProtoState(state));
  final_progress.set_state_reason(reason);
  // Without a job and a summary (a session abandoned at start) nothing is known of its progress: none is
  // stored, and EnsureSummary makes one when it is asked for.
  const bool known = s.job || s.summary.samples() > 0 || s.summary.epochs() > 0;
  if (audit) *final_progress.mutable_audit() = *audit;
  if (Status st = storage_.SetSessionState(
          s.record.id, state, reason, known ? final_progress.SerializeAsString() : std::string(),
          audit ? std::optional<std::string>(audit->SerializeAsString()) : std::nullopt);
      !st.ok())
    return st;
  if (audit) s.audit = *audit;
  if (known) s.summary = final_progress;
  s.job.reset();
  malloc_trim(0);
  s.record.state = state;
  s.record.state_reason = reason;
  Touch(s);
  return Status::Ok();
}

// --- sessions held by one server of several (issue 15, part 2)
// -------------------------------------------------------------

std::shared_ptr<SessionManager::Session> SessionManager::Loaded(const SessionRecord& r) {
  auto s = std::make_shared<Session>();
  s->record = r;
  if (!r.progress.empty()) (void)s->summary.ParseFromString(r.progress);
  if (!r.audit.empty()) (void)s->audit.ParseFromString(r.audit);
  s->owner = s->audit.opened_by().token();
  v1::SessionHeader header;
  if (header.ParseFromString(r.header))
    if (auto device = adapter::FromProto(header); device.ok()) s->device = *device;
  s->last_activity = Clock::now() - AgeOf(r.updated_utc);
  s->held = !storage_.Shared();
  return s;
}

std::shared_ptr<SessionManager::Session> SessionManager::Adopt(std::shared_ptr<Session> s) {
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    auto [it, inserted] = sessions_.emplace(s->record.id, s);
    if (!inserted) return it->second;
  }
  NotifyAnyWatchers();
  return s;
}

Status SessionManager::Hold(Session& s) {
  if (s.held) return Status::Ok();
  std::string previous;
  auto claimed = storage_.ClaimSession(s.record.id, &previous);
  if (!claimed.ok()) {
    if (HeldElsewhere(claimed.status())) return claimed.status();
    return StorageFailure(claimed.status(), "session " + s.record.id + " could not be taken over",
                          "try again");
  }
  const auto taken = Loaded(*claimed);
  s.record = taken->record;
  s.summary = taken->summary;
  s.audit = taken->audit;
  s.last_activity = Clock::now();
  s.summary_tried = false;
  if (s.record.state == kStateOpen) {
    if (Status st = places_.Take(s.owner); !st.ok()) {  // a place among the open sessions, reserved
      metrics_.CountError("RESOURCE_EXHAUSTED");
      (void)storage_.ReleaseSession(s.record.id);  // another server may take it
      return Status(StatusCode::kResourceExhausted,
                    fmt::format("session {} cannot be taken over here: {}", s.record.id, st.message()))
          .WithReason(st.reason(), st.retry_after_s());
    }
    if (Status st = RebuildJob(s); !st.ok()) {
      places_.Give(s.owner);
      (void)storage_.ReleaseSession(s.record.id);
      return st;
    }
  }
  s.held = true;
  Touch(s);
  spdlog::info("session {} ({}): taken over{}, {} packets acknowledged", s.record.id, s.record.serial,
               previous.empty() ? std::string() : " from " + previous + ", which is gone",
               s.record.last_sequence);
  return Status::Ok();
}

void SessionManager::Refresh(Session& s) {
  if (s.held) return;
  auto r = storage_.GetSession(s.record.id);
  if (!r.ok()) return;  // as known; the next read tries again
  const auto now = Loaded(*r);
  s.record = now->record;
  s.summary = now->summary;
  s.audit = now->audit;
}

void SessionManager::LetGo(Session& s, const std::string& why) {
  if (!s.held) return;
  if (s.job) {
    ReleaseJob(s);
    if (s.record.state == kStateOpen) places_.Give(s.owner);
  }
  s.held = false;
  Touch(s);
  s.changed.notify_all();
  spdlog::warn("session {} ({}): let go: {}", s.record.id, s.record.serial, why);
}

void SessionManager::DropTakenOver() {
  auto held = storage_.HeldOpenSessions();
  if (!held.ok()) return;  // the database cannot be read now: the next round
  std::vector<std::shared_ptr<Session>> all;
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    for (auto& [id, s] : sessions_) all.push_back(s);
  }
  for (auto& s : all) {
    std::lock_guard<std::mutex> lock(s->mutex);
    if (s->held && s->record.state == kStateOpen &&
        std::find(held->begin(), held->end(), s->record.id) == held->end()) {
      // Read again under the lock: a session this server has just claimed is held by now.
      auto again = storage_.HeldOpenSessions();
      if (again.ok() && std::find(again->begin(), again->end(), s->record.id) == again->end())
        LetGo(*s, "another astrocal-server has taken it over");
    }
  }
}

void SessionManager::AbandonOrphans() {
  auto idle = storage_.IdleOpenSessions(config_.limits.abandon_after_s);
  if (!idle.ok()) return;  // the next round
  for (const std::string& id : *idle) {
    auto stored = storage_.GetSession(id);
    if (!stored.ok()) continue;
    std::shared_ptr<Session> s = Find(id);
    if (!s) s = Adopt(Loaded(*stored));
    std::lock_guard<std::mutex> lock(s->mutex);
    if (s->held) continue;  // taken here meanwhile
    std::string previous;
    auto claimed = storage_.ClaimSession(id, &previous);
    if (!claimed.ok()) continue;  // its holder lives (or the database is busy): not an orphan
    const auto taken = Loaded(*claimed);
    s->record = taken->record;
    s->summary = taken->summary;
    s->audit = taken->audit;
    if (s->record.state != kStateOpen) {  // ended meanwhile
      (void)storage_.ReleaseSession(id);
      continue;
    }
    const std::string reason =
        fmt::format("no packet for {:g} s and its server ({}) is gone (limits.abandon_after_s)",
                    config_.limits.abandon_after_s, Quoted(previous, 200));
    // No job: nothing was replayed for this, and the progress summary is made if someone asks
    // (EnsureSummary).
    if (Status st = Leave(*s, kStateAbandoned, reason); !st.ok()) {
      spdlog::warn("session {} ({}): could not be marked abandoned: {}", id, s->record.serial, st.message());
      (void)storage_.ReleaseSession(id);  // the next round, here or elsewhere
      continue;
    }
    s->held = true;
    spdlog::info("session {} ({}): abandoned: {}; OpenSession with its key opens it again", id,
                 s->record.serial, reason);
    s->changed.notify_all();
  }
}

Result<v1::Progress> SessionManager::Cancel(const Caller& caller, const std::string& id,
                                            const std::string& reason) {
  if (reason.size() > kMaxReasonBytes)
    return InvalidArgument(fmt::format("reason is {} bytes; at most {}", reason.size(), kMaxReasonBytes));
  auto found = FindFor(caller, Action::kCancel, id);
  if (!found.ok()) return found.status();
  std::shared_ptr<Session> s = *found;
  std::unique_lock<std::mutex> lock(s->mutex);
  const auto calibrated = [&] {
    return FailedPrecondition(fmt::format(
        "session {} is calibrated: a calibration is never withdrawn by cancelling its session", id));
  };
  Refresh(*s);  // shared storage: as stored (another server may have ended it)
  if (s->record.state == kStateCalibrated) return calibrated();
  if (s->record.state != kStateCancelled) {
    if (Status st = Hold(*s); !st.ok()) return st;  // shared storage: this server's to cancel
    if (s->record.state == kStateCalibrated) return calibrated();
  }
  if (s->record.state != kStateCancelled) {
    const bool was_open = s->record.state == kStateOpen;
    const std::string why = reason.empty() ? "cancelled by the station" : reason;
    v1::Audit audit = s->audit;
    *audit.mutable_cancelled_by() = ActorOf(caller);
    if (Status st = Leave(*s, kStateCancelled, why, &audit); !st.ok()) {
      if (HeldElsewhere(st)) {
        LetGo(*s, st.message());
        return st;
      }
      return StorageFailure(st, "the session could not be cancelled", "try again");
    }
    if (was_open) places_.Give(s->owner);
    spdlog::info("session {} ({}): cancelled by {}: {}", id, s->record.serial, caller.ToString(),
                 Quoted(why, 256));
  }
  v1::Progress p = ProgressOf(*s);
  lock.unlock();
  s->changed.notify_all();
  return p;
}

// --- start and the background thread
// ------------------------------------------------------------------------

// The stored sessions of one state, page by page.
Status SessionManager::ForEachStored(const std::string& state,
                                     const std::function<Status(const SessionRecord&)>& visit) {
  SessionQuery q;
  q.state = state;
  q.limit = 256;
  for (;;) {
    auto page = storage_.ListSessions(q);
    if (!page.ok()) return page.status();
    for (const SessionRecord& r : page->sessions)
      if (Status st = visit(r); !st.ok()) return st;
    if (!page->more || page->sessions.empty()) return Status::Ok();
    q.after = page->sessions.back().position;
  }
}

Status SessionManager::Recover() {
  const auto abandon_after = std::chrono::duration<double>(config_.limits.abandon_after_s);
  int replayed = 0, abandoned = 0, elsewhere = 0, repair = 0, repaired = 0;
  // Only the OPEN sessions come into memory (with their jobs); an ended one is read from storage when asked
  // for.
  Status st = ForEachStored(kStateOpen, [&](const SessionRecord& stored) -> Status {
    SessionRecord r = stored;
    if (storage_.Shared()) {
      // Another server's session while it lives; this one's, once its holder is gone.
      auto claimed = storage_.ClaimSession(r.id);
      if (!claimed.ok()) {
        if (!HeldElsewhere(claimed.status())) return claimed.status();
        ++elsewhere;  // shown as stored, not fed
        return Status::Ok();
      }
      r = *claimed;
      if (r.state != kStateOpen) return Status::Ok();  // ended meanwhile
    }
    auto s = Loaded(r);
    s->held = true;
    v1::SessionHeader header;
    auto device = header.ParseFromString(r.header) ? adapter::FromProto(header)
                                                   : Result<DeviceDescription>(InvalidArgument("unreadable"));
    const auto age = AgeOf(r.updated_utc);
    if (!device.ok()) {
      // Kept for repair, not ended: a later astrocal-server may take the header again.
      spdlog::error("session {} ({}): its stored header is refused today ({}): it needs repair", r.id,
                    r.serial, device.status().message());
      ++repair;
      return Leave(*s, kStateNeedsRepair,
                   "its stored header is refused by this astrocal-server: " + device.status().message());
    }
    if (age >= abandon_after) {
      ++abandoned;
      return Leave(*s, kStateAbandoned,
                   fmt::format("no packet for {} s (found when the server started)",
                               std::chrono::duration_cast<std::chrono::seconds>(age).count()));
    }
    if (Status replay = RebuildJob(*s); !replay.ok()) {
      // One session whose packets cannot be replayed must not keep the server down, nor be ended: it is kept
      // for repair, with why; its data stay for an engineer, and OpenSession with its key tries it again.
      spdlog::error("session {} ({}): {}: it needs repair", r.id, r.serial, replay.message());
      ++repair;
      return Leave(*s, kStateNeedsRepair, "its stored packets could not be replayed: " + replay.message());
    }
    places_.TakeAnyway(s->owner);
    ++replayed;
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    sessions_[r.id] = s;
    return Status::Ok();
  });
  if (!st.ok()) return st;
  if (!storage_.Shared()) {
    // Sessions kept for repair are tried again: a repaired database, or a newer server, may replay them now.
    // Once they replay they are ABANDONED (not OPEN: their station may be long gone), and OpenSession with
    // their key opens them again.
    st = ForEachStored(kStateNeedsRepair, [&](const SessionRecord& r) -> Status {
      auto s = Loaded(r);
      if (Status replay = RebuildJob(*s); !replay.ok()) {
        spdlog::warn("session {} ({}): still needs repair: {}", r.id, r.serial, replay.message());
        ++repair;
        return Status::Ok();
      }
      ++repaired;
      spdlog::info(
          "session {} ({}): its packets replay again: ABANDONED until OpenSession with its key opens "
          "it",
          r.id, r.serial);
      return Leave(*s, kStateAbandoned,
                   "repaired: its stored packets replay again (found when the server started)");
    });
    if (!st.ok()) return st;
  }
  NotifyAnyWatchers();
  if (replayed + abandoned + elsewhere + repair + repaired > 0)
    spdlog::info(
        "open sessions stored: {} replayed, {} abandoned{}{}{}", replayed, abandoned,
        elsewhere > 0 ? fmt::format(", {} held by other servers", elsewhere) : std::string(),
        repair > 0 ? fmt::format(", {} need repair (state NEEDS_REPAIR, with why)", repair) : std::string(),
        repaired > 0 ? fmt::format(", {} repaired", repaired) : std::string());
  background_ = std::thread([this] { Background(); });
  return Status::Ok();
}

void SessionManager::AbandonIfIdle(Session& s, Clock::time_point now) {
  if (!s.held || s.record.state != kStateOpen || now < s.next_abandon_try) return;
  const double idle_s = std::chrono::duration<double>(now - s.last_activity).count();
  if (idle_s < config_.limits.abandon_after_s) return;
  const std::string reason = fmt::format("no packet for {:.0f} s (limits.abandon_after_s = {:g} s)", idle_s,
                                         config_.limits.abandon_after_s);
  if (Status st = Leave(s, kStateAbandoned, reason); !st.ok()) {
    if (HeldElsewhere(st)) return LetGo(s, st.message());
    spdlog::warn("session {} ({}): could not be marked abandoned: {}", s.record.id, s.record.serial,
                 st.message());
    s.next_abandon_try = now + std::chrono::seconds(10);  // not every 100 ms while the disk is full
    return;
  }
  places_.Give(s.owner);
  spdlog::info("session {} ({}): abandoned: {}; OpenSession with its key opens it again", s.record.id,
               s.record.serial, reason);
  s.changed.notify_all();
}

void SessionManager::EvictUnused() {
  std::lock_guard<std::mutex> lock(sessions_mutex_);
  metrics_.sessions_in_memory = static_cast<int64_t>(sessions_.size());
  if (sessions_.size() <= kResidentEnded) return;
  // Under sessions_mutex_ nobody can take a new reference to a session: one only the registry holds is
  // unused.
  std::vector<std::pair<Clock::time_point, std::string>> unused;
  for (auto& [id, s] : sessions_) {
    if (s.use_count() != 1) continue;
    std::unique_lock<std::mutex> session_lock(s->mutex, std::try_to_lock);
    if (!session_lock.owns_lock() || (s->held && s->record.state == kStateOpen)) continue;
    unused.emplace_back(s->last_activity, id);
  }
  if (unused.size() <= kResidentEnded) return;
  std::sort(unused.begin(), unused.end());
  for (size_t i = 0; i + kResidentEnded < unused.size(); ++i) sessions_.erase(unused[i].second);
  metrics_.sessions_in_memory = static_cast<int64_t>(sessions_.size());
}

void SessionManager::Background() {
  auto next_ownership_check = Clock::now();
  uint64_t ownership_checks = 0, ticks = 0;
  while (!shutting_down_) {
    {
      std::unique_lock<std::mutex> wait_lock(background_mutex_);
      background_cv_.wait_for(wait_lock, std::chrono::milliseconds(100),
                              [&] { return shutting_down_.load(); });
    }
    if (shutting_down_) break;
    const auto now = Clock::now();
    if (storage_.Shared() && now >= next_ownership_check) {
      DropTakenOver();
      if (++ownership_checks % 3 == 0) AbandonOrphans();  // every 6 s
      next_ownership_check = now + std::chrono::seconds(2);
    }
    EvictUnused();
    // What a burst left in the allocator's arenas (messages gRPC refused as too large, replays) goes back to
    // the kernel; the large bodies the handlers took are trimmed after them (body_budget.h).
    if (++ticks % 50 == 0) malloc_trim(0);
    std::vector<std::shared_ptr<Session>> all;
    {
      std::lock_guard<std::mutex> lock(sessions_mutex_);
      for (auto& [id, s] : sessions_) all.push_back(s);
    }
    for (auto& s : all) {
      std::unique_lock<std::mutex> lock(s->mutex, std::try_to_lock);
      if (!lock.owns_lock() || s->record.state != kStateOpen) continue;  // busy: next round
      AbandonIfIdle(*s, now);
      if (s->job && s->job->estimate_stale() && now - s->last_activity >= kBurstQuiet) {
        s->job->RefreshEstimate(NowUtc());  // the end of a burst: the estimate of every packet so far
        s->last_refresh = now;
        Touch(*s);
        s->changed.notify_all();
      }
    }
  }
}

}  // namespace astrocal::server
