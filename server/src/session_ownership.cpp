// Sessions held by one server of several on a shared PostgreSQL (issue 15, part 2; issue 23, item 3): a
// session as stored (Loaded), taken over from a holder that is gone (Hold), read again while another server
// holds it (Refresh), let go when another has taken it (LetGo), and the background's rounds: the sessions
// taken over meanwhile, and the orphans of servers that are gone.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <ctime>

#include "astrocal/adapter/convert.h"
#include "ownership.h"
#include "session_manager.h"
#include "session_support.h"

namespace astrocal::server {

namespace {

using Clock = std::chrono::steady_clock;

// A server alone on its database: every session is its own.
class Alone final : public Ownership {
 public:
  bool HeldWhenRead() const override { return true; }
  Result<SessionRecord> TakeAtStart(const SessionRecord& stored) override { return stored; }
  bool RetriesRepairsAtStart() const override { return true; }
  bool OthersMayFeed() const override { return false; }
  bool HasRounds() const override { return false; }
};

// Servers sharing a PostgreSQL: a session is fed by its holder; taken over only when the holder is gone.
class Leases final : public Ownership {
 public:
  explicit Leases(Storage& storage) : storage_(storage) {}
  bool HeldWhenRead() const override { return false; }
  Result<SessionRecord> TakeAtStart(const SessionRecord& stored) override {
    return storage_.ClaimSession(stored.id);
  }
  bool RetriesRepairsAtStart() const override { return false; }
  bool OthersMayFeed() const override { return true; }
  bool HasRounds() const override { return true; }

 private:
  Storage& storage_;
};

}  // namespace

std::unique_ptr<Ownership> Ownership::For(Storage& storage) {
  if (storage.Shared()) return std::make_unique<Leases>(storage);
  return std::make_unique<Alone>();
}

std::shared_ptr<Session> SessionManager::Loaded(const SessionRecord& r) {
  v1::Audit audit;
  if (!r.audit.empty()) (void)audit.ParseFromString(r.audit);
  auto s = std::make_shared<Session>(r.id, r.owner.empty() ? audit.opened_by().token() : r.owner,
                                     r.created_utc, r.position, workers_);
  s->record = r;
  if (!r.progress.empty()) (void)s->summary.ParseFromString(r.progress);
  s->audit = audit;
  v1::SessionHeader header;
  if (header.ParseFromString(r.header))
    if (auto device = adapter::FromProto(header); device.ok()) s->device = *device;
  s->last_activity = Clock::now() - AgeOf(r.updated_utc);
  s->last_activity_ns = s->last_activity.time_since_epoch().count();
  s->stalled_asked = false;
  // The stored record's last change: its last packet's, unless a state came after it.
  if (r.last_sequence > 0)
    s->last_packet_unix_s =
        std::time(nullptr) - std::chrono::duration_cast<std::chrono::seconds>(AgeOf(r.updated_utc)).count();
  s->held = ownership_->HeldWhenRead();
  s->set_open_here(s->held && r.state == kStateOpen);
  s->Publish(SharedProgressOf(*s));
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
  s.last_activity_ns = s.last_activity.time_since_epoch().count();
  s.stalled_asked = false;
  s.summary_tried = false;
  OpenPlaces::Place place;
  if (s.record.state == kStateOpen) {
    auto taken_place = places_.Take(s.owner());  // a place among the open sessions, reserved
    if (!taken_place.ok()) {
      const Status& st = taken_place.status();
      (void)storage_.ReleaseSession(s.record.id);  // another server may take it
      return Status(StatusCode::kResourceExhausted,
                    fmt::format("session {} cannot be taken over here: {}", s.record.id, st.message()))
          .WithReason(st.reason(), st.retry_after_s());
    }
    place = std::move(taken_place).value();
    if (Status st = RebuildJob(s); !st.ok()) {
      (void)storage_.ReleaseSession(s.record.id);
      return st;  // the place goes back with `place`
    }
  }
  s.held = true;
  s.Become(s.record.state, s.record.state_reason, std::move(place));
  Publish(s);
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
  Publish(s);
}

void SessionManager::LetGo(Session& s, const std::string& why) {
  if (!s.held) return;
  if (s.job) ReleaseJob(s);
  s.held = false;
  s.Become(s.record.state, s.record.state_reason);  // not held here: its place goes back
  Publish(s);
  spdlog::warn("session {} ({}): let go: {}", s.record.id, s.record.serial, why);
}

void SessionManager::DropTakenOver() {
  auto held = storage_.HeldOpenSessions();
  if (!held.ok()) return;  // the database cannot be read now: the next round
  std::vector<std::shared_ptr<Session>> all;
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    for (auto& [id, s] : sessions_)
      if (s->open_here() && std::find(held->begin(), held->end(), id) == held->end()) all.push_back(s);
  }
  for (auto& s : all)
    Exclusive(s, [this, s] {
      // Read again with the session to itself: one this server has just claimed is held by now.
      if (!s->held || s->record.state != kStateOpen) return;
      auto again = storage_.HeldOpenSessions();
      if (again.ok() && std::find(again->begin(), again->end(), s->id()) == again->end())
        LetGo(*s, "another astrocal-server has taken it over");
    });
}

void SessionManager::AbandonOrphans() {
  auto idle = storage_.IdleOpenSessions(config_.limits.abandon_after_s);
  if (!idle.ok()) return;  // the next round
  for (const std::string& id : *idle) {
    auto stored = storage_.GetSession(id);
    if (!stored.ok()) continue;
    std::shared_ptr<Session> s = Find(id);
    if (!s) s = Adopt(Loaded(*stored));
    Exclusive(s, [this, s, id] {
      if (s->held) return;  // taken here meanwhile
      std::string previous;
      auto claimed = storage_.ClaimSession(id, &previous);
      if (!claimed.ok()) return;  // its holder lives (or the database is busy): not an orphan
      const auto taken = Loaded(*claimed);
      s->record = taken->record;
      s->summary = taken->summary;
      s->audit = taken->audit;
      if (s->record.state != kStateOpen) {  // ended meanwhile
        (void)storage_.ReleaseSession(id);
        return;
      }
      const std::string reason =
          fmt::format("no packet for {:g} s and its server ({}) is gone (limits.abandon_after_s)",
                      config_.limits.abandon_after_s, Quoted(previous, 200));
      // No job: nothing was replayed for this, and the progress summary is made if someone asks
      // (EnsureSummary).
      if (Status st = Leave(*s, kStateAbandoned, reason); !st.ok()) {
        spdlog::warn("session {} ({}): could not be marked abandoned: {}", id, s->record.serial,
                     st.message());
        (void)storage_.ReleaseSession(id);  // the next round, here or elsewhere
        return;
      }
      s->held = true;
      spdlog::info("session {} ({}): abandoned: {}; OpenSession with its key opens it again", id,
                   s->record.serial, reason);
    });
  }
}

}  // namespace astrocal::server
