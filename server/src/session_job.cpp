#include "session_job.h"

#include <fmt/format.h>
#include <openssl/evp.h>

#include "astrocal/adapter/convert.h"
#include "astrocal/core/covariance.h"
#include "astrocal/core/so3.h"
#include "storage.h"

namespace astrocal::server {

namespace {

template <typename Repeated>
void AddVec(const Vector3d& v, Repeated* out) {
  for (int i = 0; i < 3; ++i) out->Add(v[i]);
}

}  // namespace

v1::SessionState ToProtoState(const std::string& state) {
  if (state == kStateOpen) return v1::OPEN;
  if (state == kStateCalibrated) return v1::CALIBRATED;
  if (state == kStateCancelled) return v1::CANCELLED;
  if (state == kStateAbandoned) return v1::ABANDONED;
  if (state == kStateNeedsRepair) return v1::NEEDS_REPAIR;
  return v1::SESSION_STATE_UNSPECIFIED;
}

std::string StoredPayload(const v1::IngestRequest& packet) {
  v1::IngestRequest copy = packet;
  copy.clear_session_id();  // the session is the row's key; the content is what a repeat must match
  return copy.SerializeAsString();
}

PacketDigest DigestOf(const std::string& payload) {
  PacketDigest d{};
  unsigned int n = 0;
  EVP_Digest(payload.data(), payload.size(), d.data(), &n, EVP_sha256(), nullptr);
  return d;
}

void ToProto(const LiveEstimate& e, v1::Estimate* out) {
  AddVec(e.beta_rad * so3::kRadToDeg, out->mutable_beta_deg());
  AddVec(e.sigma_rad * so3::kRadToArcsec, out->mutable_sigma_beta_arcsec());
  AddVec(e.sigma_total_rad * so3::kRadToArcsec, out->mutable_sigma_beta_total_arcsec());
  out->set_estimator(e.estimator);
  out->set_increments(e.increments);
  out->set_epoch_n(e.epoch_n);
  out->set_computed_utc(e.computed_utc);
}

Result<std::unique_ptr<SessionJob>> SessionJob::Create(const DeviceDescription& device,
                                                       const CalibrationOptions& options,
                                                       const Vector3d& target_sigma_rad) {
  auto calibration = IncrementalCalibration::Create(device, options);
  if (!calibration.ok()) return calibration.status();
  auto job = std::unique_ptr<SessionJob>(new SessionJob(std::move(calibration).value()));
  job->target_sigma_rad_ = target_sigma_rad;
  return job;
}

Result<std::unique_ptr<SessionJob>> SessionJob::WithPacket(const v1::IngestRequest& p,
                                                           const PacketDigest& digest,
                                                           const Limits& limits) const {
  if (p.epochs_size() > limits.max_epochs_per_packet)
    return Status(StatusCode::kResourceExhausted,
                  fmt::format("{} epochs in one packet; the limit is {} (limits.max_epochs_per_packet)",
                              p.epochs_size(), limits.max_epochs_per_packet));
  for (int i = 0; i < p.epochs_size(); ++i)
    if (p.epochs(i).stars_size() > limits.max_stars_per_epoch)
      return Status(StatusCode::kResourceExhausted,
                    fmt::format("epochs[{}] has {} stars; the limit is {} (limits.max_stars_per_epoch)", i,
                                p.epochs(i).stars_size(), limits.max_stars_per_epoch));
  if (p.imu().rho_rad_size() / 3 > limits.max_samples_per_packet)
    return Status(StatusCode::kResourceExhausted,
                  fmt::format("{} IMU samples in one packet; the limit is {} (limits.max_samples_per_packet)",
                              p.imu().rho_rad_size() / 3, limits.max_samples_per_packet));
  auto copy = std::unique_ptr<SessionJob>(new SessionJob(*this));
  if (Status st = copy->Apply(p); !st.ok()) return st;
  copy->digests_.push_back(digest);
  return copy;
}

Status SessionJob::ApplyStored(const v1::IngestRequest& packet, const PacketDigest& digest) {
  if (Status st = Apply(packet); !st.ok()) return st;
  digests_.push_back(digest);
  return Status::Ok();
}

Status SessionJob::Apply(const v1::IngestRequest& p) {
  // A packet's epochs come before its samples (an epoch before the sample that closes its interval, SPEC
  // §12).
  for (int i = 0; i < p.epochs_size(); ++i) {
    const std::string where = fmt::format("epochs[{}]", i);
    auto epoch = adapter::FromProto(p.epochs(i), calibration_.device(), where);
    if (!epoch.ok()) return epoch.status();
    if (Status st = calibration_.AddEpoch(*epoch); !st.ok())
      return InvalidArgument(where + ": " + st.message());
    last_epoch_n_ = epoch->n;
  }
  if (p.has_imu() && p.imu().rho_rad_size() > 0) {
    auto block = adapter::FromProto(p.imu());
    if (!block.ok()) return block.status();
    if (Status st = calibration_.AddImu(block->first_k, block->rho_rad); !st.ok())
      return InvalidArgument("imu: " + st.message());
  }
  estimate_stale_ = true;
  return Status::Ok();
}

void SessionJob::RefreshPlan() {
  const IncrementalCalibration& c = calibration_;
  if (!c.device().stand || c.epochs().empty()) return;
  const std::pair<int64_t, size_t> from{c.epochs().back().n, c.increments().size()};
  if (plan_made_from_ == from) return;
  plan_made_from_ = from;
  plan_epoch_n_ = from.first;
  if (estimate_)
    plan_C_ = so3::EulerToMatrix(estimate_->beta_rad);
  else if (c.increments().size() >= 2)
    if (Result<Matrix3d> he = HandEyeRotation(c.increments()); he.ok()) plan_C_ = *he;
  PlannerOptions o;
  o.target_sigma_rad = target_sigma_rad_;
  // The star unit's cadence: the shortest interval between two epochs so far (within a hold).
  double spacing = 0.0;
  for (size_t i = 1; i < c.epochs().size(); ++i) {
    const double dt = c.epochs()[i].t_s - c.epochs()[i - 1].t_s;
    if (dt > 0.0 && (spacing == 0.0 || dt < spacing)) spacing = dt;
  }
  if (spacing >= 1.0 && spacing <= 600.0) o.epoch_spacing_s = spacing;
  const SessionView view{&c.device(), c.epochs(), c.increments()};
  Result<HoldPlan> plan = PlanNextHold(view, plan_C_, o);
  if (plan.ok()) {
    plan_ = std::move(plan).value();
    plan_unavailable_.clear();
  } else {
    plan_.reset();
    plan_unavailable_ = plan.status().message();
  }
}

void SessionJob::RefreshEstimate(const std::string& now_utc) {
  estimate_stale_ = false;
  RefreshLiveEstimate(now_utc);
  RefreshPlan();  // at the estimate just made
}

void SessionJob::RefreshLiveEstimate(const std::string& now_utc) {
  const auto& increments = calibration_.increments();
  if (!calibration_.condition().holds || increments.size() < 2) return;
  GaussNewtonOptions gn = calibration_.options().estimator.gauss_newton;
  if (estimate_) gn.beta0_rad = estimate_->beta_rad;  // warm start
  auto est = EstimatePaper(increments, gn);
  if (!est.ok()) return;
  const SessionView view{&calibration_.device(), calibration_.epochs(), increments};
  AddPaperSystematics(view, *est);
  LiveEstimate e;
  e.estimator = EstimatorKindName(EstimatorKind::kPaper);
  e.beta_rad = est->beta_rad;
  e.sigma_rad = SigmaOf(est->P_beta_rad2);
  e.sigma_total_rad = SigmaOf(est->P_beta_total_rad2);
  e.increments = static_cast<int>(increments.size());
  e.epoch_n = calibration_.epochs()[static_cast<size_t>(increments.back().to_epoch)].n;
  e.computed_utc = now_utc;
  estimate_ = e;
}

void SessionJob::FillProgress(v1::Progress* p) const {
  const IncrementalCalibration& c = calibration_;
  p->set_epochs(static_cast<int64_t>(c.epochs().size()));
  p->set_epochs_dropped(static_cast<int64_t>(c.dropped_epochs().size()));
  p->set_samples(c.samples_integrated());
  p->set_increments_used(static_cast<int>(c.increments().size()));
  p->set_increments_rejected(static_cast<int>(c.rejected().size()));
  adapter::ToProto(c.condition(), p->mutable_condition());
  std::vector<std::string> why;
  for (const RejectedIncrement& r : c.rejected()) why.push_back(r.reason);
  for (const DroppedEpoch& d : c.dropped_epochs())
    why.push_back(fmt::format("epoch {} dropped: {}", d.n, d.reason));
  for (size_t i = why.size() > 10 ? why.size() - 10 : 0; i < why.size(); ++i) p->add_rejected(why[i]);
  if (estimate_) ToProto(*estimate_, p->mutable_estimate());
  if (c.device().stand) {
    v1::Plan* pl = p->mutable_plan();
    pl->set_epoch_n(plan_epoch_n_);
    AddVec(target_sigma_rad_ * so3::kRadToArcsec, pl->mutable_target_sigma_arcsec());
    if (!plan_) {
      pl->set_unavailable(plan_unavailable_.empty() ? "no usable epoch yet" : plan_unavailable_);
      return;
    }
    pl->set_next_azimuth_deg(plan_->next_azimuth_rad * so3::kRadToDeg);
    pl->set_next_tilt_deg(plan_->next_tilt_rad * so3::kRadToDeg);
    pl->set_hold_epochs(plan_->hold_epochs);
    AddVec(plan_->predicted_sigma_total_rad * so3::kRadToArcsec, pl->mutable_predicted_sigma_total_arcsec());
    pl->set_enough(plan_->enough);
    pl->set_reason(plan_->reason);
    AddVec(plan_->sigma_total_rad * so3::kRadToArcsec, pl->mutable_sigma_total_arcsec());
    AddVec(plan_->floor_sigma_rad * so3::kRadToArcsec, pl->mutable_floor_sigma_arcsec());
    pl->set_target_reachable(plan_->target_reachable);
    pl->set_station_time_s(plan_->station_time_s);
  }
}

}  // namespace astrocal::server
