#include "session_job.h"

#include <fmt/format.h>
#include <google/protobuf/io/coded_stream.h>
#include <openssl/evp.h>

#include <atomic>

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
  // The session is the row's key; the content, what a repeat must match, is the packet without it. Protobuf
  // writes known fields in the order of their numbers, so session_id (field 1, tag 0x0A) comes first and is
  // cut off the front, instead of copying the whole packet to clear it.
  std::string out = packet.SerializeAsString();
  const std::string& id = packet.session_id();
  if (id.empty()) return out;
  const size_t head =
      1 + google::protobuf::io::CodedOutputStream::VarintSize32(static_cast<uint32_t>(id.size()));
  if (out.size() >= head + id.size() && static_cast<unsigned char>(out[0]) == 0x0A &&
      out.compare(head, id.size(), id) == 0) {
    out.erase(0, head + id.size());
    return out;
  }
  v1::IngestRequest copy = packet;  // not the layout above (it always is): the packet copied, its id cleared
  copy.clear_session_id();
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

SessionJob::SessionJob(IncrementalCalibration calibration)
    : calibration_(std::move(calibration)), generation_([] {
        static std::atomic<uint64_t> made{0};
        return ++made;
      }()) {}

Result<std::unique_ptr<SessionJob>> SessionJob::Create(const DeviceDescription& device,
                                                       const CalibrationOptions& options,
                                                       const Vector3d& target_sigma_rad) {
  auto calibration = IncrementalCalibration::Create(device, options);
  if (!calibration.ok()) return calibration.status();
  auto job = std::unique_ptr<SessionJob>(new SessionJob(std::move(calibration).value()));
  job->target_sigma_rad_ = target_sigma_rad;
  return job;
}

std::optional<PacketDigest> SessionJob::digest(int64_t sequence) const {
  const int64_t oldest = packets_ - static_cast<int64_t>(digests_.size()) + 1;
  if (sequence < oldest || sequence > packets_) return std::nullopt;
  return digests_[static_cast<size_t>(sequence - oldest)];
}

Result<SessionJob::PreparedPacket> SessionJob::Prepare(const v1::IngestRequest& p, const PacketDigest& digest,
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
  return PrepareData(p, digest);
}

Result<SessionJob::PreparedPacket> SessionJob::PrepareData(const v1::IngestRequest& p,
                                                           const PacketDigest& digest) const {
  // A packet's epochs come before its samples (an epoch before the sample that closes its interval, SPEC
  // §12). Each is converted and validated once, in the proto's vocabulary.
  PreparedPacket out;
  out.epochs_.reserve(static_cast<size_t>(p.epochs_size()));
  for (int i = 0; i < p.epochs_size(); ++i) {
    auto epoch = adapter::FromProto(p.epochs(i), calibration_.device(), fmt::format("epochs[{}]", i));
    if (!epoch.ok()) return epoch.status();
    out.epochs_.push_back(std::move(epoch).value());
  }
  if (p.has_imu() && p.imu().rho_rad_size() > 0) {
    auto block = adapter::FromProto(p.imu());
    if (!block.ok()) return block.status();
    out.imu_ = std::move(block).value();
  }
  int failed = 0;
  auto prepared = calibration_.Prepare(out.epochs_, out.imu_.first_k, out.imu_.rho_rad, &failed);
  if (!prepared.ok())
    return InvalidArgument((failed >= 0 ? fmt::format("epochs[{}]: ", failed) : std::string("imu: ")) +
                           prepared.status().message())
        .WithField(failed >= 0 ? fmt::format("epochs[{}]", failed) : std::string("imu"));
  out.prepared_ = std::move(prepared).value();
  out.digest_ = digest;
  out.last_epoch_n_ = out.epochs_.empty() ? last_epoch_n_ : std::optional<int64_t>(out.epochs_.back().n);
  out.last_sample_k_ =
      out.imu_.rho_rad.empty()
          ? calibration_.last_sample_index()
          : std::optional<int64_t>(out.imu_.first_k + static_cast<int64_t>(out.imu_.rho_rad.size()) - 1);
  return out;
}

