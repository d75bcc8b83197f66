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
                                                       const CalibrationOptions& options) {
  auto calibration = IncrementalCalibration::Create(device, options);
  if (!calibration.ok()) return calibration.status();
  return std::unique_ptr<SessionJob>(new SessionJob(std::move(calibration).value()));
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

void SessionJob::RefreshEstimate(const std::string& now_utc) {
  estimate_stale_ = false;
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
}

}  // namespace astrocal::server
