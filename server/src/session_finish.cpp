// A session's end: the final solve (FinishSession) and a cancel. The final solve runs on the solve pool while
// the session's strand is held (so the job is read by it alone and no packet can slip in), then the
// calibration is stored as the serial's next version with the session's final progress; a finish asked for
// meanwhile joins it and gets the same answer.
#include <fmt/format.h>
#include <malloc.h>
#include <spdlog/spdlog.h>

#include "astrocal/adapter/convert.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/version.h"
#include "calibration_document.h"
#include "session_manager.h"
#include "session_support.h"
#include "status_map.h"

namespace astrocal::server {

namespace {

LiveEstimate FinalEstimate(const Calibration& cal, const std::string& now_utc) {
  LiveEstimate e;
  e.estimator = cal.estimate.estimator;
  e.beta_rad = cal.estimate.beta_rad;
  e.sigma_rad = SigmaOf(cal.estimate.P_beta_rad2);
  e.sigma_total_rad = SigmaOf(cal.estimate.P_beta_total_rad2);
  e.increments = static_cast<int>(cal.increments.size());
  e.epoch_n = cal.increments.empty() ? 0 : cal.epochs[static_cast<size_t>(cal.increments.back().to_epoch)].n;
  e.computed_utc = now_utc;
  return e;
}

}  // namespace

void SessionManager::FinishAsync(const Caller& caller, const std::string& id, Reply<v1::Calibration> reply) {
  WithSession(caller, Action::kFinish, id,
              [this, caller, reply = std::move(reply)](Result<std::shared_ptr<Session>> found) mutable {
                if (!found.ok()) return reply(found.status());
                std::shared_ptr<Session> s = *found;
                {
                  std::lock_guard<std::mutex> lock(s->finish_mutex);  // its solve runs: this finish joins it
                  if (s->finishing) return s->finish_waiters.push_back(std::move(reply));
                }
                ExclusiveUntil(s, [this, s, caller, reply = std::move(reply)](Release release) mutable {
                  {
                    std::lock_guard<std::mutex> lock(s->finish_mutex);
                    s->finish_waiters.push_back(std::move(reply));
                    if (s->finishing) return release();  // joined a solve that began meanwhile
                    s->finishing = true;
                  }
                  FinishExclusive(s, caller, std::move(release));
                });
              });
}

void SessionManager::EndFinish(Session& s, const Result<v1::Calibration>& answer, const Release& release) {
  {
    std::lock_guard<std::mutex> lock(s.finish_mutex);
    s.finishing = false;  // published as ended before any caller hears of it
  }
  Publish(s);
  std::vector<Reply<v1::Calibration>> waiters;
  {
    std::lock_guard<std::mutex> lock(s.finish_mutex);
    waiters.swap(s.finish_waiters);
  }
  for (auto& reply : waiters) reply(answer);
  release();
}

void SessionManager::FinishExclusive(const std::shared_ptr<Session>& s, const Caller& caller,
                                     Release release) {
  const std::string& id = s->id();
  const auto answer = [&](const Result<v1::Calibration>& r) { EndFinish(*s, r, release); };
  // An ended session's answer; shared storage: as stored, before and after this server takes it (another
  // server may have finished it meanwhile).
  const auto ended = [&]() -> std::optional<Result<v1::Calibration>> {
    if (s->record.state == kStateCalibrated) {  // a retried finish: the calibration this session made
      auto r = storage_.GetCalibrationOfSession(id);
      if (!r.ok())
        return StorageFailure(r.status(), "session " + id + " is calibrated but its calibration", "");
      return ToApi(*r, true);
    }
    if (s->record.state == kStateCancelled)
      return FailedPrecondition(fmt::format("session {} was cancelled ({}): there is nothing to finish", id,
                                            Quoted(s->record.state_reason, 256)));
    return std::nullopt;
  };
  Refresh(*s);
  if (auto a = ended()) return answer(*a);
  if (Status st = Hold(*s); !st.ok()) return answer(st);  // shared storage: this server's to finish
  if (auto a = ended()) return answer(*a);
  if (!s->job) {  // an abandoned session may still be finished
    if (Status st = RebuildJob(*s); !st.ok()) return answer(st);
  }
  Publish(*s);  // Progress.solving: the session is being solved
  const DeviceDescription& device = s->job->calibration().device();
  const auto others = OtherUnitsOfType(device, s->record.serial);  // one read for both
  auto evidence = ImuTypeEvidenceOf(device, s->record.serial, others);
  auto type = TypeUnitsOf(device, s->record.serial, others);
  // The solve (and the type's robust statistics) on the solve pool; the job is the strand's, which stays
  // held, so nothing changes it meanwhile.
  solves_.Post([this, s, caller, evidence = std::move(evidence), type = std::move(type),
                release = std::move(release)]() mutable {
    if (before_final_solve_) before_final_solve_(s->id());
    const auto t0 = Clock::now();
    Result<Calibration> cal = s->job->Solve(std::move(evidence));
    const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();  // the solve's alone
    std::optional<v1::TypeCheck> type_check;
    if (type && cal.ok()) {  // SPEC §19
      type_check.emplace();
      adapter::ToProto(
          CheckAgainstType(
              type->unit_type, type->units, cal->estimate.beta_rad, cal->estimate.P_beta_total_rad2,
              {.false_alarm = config_.line_type_false_alarm, .min_units = config_.line_type_min_units}),
          &*type_check);
    }
    // Its storage on the request pool.
    requests_.Post([this, s, caller, cal = std::move(cal), type_check = std::move(type_check), seconds,
                    release = std::move(release)]() mutable {
      StoreSolved(s, caller, std::move(cal), std::move(type_check), seconds, std::move(release));
    });
  });
}

void SessionManager::StoreSolved(const std::shared_ptr<Session>& s, const Caller& caller,
                                 Result<Calibration> cal, std::optional<v1::TypeCheck> type_check,
                                 double seconds, Release release) {
  const std::string& id = s->id();
  const auto answer = [&](const Result<v1::Calibration>& r) { EndFinish(*s, r, release); };
  if (!cal.ok()) {
    spdlog::info("session {} ({}): finish refused, nothing stored: {}", id, s->record.serial,
                 cal.status().message());
    if (s->record.state != kStateOpen) ReleaseJob(*s);
    return answer(Status(cal.status().code(),
                         cal.status().message() + " — nothing was stored; the session stays " +
                             (s->record.state == kStateOpen ? "open for more data" : "as it was")));
  }
  const std::string now = NowUtc();
  v1::Audit audit = s->audit;
  *audit.mutable_finished_by() = ActorOf(caller);
  const LiveEstimate stored = FinalEstimate(*cal, now);
  s->RecordEstimate(s->job->HistoryPoint(stored, false));  // the stored one ends the history (SPEC §17)
  CalibrationRecord record = MakeCalibrationRecord(*cal, id, now, config_.estimator_version, seconds, audit,
                                                   HistoryOf(*s), VersionChangeOf(*cal), type_check);
  // The key of the unit's type (SPEC §15, §19), whether or not a model check ran.
  record.imu_type = ImuTypeKey(s->job->calibration().device());
  v1::Progress final_progress;
  s->job->FillProgress(&final_progress);
  final_progress.clear_estimate();
  final_progress.clear_paper_estimate();
  ToProto(stored, final_progress.mutable_estimate());
  final_progress.clear_estimate_failure();
  final_progress.clear_plan();
  final_progress.set_state(v1::CALIBRATED);
  final_progress.set_verdict(adapter::ToProto(cal->verdict.verdict));  // SPEC §17: the calibration's
  final_progress.set_verdict_reason(cal->verdict.reason);
  *final_progress.mutable_audit() = audit;
  auto version =
      storage_.StoreCalibration(record, final_progress.SerializeAsString(), audit.SerializeAsString());
  if (!version.ok()) {
    if (HeldElsewhere(version.status())) {
      LetGo(*s, version.status().message());
      return answer(version.status());
    }
    if (s->record.state != kStateOpen) ReleaseJob(*s);
    return answer(StorageFailure(version.status(), "the calibration could not be stored",
                                 "nothing was stored and the session stays open: finish it again"));
  }
  record.version = *version;
  s->Become(kStateCalibrated, "");
  s->audit = audit;
  s->summary = final_progress;
  s->job.reset();
  malloc_trim(0);
  metrics_.solves++;
  if (cal->estimate.model_check) {
    metrics_.model_checked++;
    if (!cal->estimate.model_check->consistent) {
      metrics_.model_inconsistent++;
      spdlog::warn("session {} ({}): the data contradict the header's error model: {}", id, record.serial,
                   cal->estimate.model_check->advice);
    }
  }
  metrics_.solve_duration_s.Observe(seconds);
  const Vector3d beta_deg = cal->estimate.beta_rad * so3::kRadToDeg;
  spdlog::info("session {} ({}): calibrated as version {} by {}: β = ({:.6f}, {:.6f}, {:.6f})°", id,
               record.serial, record.version, caller.ToString(), beta_deg[0], beta_deg[1], beta_deg[2]);
  answer(ToApi(record, true));
}

void SessionManager::CancelAsync(const Caller& caller, const std::string& id, std::string reason,
                                 Reply<v1::Progress> reply) {
  if (reason.size() > kMaxReasonBytes)
    return reply(
        InvalidArgument(fmt::format("reason is {} bytes; at most {}", reason.size(), kMaxReasonBytes)));
  WithSession(
      caller, Action::kCancel, id,
      [this, caller, reason = std::move(reason),
       reply = std::move(reply)](Result<std::shared_ptr<Session>> found) mutable {
        if (!found.ok()) return reply(found.status());
        std::shared_ptr<Session> s = *found;
        Exclusive(s, [this, s, caller, reason, reply] {
          const std::string& sid = s->id();
          const auto calibrated = [&] {
            return FailedPrecondition(fmt::format(
                "session {} is calibrated: a calibration is never withdrawn by cancelling its session", sid));
          };
          Refresh(*s);  // shared storage: as stored (another server may have ended it)
          if (s->record.state == kStateCalibrated) return reply(calibrated());
          if (s->record.state != kStateCancelled) {
            if (Status st = Hold(*s); !st.ok()) return reply(st);  // this server's to cancel
            if (s->record.state == kStateCalibrated) return reply(calibrated());
          }
          if (s->record.state != kStateCancelled) {
            const std::string why = reason.empty() ? "cancelled by the station" : reason;
            v1::Audit audit = s->audit;
            *audit.mutable_cancelled_by() = ActorOf(caller);
            if (Status st = Leave(*s, kStateCancelled, why, &audit); !st.ok()) {
              if (HeldElsewhere(st)) {
                LetGo(*s, st.message());
                return reply(st);
              }
              return reply(StorageFailure(st, "the session could not be cancelled", "try again"));
            }
            spdlog::info("session {} ({}): cancelled by {}: {}", sid, s->record.serial, caller.ToString(),
                         Quoted(why, 256));
          }
          reply(ProgressOf(*s));
        });
      });
}

}  // namespace astrocal::server