void SessionJob::Apply(PreparedPacket packet) {
  calibration_.Apply(std::move(packet.prepared_));
  last_epoch_n_ = packet.last_epoch_n_;
  digests_.push_back(packet.digest_);
  if (static_cast<int64_t>(digests_.size()) > kDigestsKept) digests_.pop_front();
  ++packets_;
  estimate_stale_ = true;
}

Status SessionJob::ApplyStored(const v1::IngestRequest& packet, const PacketDigest& digest) {
  auto prepared = PrepareData(packet, digest);
  if (!prepared.ok()) return prepared.status();
  Apply(std::move(prepared).value());
  return Status::Ok();
}

bool SessionJob::refresh_wanted() const {
  const IncrementalCalibration& c = calibration_;
  return std::pair<size_t, size_t>(c.epochs().size() + c.dropped_epochs().size(), c.increments().size()) !=
         refreshed_at_;
}

std::shared_ptr<const SessionJob::RefreshInput> SessionJob::RefreshInputNow(
    const std::string& now_utc) const {
  const IncrementalCalibration& c = calibration_;
  auto in = std::make_shared<RefreshInput>();
  in->device = c.device();
  in->options = c.options();
  in->epochs = c.epochs();
  in->increments = c.increments();
  in->condition_holds = c.condition().holds;
  in->seen = {c.epochs().size() + c.dropped_epochs().size(), c.increments().size()};
  in->estimate = estimate_;
  in->paper_estimate = paper_estimate_;
  in->now_utc = now_utc;
  in->target_sigma_rad = target_sigma_rad_;
  in->plan_made_from = plan_made_from_;
  in->plan_C = plan_C_;
  return in;
}

namespace {

LiveEstimate LiveOf(const BetaEstimate& est, const SessionJob::RefreshInput& in) {
  LiveEstimate e;
  e.estimator = est.estimator;
  e.beta_rad = est.beta_rad;
  e.sigma_rad = SigmaOf(est.P_beta_rad2);
  e.sigma_total_rad = SigmaOf(est.P_beta_total_rad2);
  e.increments = static_cast<int>(in.increments.size());
  e.epoch_n = in.epochs[static_cast<size_t>(in.increments.back().to_epoch)].n;
  e.computed_utc = in.now_utc;
  return e;
}

}  // namespace

SessionJob::RefreshResult SessionJob::ComputeRefresh(
    const RefreshInput& in, const std::function<void(const RefreshResult&)>& estimated) {
  RefreshResult out;
  out.seen = in.seen;
  out.estimate = in.estimate;
  out.paper_estimate = in.paper_estimate;
  const SessionView view{&in.device, in.epochs, in.increments};
  if (in.condition_holds && in.increments.size() >= 2) {
    // The configured estimator, as the final solve runs it (SPEC §7, §13, §15).
    if (auto est = Estimate(view, in.options.estimator); est.ok())
      out.estimate = LiveOf(*est, in);
    else
      out.estimate_failure = est.status().message();  // FAILING (SPEC §17) until an estimate succeeds
    // The paper's beside it, warm-started.
    GaussNewtonOptions gn = in.options.estimator.gauss_newton;
    if (in.paper_estimate) gn.beta0_rad = in.paper_estimate->beta_rad;
    if (auto paper = EstimatePaper(in.increments, gn); paper.ok()) {
      AddPaperSystematics(view, *paper);
      paper->estimator = EstimatorKindName(EstimatorKind::kPaper);
      out.paper_estimate = LiveOf(*paper, in);
    }
  }
  // The plan of the next hold (SPEC §16), at the estimate just made, once per new epoch or increment.
  out.plan_made_from = in.plan_made_from;
  out.plan_C = in.plan_C;
  if (!in.device.stand || in.epochs.empty()) return out;
  const std::pair<int64_t, size_t> from{in.epochs.back().n, in.increments.size()};
  if (in.plan_made_from == from) return out;
  if (estimated) estimated(out);  // the plan as it was, the estimates new
  out.planned = true;
  out.plan_made_from = from;
  out.plan_epoch_n = from.first;
  if (out.estimate)
    out.plan_C = so3::EulerToMatrix(out.estimate->beta_rad);
  else if (in.increments.size() >= 2)
    if (Result<Matrix3d> he = HandEyeRotation(in.increments); he.ok()) out.plan_C = *he;
  PlannerOptions o;
  o.target_sigma_rad = in.target_sigma_rad;
  // The star unit's cadence: the shortest interval between two epochs so far (within a hold).
  double spacing = 0.0;
  for (size_t i = 1; i < in.epochs.size(); ++i) {
    const double dt = in.epochs[i].t_s - in.epochs[i - 1].t_s;
    if (dt > 0.0 && (spacing == 0.0 || dt < spacing)) spacing = dt;
  }
  if (spacing >= 1.0 && spacing <= 600.0) o.epoch_spacing_s = spacing;
  Result<HoldPlan> plan = PlanNextHold(view, out.plan_C, o);
  if (plan.ok())
    out.plan = std::move(plan).value();
  else
    out.plan_unavailable = plan.status().message();
  return out;
}

