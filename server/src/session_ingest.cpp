// A packet's way (issue 24; docs/DESIGN.md "The path of one packet"): on the session's strand it is checked
// against the job as it is, handed to the storage's group commit (the strand held, not its thread), and once
// stored applied in place, published and acknowledged; a new epoch or increment asks for a live estimate on
// the solve pool, coalesced per session.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include "session_manager.h"
#include "session_support.h"
#include "status_map.h"

namespace astrocal::server {

namespace {

bool SameActor(const v1::Actor& a, const v1::Actor& b) {
  return a.token() == b.token() && a.certificate_subject() == b.certificate_subject();
}

}  // namespace

void SessionManager::FillResponse(const IngestAck& ack, v1::IngestResponse* out) {
  out->set_session_id(ack.progress->session_id());
  out->set_acknowledged_sequence(ack.acknowledged_sequence);
  out->mutable_progress()->CopyFrom(*ack.progress);
}

void SessionManager::IngestAsync(const Caller& caller, const v1::IngestRequest& p, Reply<IngestAck> reply) {
  // By value: it may run after this function has returned (the session looked up in the storage).
  const auto refuse = [id = p.session_id(), sequence = p.sequence()](Status st, const std::string& serial) {
    spdlog::warn("session {} ({}): packet {} refused: {}", Quoted(id), serial, sequence, st.ToString());
    return st;
  };
  if (p.sequence() < 1)
    return reply(
        refuse(InvalidArgument(fmt::format("sequence = {}: packets are numbered 1, 2, 3, … per session "
                                           "(proto3 sends an unset sequence as 0)",
                                           p.sequence())),
               "?"));
  const std::string id = p.session_id();
  WithSession(
      caller, Action::kIngest, id,
      [this, caller, &p, reply = std::move(reply), refuse](Result<std::shared_ptr<Session>> found) mutable {
        if (!found.ok())
          return reply(refuse(
              found.status().code() == StatusCode::kNotFound
                  ? Status(StatusCode::kNotFound,
                           fmt::format("no session {}: open it first (OpenSession)", Quoted(p.session_id())))
                  : found.status(),
              "?"));
        std::shared_ptr<Session> s = *found;
        ++in_flight_;
        // On the request's own thread when the session is idle (the usual case: a station sends its
        // next packet after the last acknowledgement), else after the session's queued tasks.
        s->strand().Dispatch([this, s, caller, &p, reply = std::move(reply)]() mutable {
          IngestOnStrand(s, caller, p, std::move(reply));
        });
      });
}

void SessionManager::IngestOnStrand(const std::shared_ptr<Session>& s, const Caller& caller,
                                    const v1::IngestRequest& p, Reply<IngestAck> reply) {
  const auto started = Clock::now();
  const std::string& serial = s->record.serial;
  const auto refuse = [&](Status st) {
    spdlog::warn("session {} ({}): packet {} refused: {}", Quoted(p.session_id()), serial, p.sequence(),
                 st.ToString());
    reply(std::move(st));
    --in_flight_;
  };
  const int64_t last = s->record.last_sequence;
  const std::string& state = s->record.state;
  if (state == kStateAbandoned)
    return refuse(
        FailedPrecondition(fmt::format("session {} was abandoned ({}): open it again with its key "
                                       "(OpenSession) and resume after sequence {}",
                                       s->id(), s->record.state_reason, last)));
  if (state == kStateCancelled)
    return refuse(FailedPrecondition(fmt::format("session {} was cancelled ({}): it takes no more data",
                                                 s->id(), Quoted(s->record.state_reason, 256))));
  if (state == kStateNeedsRepair)
    return refuse(FailedPrecondition(fmt::format("session {} needs repair ({}): open it again with its key "
                                                 "(OpenSession) once it is repaired",
                                                 s->id(), s->record.state_reason))
                      .WithReason(reason::kNeedsRepair));
  if (state == kStateOpen && !s->held)
    return refuse(Status(StatusCode::kUnavailable,
                         fmt::format("{}: open session {} again with its key (OpenSession) to stream it here",
                                     kHeldElsewhere, s->id()))
                      .WithReason(reason::kHeldElsewhere));
  if (state != kStateOpen || !s->job)
    return refuse(FailedPrecondition(fmt::format("session {} is {}: it takes no more data", s->id(), state)));
  std::string payload = StoredPayload(p);
  const PacketDigest digest = DigestOf(payload);
  if (p.sequence() <= last) {  // a repeat: acknowledged again when it is the same packet
    const auto answer = [s, digest, last, sequence = p.sequence(), reply](std::optional<PacketDigest> known,
                                                                          const Status& read) {
      if (!read.ok()) return reply(read);
      if (*known != digest)
        return reply(Status(StatusCode::kAlreadyExists,
                            fmt::format("packet {} was acknowledged with other content: a sequence number is "
                                        "used once; send new data as {}",
                                        sequence, last + 1)));
      reply(IngestAck{last, s->published().progress});
    };
    if (std::optional<PacketDigest> known = s->job->digest(p.sequence())) {
      answer(known, Status::Ok());
      --in_flight_;
      return;
    }
    // Older than the job's digests: compared with the stored packet, read on the request pool.
    s->strand().Hold();
    requests_.Post([this, s, sequence = p.sequence(), answer] {
      auto stored = storage_.PacketPayload(s->id(), sequence);
      if (stored.ok())
        answer(DigestOf(*stored), Status::Ok());
      else
        answer(std::nullopt,
               StorageFailure(stored.status(), fmt::format("packet {} could not be read", sequence),
                              "send it again"));
      s->strand().Resume([this] { --in_flight_; });
    });
    return;
  }
  if (p.sequence() != last + 1)
    return refuse(FailedPrecondition(fmt::format(
        "sequence {} does not follow the last acknowledged {}: send {} next", p.sequence(), last, last + 1)));
  // Checked against the job as it is, stored, then applied in place (no copy of the job).
  auto prepared = s->job->Prepare(p, digest, config_.limits);
  if (!prepared.ok()) return refuse(prepared.status());
  // The first packet of a caller in this session enters the audit trail, in the packet's transaction.
  const v1::Actor actor = ActorOf(caller);
  std::optional<v1::Audit> audit;
  if (std::none_of(s->audit.fed_by().begin(), s->audit.fed_by().end(),
                   [&](const v1::Actor& a) { return SameActor(a, actor); })) {
    audit = s->audit;
    *audit->add_fed_by() = actor;
  }
  const std::optional<int64_t> last_k = prepared->last_sample_k(), last_n = prepared->last_epoch_n();
  s->strand().Hold();  // until the commit: nothing else of this session runs meanwhile
  // The continuation owns what it needs; the storage calls back once the packet is on disk (or not).
  auto pending = std::make_shared<SessionJob::PreparedPacket>(std::move(prepared).value());
  const int64_t sequence = p.sequence();
  storage_.AppendPacketAsync(
      s->id(), sequence, std::move(payload), last_k, last_n,
      audit ? std::optional<std::string>(audit->SerializeAsString()) : std::nullopt,
      [this, s, caller, &p, pending, audit, started, reply = std::move(reply)](Status stored) mutable {
        s->strand().Resume(
            [this, s, caller, &p, pending, audit, stored, started, reply = std::move(reply)]() mutable {
              Committed(s, caller, p, std::move(*pending), audit, stored, started, std::move(reply));
            });
      });
}

void SessionManager::Committed(const std::shared_ptr<Session>& s, const Caller& caller,
                               const v1::IngestRequest& p, SessionJob::PreparedPacket prepared,
                               std::optional<v1::Audit> audit, Status stored, Clock::time_point started,
                               Reply<IngestAck> reply) {
  const std::string& serial = s->record.serial;
  if (!stored.ok()) {
    Status st = HeldElsewhere(stored)
                    ? stored
                    : StorageFailure(stored, fmt::format("packet {} could not be stored", p.sequence()),
                                     "it is not acknowledged: send it again");
    if (HeldElsewhere(stored)) LetGo(*s, stored.message());
    spdlog::warn("session {} ({}): packet {} refused: {}", s->id(), serial, p.sequence(), st.ToString());
    reply(std::move(st));
    --in_flight_;
    return;
  }
  s->job->Apply(std::move(prepared));
  if (audit) {
    s->audit = *audit;
    spdlog::info("session {} ({}): packets from {} stored, the first is {}", s->id(), serial,
                 caller.ToString(), p.sequence());
  }
  spdlog::debug("session {} ({}): packet {} stored, from {}", s->id(), serial, p.sequence(),
                caller.ToString());
  s->record.last_sequence = p.sequence();
  s->record.last_sample_k = s->job->last_sample_k();
  s->record.last_epoch_n = s->job->last_epoch_n();
  s->last_activity = Clock::now();
  s->last_activity_ns = s->last_activity.time_since_epoch().count();
  s->last_packet_unix_s = std::time(nullptr);
  s->stalled_asked = false;
  metrics_.packets_acknowledged++;
  metrics_.samples_ingested += p.imu().rho_rad_size() / 3;
  metrics_.epochs_ingested += p.epochs_size();
  const ConditionReport& condition = s->job->calibration().condition();
  if (condition.holds != s->condition_reported) {
    s->condition_reported = condition.holds;
    spdlog::info("session {} ({}): {}", s->id(), serial, condition.advice);
  }
  // Published and answered from one Progress; a new epoch or increment asks for the live estimate.
  auto progress = SharedProgressOf(*s);
  s->Publish(progress);
  NotifyAnyWatchers();
  if (s->job->refresh_wanted()) RequestRefresh(s);
  metrics_.ack_latency_s.Observe(std::chrono::duration<double>(Clock::now() - started).count());
  reply(IngestAck{p.sequence(), std::move(progress)});
  --in_flight_;
}

void SessionManager::RequestRefresh(const std::shared_ptr<Session>& s) {
  if (s->refreshing) {  // one at a time: the next one starts when it is done, with everything come meanwhile
    s->refresh_due = true;
    return;
  }
  s->refreshing = true;
  s->refresh_due = false;
  ++in_flight_;
  auto input = s->job->RefreshInputNow(NowUtc());
  solves_.Post([this, s, input, generation = s->job->generation()] {
    // The estimates are published as soon as they are made, before the planner runs (the strand keeps the
    // order: the whole result comes after them).
    const auto take = [this, s, generation](std::shared_ptr<SessionJob::RefreshResult> r) {
      if (s->job && s->record.state == kStateOpen && s->job->generation() == generation) {
        s->job->TakeRefresh(std::move(*r));
        if (s->job->estimate()) s->RecordEstimate(s->job->HistoryPoint());
        Publish(*s);
      }
    };
    const auto estimated = [this, s, take](const SessionJob::RefreshResult& estimates) {
      ++in_flight_;
      s->strand().Post([this, take, r = std::make_shared<SessionJob::RefreshResult>(estimates)] {
        take(r);
        --in_flight_;
      });
    };
    auto result = std::make_shared<SessionJob::RefreshResult>(SessionJob::ComputeRefresh(*input, estimated));
    s->strand().Post([this, s, result, take] {
      s->refreshing = false;
      // Of this job only: one rebuilt meanwhile (abandoned and opened again) has a refresh of its own due.
      take(result);
      if (s->job && s->record.state == kStateOpen && (s->refresh_due || s->job->refresh_wanted()))
        RequestRefresh(s);
      --in_flight_;
    });
  });
}

}  // namespace astrocal::server
