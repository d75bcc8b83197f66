// The final solve of a session (FinishSession): the configured estimator on every packet stored, its model
// check (pooled with the earlier units of its IMU type when configured), the calibration stored as the
// serial's next version with the session's final progress.
#include <fmt/format.h>
#include <malloc.h>
#include <spdlog/spdlog.h>

#include "astrocal/core/so3.h"
#include "astrocal/core/version.h"
#include "calibration_document.h"
#include "session_manager.h"
#include "session_support.h"
#include "status_map.h"

namespace astrocal::server {

namespace {

using Clock = std::chrono::steady_clock;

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

Result<v1::Calibration> SessionManager::Finish(const Caller& caller, const std::string& id) {
  auto found = FindFor(caller, Action::kFinish, id);
  if (!found.ok()) return found.status();
  std::shared_ptr<Session> s = *found;
  std::unique_lock<std::mutex> lock(s->mutex);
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
  if (auto answer = ended()) return *answer;
  if (Status st = Hold(*s); !st.ok()) return st;  // shared storage: this server's to finish
  if (auto answer = ended()) return *answer;
  if (!s->job) {  // an abandoned session may still be finished
    if (Status st = RebuildJob(*s); !st.ok()) return st;
  }
  const auto t0 = Clock::now();
  Result<Calibration> cal =
      s->job->Solve(ImuTypeEvidenceOf(s->job->calibration().device(), s->record.serial));
  const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  if (!cal.ok()) {
    metrics_.CountError(GrpcCodeName(cal.status().code()));
    spdlog::info("session {} ({}): finish refused, nothing stored: {}", id, s->record.serial,
                 cal.status().message());
    if (s->record.state != kStateOpen) ReleaseJob(*s);
    return Status(cal.status().code(),
                  cal.status().message() + " — nothing was stored; the session stays " +
                      (s->record.state == kStateOpen ? "open for more data" : "as it was"));
  }
  const std::string now = NowUtc();
  v1::Audit audit = s->audit;
  *audit.mutable_finished_by() = ActorOf(caller);
  CalibrationRecord record =
      MakeCalibrationRecord(*cal, id, now, std::string("astrocal ") + kVersion, seconds, audit);
  if (cal->estimate.model_check) record.imu_type = cal->estimate.model_check->imu_type;
  v1::Progress final_progress;
  s->job->FillProgress(&final_progress);
  final_progress.clear_estimate();
  ToProto(FinalEstimate(*cal, now), final_progress.mutable_estimate());
  final_progress.set_state(v1::CALIBRATED);
  *final_progress.mutable_audit() = audit;
  auto version =
      storage_.StoreCalibration(record, final_progress.SerializeAsString(), audit.SerializeAsString());
  if (!version.ok()) {
    if (HeldElsewhere(version.status())) {
      LetGo(*s, version.status().message());
      return version.status();
    }
    if (s->record.state != kStateOpen) ReleaseJob(*s);
    return StorageFailure(version.status(), "the calibration could not be stored",
                          "nothing was stored and the session stays open: finish it again");
  }
  record.version = *version;
  if (s->record.state == kStateOpen) places_.Give(s->owner);
  s->record.state = kStateCalibrated;
  s->record.state_reason.clear();
  s->audit = audit;
  s->summary = final_progress;
  s->job.reset();
  malloc_trim(0);
  Touch(*s);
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
  lock.unlock();
  s->changed.notify_all();
  return ToApi(record, true);
}

}  // namespace astrocal::server