void SessionJob::TakeRefresh(RefreshResult r) {
  refreshed_at_ = r.seen;
  estimate_stale_ = refresh_wanted();
  estimate_ = std::move(r.estimate);
  paper_estimate_ = std::move(r.paper_estimate);
  estimate_failure_ = std::move(r.estimate_failure);
  plan_made_from_ = r.plan_made_from;
  plan_C_ = r.plan_C;
  if (r.planned) {
    plan_ = std::move(r.plan);
    plan_unavailable_ = std::move(r.plan_unavailable);
    plan_epoch_n_ = r.plan_epoch_n;
  }
}

void SessionJob::RefreshEstimate(const std::string& now_utc) {
  TakeRefresh(ComputeRefresh(*RefreshInputNow(now_utc)));
}

void SessionJob::FillProgress(v1::Progress* p) const {
  const IncrementalCalibration& c = calibration_;
  p->set_epochs(static_cast<int64_t>(c.epochs().size()));
  p->set_epochs_dropped(static_cast<int64_t>(c.dropped_epochs().size()));
  p->set_samples(c.samples_integrated());
  p->set_increments_used(static_cast<int>(c.increments().size()));
  p->set_increments_rejected(static_cast<int>(c.rejected().size()));
  adapter::ToProto(c.condition(), p->mutable_condition());
  // The last ten reasons, the rejected increments' then the dropped epochs' (built from the last ten only:
  // a packet's cost does not grow with the session).
  constexpr size_t kReasons = 10;
  const auto& rejected = c.rejected();
  const auto& dropped = c.dropped_epochs();
  const size_t from_dropped = std::min(dropped.size(), kReasons);
  const size_t from_rejected = std::min(rejected.size(), kReasons - from_dropped);
  for (size_t i = rejected.size() - from_rejected; i < rejected.size(); ++i)
    p->add_rejected(rejected[i].reason);
  for (size_t i = dropped.size() - from_dropped; i < dropped.size(); ++i)
    p->add_rejected(fmt::format("epoch {} dropped: {}", dropped[i].n, dropped[i].reason));
  if (estimate_) ToProto(*estimate_, p->mutable_estimate());
  if (paper_estimate_) ToProto(*paper_estimate_, p->mutable_paper_estimate());
  p->set_estimate_failure(estimate_failure_);
  if (c.device().stand) FillPlan(p->mutable_plan());
}

v1::Estimate SessionJob::HistoryPoint(const std::optional<LiveEstimate>& estimate, bool with_plan) const {
  v1::Estimate point;
  if (estimate) {
    ToProto(*estimate, &point);
  } else if (estimate_) {
    ToProto(*estimate_, &point);
  }
  v1::Condition* condition = point.mutable_condition();
  adapter::ToProto(calibration_.condition(), condition);
  condition->clear_bundles();  // the page draws them as they are now; a history keeps the numbers
  condition->clear_advice();
  if (with_plan && calibration_.device().stand) FillPlan(point.mutable_plan());
  return point;
}

void SessionJob::FillPlan(v1::Plan* pl) const {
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

}  // namespace astrocal::server
