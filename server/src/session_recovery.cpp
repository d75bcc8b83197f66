// A session's life outside the requests (issues 11, 24): the jobs rebuilt from storage (at start, or for a
// session opened again), the sessions that leave OPEN, the start, and the background thread that abandons
// idle sessions, checks which sessions this server still holds, and lets go of ended sessions nobody uses.
#include <fmt/format.h>
#include <malloc.h>
#include <spdlog/spdlog.h>

#include <ctime>

#include "astrocal/adapter/convert.h"
#include "ownership.h"
#include "session_manager.h"
#include "session_support.h"
#include "session_verdict.h"

namespace astrocal::server {

namespace {

using Clock = std::chrono::steady_clock;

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
  {
    std::lock_guard<std::mutex> lock(s.history_mutex);
    if (s.history.empty() && packets > 0)
      s.history_note = fmt::format(
          "the estimates before packet {} were not kept (the session's job was made again from its stored "
          "packets, after a restart or when it was opened again)",
          packets);
  }
  if ((*job)->estimate()) s.RecordEstimate((*job)->HistoryPoint());
  s.job = std::move(job).value();
  s.record.last_sample_k = s.job->last_sample_k();
  s.record.last_epoch_n = s.job->last_epoch_n();
  spdlog::info("session {} ({}): {} packets replayed, last acknowledged {}", s.record.id, s.record.serial,
               packets, s.record.last_sequence);
  return Status::Ok();
}

void SessionManager::FillProgress(const Session& s, v1::Progress* p) const {
  if (s.job)
    s.job->FillProgress(p);
  else
    *p = s.summary;
  p->set_session_id(s.record.id);
  p->set_serial(s.record.serial);
  p->set_state(ToProtoState(s.record.state));
  p->set_state_reason(s.record.state_reason);
  p->set_last_acknowledged_sequence(s.record.last_sequence);
  *p->mutable_audit() = s.audit;
  p->set_solving(s.finishing.load());
  if (const int64_t t = s.last_packet_unix_s.load(); t > 0) p->set_last_packet_utc(UtcOfUnixSeconds(t));
  // The plan is advice for an OPEN session only.
  if (s.record.state != kStateOpen) p->clear_plan();
  const double idle_s =
      static_cast<double>(Clock::now().time_since_epoch().count() - s.last_activity_ns.load()) * 1e-9;
  JudgeSession(idle_s, config_.limits, p);  // SPEC §17
}

v1::Progress SessionManager::ProgressOf(const Session& s) const {
  v1::Progress p;
  FillProgress(s, &p);
  return p;
}

std::shared_ptr<const v1::Progress> SessionManager::SharedProgressOf(const Session& s) const {
  return MakeSharedProgress([&](v1::Progress* p) { FillProgress(s, p); });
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
  s.Become(state, reason);
  Publish(s);
  return Status::Ok();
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
    // Shared: another server's session while it lives; this one's, once its holder is gone.
    auto taken = ownership_->TakeAtStart(stored);
    if (!taken.ok()) {
      if (!HeldElsewhere(taken.status())) return taken.status();
      ++elsewhere;  // shown as stored, not fed
      return Status::Ok();
    }
    const SessionRecord r = *taken;
    if (r.state != kStateOpen) return Status::Ok();  // ended meanwhile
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
    s->Become(kStateOpen, s->record.state_reason, places_.TakeAnyway(s->owner()));
    ++replayed;
    Publish(*s);
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    sessions_[r.id] = s;
    return Status::Ok();
  });
  if (!st.ok()) return st;
  if (ownership_->RetriesRepairsAtStart()) {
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
  s.abandon_asked = false;
  if (!s.held || s.record.state != kStateOpen || now < s.next_abandon_try) return;
  const double idle_s = std::chrono::duration<double>(now - s.last_activity).count();
  if (idle_s < config_.limits.abandon_after_s) return;
  const std::string reason = fmt::format("no packet for {:.0f} s (limits.abandon_after_s = {:g} s)", idle_s,
                                         config_.limits.abandon_after_s);
  if (Status st = Leave(s, kStateAbandoned, reason); !st.ok()) {
    if (HeldElsewhere(st)) return LetGo(s, st.message());
    spdlog::warn("session {} ({}): could not be marked abandoned: {}", s.id(), s.record.serial, st.message());
    s.next_abandon_try = now + std::chrono::seconds(10);  // not every 100 ms while the disk is full
    return;
  }
  spdlog::info("session {} ({}): abandoned: {}; OpenSession with its key opens it again", s.id(),
               s.record.serial, reason);
}

void SessionManager::EvictUnused() {
  std::lock_guard<std::mutex> lock(sessions_mutex_);
  metrics_.sessions_in_memory = static_cast<int64_t>(sessions_.size());
  if (sessions_.size() <= kResidentEnded) return;
  // Under sessions_mutex_ nobody can take a new reference to a session: one only the registry holds is
  // unused.
  std::vector<std::pair<int64_t, std::string>> unused;
  for (auto& [id, s] : sessions_) {
    if (s.use_count() != 1 || s->open_here() || s->strand().busy()) continue;
    unused.emplace_back(s->last_activity_ns.load(), id);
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
    if (ownership_->HasRounds() && now >= next_ownership_check) {
      DropTakenOver();
      if (++ownership_checks % 3 == 0) AbandonOrphans();  // every 6 s
      next_ownership_check = now + std::chrono::seconds(2);
    }
    EvictUnused();
    // What a burst left in the allocator's arenas (messages gRPC refused as too large, replays) goes back to
    // the kernel; the large bodies the handlers took are trimmed after them (body_budget.h).
    if (++ticks % 50 == 0) malloc_trim(0);
    std::vector<std::shared_ptr<Session>> idle, stalled;
    {
      const int64_t now_ns = now.time_since_epoch().count();
      const auto after_ns = static_cast<int64_t>(config_.limits.abandon_after_s * 1e9);
      const auto stalled_ns = static_cast<int64_t>(config_.limits.stalled_after_s * 1e9);
      std::lock_guard<std::mutex> lock(sessions_mutex_);
      for (auto& [id, s] : sessions_) {
        if (!s->open_here()) continue;
        const int64_t idle_ns = now_ns - s->last_activity_ns.load();
        if (!s->abandon_asked && idle_ns >= after_ns) idle.push_back(s);
        if (!s->stalled_asked && idle_ns >= stalled_ns) stalled.push_back(s);
      }
    }
    // A silent station's session is published again, so that its watchers and pages see it STALLED.
    for (auto& s : stalled) {
      s->stalled_asked = true;
      Exclusive(s, [this, s] {
        // On the strand, after any packet that came meanwhile: still silent, or asked again later.
        const auto silent_for = Clock::now() - s->last_activity;
        if (silent_for < std::chrono::duration<double>(config_.limits.stalled_after_s))
          s->stalled_asked = false;
        else if (s->record.state == kStateOpen)
          Publish(*s);
      });
    }
    // Abandoned by their strands, which know whether a packet came meanwhile.
    for (auto& s : idle) {
      s->abandon_asked = true;
      Exclusive(s, [this, s] { AbandonIfIdle(*s, Clock::now()); });
    }
  }
}

}  // namespace astrocal::server
