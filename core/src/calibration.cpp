// SPEC §4–§9 put together for one session; see calibration.h. The checks at the edge are validation.cpp.
#include "astrocal/core/calibration.h"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <sstream>

#include "astrocal/core/covariance.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/stream_order.h"
#include "astrocal/core/utc.h"
#include "number_text.h"

namespace astrocal {

using internal::NumberText;

Status CalibrationOptions::Validate() const {
  if (Status s = condition.Validate(); !s.ok()) return s;
  if (Status s = estimator.Validate(); !s.ok()) return s;
  if (min_stars_per_epoch < 2) return InvalidArgument("min_stars_per_epoch must be at least 2");
  if (!(max_sample_increment_rad > 0.0)) return InvalidArgument("max_sample_increment_rad must be positive");
  if (Status s = acceptance.Validate(); !s.ok()) return s;
  return Status::Ok();
}

Matrix3d CalibrationCovariance(const Vector3d& beta, const Matrix3d& P_beta) {
  const Matrix3d J = so3::EulerJacobian(beta);
  const Matrix3d P = J * P_beta * J.transpose();
  return Symmetrized(P);
}

Matrix3d MfAttitudeCovariance(const Matrix3d& C, const Matrix3d& P_avu, const Matrix3d& P_clb) {
  const Matrix3d P = C * P_avu * C.transpose() + P_clb;
  return Symmetrized(P);
}

ValidationFigures ComputeValidation(std::span<const EpochAttitude> epochs, std::span<const Increment> inc,
                                    const BetaEstimate& est, const Matrix3d& P_clb) {
  ValidationFigures v;
  for (const Increment& n : inc) {
    IncrementCheck c;
    c.to_epoch_n = n.to_epoch_n;
    c.t_s = epochs[n.to_epoch].t_s;
    c.phi_difference_rad = n.phi_avu_rad - n.phi_imu_rad;
    c.sigma_sum_rad = std::hypot(n.sigma_imu_rad, n.sigma_avu_rad);
    if (std::abs(c.phi_difference_rad) > 3.0 * c.sigma_sum_rad) ++v.increments_beyond_3sigma_before;
    v.before_calibration.push_back(c);
  }
  if (!est.residuals_rad.empty()) {
    for (const Vector3d& f : est.residuals_rad) {
      v.residual_mean_rad += f;
      v.residual_rms_rad += f.cwiseAbs2();
    }
    const double m = static_cast<double>(est.residuals_rad.size());
    v.residual_mean_rad /= m;
    v.residual_rms_rad = (v.residual_rms_rad / m).cwiseSqrt();
  }

  // Fig. 3: C̃(t_En) = C_mf_to_gcrs(t_E1)·A_imu(1→n); a rejected increment ends a chain, the next starts anew.
  const Matrix3d& C = est.C_vf_to_mf;
  Matrix3d C_prop = Matrix3d::Identity(), A_chain = Matrix3d::Identity();
  Matrix3d G = Matrix3d::Zero(), P_mfa_first = Matrix3d::Zero();
  int chain_end = -1;
  Eigen::Vector3i inside = Eigen::Vector3i::Zero();
  int points = 0;
  for (const Increment& n : inc) {
    if (n.from_epoch != chain_end) {
      const EpochAttitude& e0 = epochs[n.from_epoch];
      C_prop = e0.C_vf_to_gcrs * C.transpose();
      A_chain.setIdentity();
      G.setZero();
      P_mfa_first = MfAttitudeCovariance(C, e0.P_avu_rad2, P_clb);
    }
    const EpochAttitude& e = epochs[n.to_epoch];
    C_prop = C_prop * n.A_imu;
    A_chain = A_chain * n.A_imu;
    G = n.A_imu.transpose() * G * n.A_imu + n.E_imu_rad2;
    chain_end = n.to_epoch;
    const Matrix3d C_mf_to_gcrs = e.C_vf_to_gcrs * C.transpose();
    DeadReckoningPoint p;
    p.epoch_n = e.n;
    p.t_s = e.t_s;
    p.theta_difference_rad = so3::Log(C_prop.transpose() * C_mf_to_gcrs);
    const Matrix3d P =
        G + MfAttitudeCovariance(C, e.P_avu_rad2, P_clb) + A_chain.transpose() * P_mfa_first * A_chain;
    p.sigma_rad = SigmaOf(P);
    for (int i = 0; i < 3; ++i)
      if (std::abs(p.theta_difference_rad[i]) <= 3.0 * p.sigma_rad[i]) ++inside[i];
    ++points;
    v.dead_reckoning.push_back(p);
  }
  if (points > 0) {
    v.fraction_inside_3sigma = inside.cast<double>() / points;
    v.fraction_inside_3sigma_all = inside.sum() / (3.0 * points);
  }
  return v;
}

IncrementalCalibration::IncrementalCalibration(DeviceDescription device, CalibrationOptions options)
    : device_(std::move(device)),
      options_(options),
      star_unit_(device_, options_.star_unit),
      integrator_(device_.imu),
      tracker_(options_.condition),
      condition_(tracker_.Report()) {}

Result<IncrementalCalibration> IncrementalCalibration::Create(DeviceDescription device,
                                                              CalibrationOptions options) {
  if (Status s = options.Validate(); !s.ok()) return s;
  return IncrementalCalibration(std::move(device), options);
}

Result<IncrementalCalibration::Prepared> IncrementalCalibration::Prepare(
    std::span<const EpochMeasurement> epochs, int64_t first_k, std::span<const Vector3d> rho,
    int* failed) const {
  // The session's order as it stands, advanced through the data as AddEpoch and AddImu would advance it.
  bool has_epoch = has_epoch_;
  int64_t last_epoch_n = last_epoch_n_;
  std::optional<double> last_kept_t_s;  // of the last epoch with an attitude
  if (!epochs_.empty()) last_kept_t_s = epochs_.back().t_s;
  GyroIntegrator::Order order = integrator_.order();
  Prepared out;
  out.epochs.reserve(epochs.size());
  for (size_t i = 0; i < epochs.size(); ++i) {
    const EpochMeasurement& epoch = epochs[i];
    const auto refuse = [&](std::string message) {
      if (failed) *failed = static_cast<int>(i);
      return InvalidArgument("epoch " + std::to_string(epoch.n) + ": " + message);
    };
    if (has_epoch && epoch.n <= last_epoch_n)
      return refuse("\"n\" does not follow the previous epoch " + std::to_string(last_epoch_n) +
                    ": epochs must come in increasing order");
    Prepared::Epoch e;
    e.n = epoch.n;
    e.t_s = epoch.t_s;
    if (static_cast<int>(epoch.stars.size()) < options_.min_stars_per_epoch) {
      // Time order is still checked so that a dropped epoch cannot hide a stream out of order.
      if (last_kept_t_s && epoch.t_s <= *last_kept_t_s) return refuse("\"t_s\" goes back in time");
      e.dropped_reason = "only " + std::to_string(epoch.stars.size()) + " star(s); at least " +
                         std::to_string(options_.min_stars_per_epoch) + " are needed";
    } else if (Result<EpochAttitude> attitude = star_unit_.Solve(epoch); !attitude.ok()) {
      e.dropped_reason = attitude.status().message();
    } else {
      if (Status s = integrator_.CheckEpochTime(epoch.t_s, &order); !s.ok()) return refuse(s.message());
      e.attitude = std::move(attitude).value();
      last_kept_t_s = epoch.t_s;
    }
    has_epoch = true;
    last_epoch_n = epoch.n;
    out.epochs.push_back(std::move(e));
  }
  if (!rho.empty()) {
    const auto refuse = [&](std::string message) {
      if (failed) *failed = -1;
      return InvalidArgument(std::move(message));
    };
    if (first_k < 0) return refuse("IMU sample index k=" + std::to_string(first_k) + " is negative");
    // Indices going back: the integrator's own check (one message). A jump forward: the gap policy.
    if (order.has_samples && first_k > order.last_sample + 1 && last_kept_t_s &&
        options_.gaps == GapPolicy::kRefuse)
      return refuse("IMU samples k=" + std::to_string(order.last_sample + 1) + ".." +
                    std::to_string(first_k - 1) + " are missing inside an epoch interval (after epoch " +
                    std::to_string(last_epoch_n) + "); a gap there is refused: send them");
    for (size_t i = 0; i < rho.size(); ++i) {
      const int64_t k = first_k + static_cast<int64_t>(i);
      if (!rho[i].allFinite())
        return refuse("IMU sample k=" + std::to_string(k) + ": \"rho_rad\" is not finite");
      if (rho[i].norm() > options_.max_sample_increment_rad)
        return refuse("IMU sample k=" + std::to_string(k) + ": |rho_rad| = " + NumberText(rho[i].norm()) +
                      " rad is not a gyro increment (limit " + NumberText(options_.max_sample_increment_rad) +
                      " rad)");
    }
    if (Status s = integrator_.CheckSamples(first_k, rho.size(), &order); !s.ok()) return refuse(s.message());
    out.first_k = first_k;
    out.rho_rad = rho;
  }
  return out;
}

void IncrementalCalibration::Apply(Prepared p) {
  for (Prepared::Epoch& e : p.epochs) {
    if (e.attitude) {
      const Status announced = integrator_.AddEpochTime(e.t_s);
      assert(announced.ok() && "Prepare checked the epoch's time");
      (void)announced;
      epochs_.push_back(std::move(*e.attitude));
    } else {
      dropped_.push_back({e.n, e.t_s, std::move(e.dropped_reason)});
    }
    has_epoch_ = true;
    last_epoch_n_ = e.n;
  }
  if (p.rho_rad.empty()) return;
  scratch_.clear();
  const Status taken = integrator_.AddSamples(p.first_k, p.rho_rad.data(), p.rho_rad.size(), &scratch_);
  assert(taken.ok() && "Prepare checked the samples' order");
  (void)taken;
  samples_ += static_cast<int64_t>(p.rho_rad.size());
  TakeIntervals(scratch_);
}

Status IncrementalCalibration::AddEpoch(const EpochMeasurement& epoch) {
  auto prepared = Prepare(std::span<const EpochMeasurement>(&epoch, 1), 0, {});
  if (!prepared.ok()) return prepared.status();
  Apply(std::move(prepared).value());
  return Status::Ok();
}

Status IncrementalCalibration::AddImu(int64_t first_k, std::span<const Vector3d> rho) {
  auto prepared = Prepare({}, first_k, rho);
  if (!prepared.ok()) return prepared.status();
  Apply(std::move(prepared).value());
  return Status::Ok();
}

void IncrementalCalibration::TakeIntervals(std::vector<ImuInterval>& closed) {
  if (closed.empty()) return;
  for (ImuInterval& iv : closed) {
    const EpochAttitude& a = epochs_[iv.from_epoch];
    const EpochAttitude& b = epochs_[iv.to_epoch];
    if (!iv.usable) {
      rejected_.push_back(
          {a.n, b.n, "increment " + std::to_string(a.n) + "→" + std::to_string(b.n) + ": " + iv.reason});
      continue;
    }
    Increment inc;
    inc.from_epoch_n = a.n;
    inc.to_epoch_n = b.n;
    inc.from_epoch = iv.from_epoch;
    inc.to_epoch = iv.to_epoch;
    inc.A_imu = iv.A_imu;
    inc.E_imu_rad2 = iv.E_imu_rad2;
    inc.E_white_rad2 = iv.E_white_rad2;
    inc.S_imu = iv.S_imu;
    inc.A_avu = StarIncrement(a.C_vf_to_gcrs, b.C_vf_to_gcrs);
    inc.P_eps_avu_rad2 = StarIncrementCovariance(inc.A_avu, a.P_avu_rad2, b.P_avu_rad2);
    const so3::AxisAngle imu_axis = so3::ToAxisAngle(inc.A_imu);
    const so3::AxisAngle avu_axis = so3::ToAxisAngle(inc.A_avu);
    inc.phi_imu_rad = imu_axis.angle_rad;
    inc.phi_avu_rad = avu_axis.angle_rad;
    inc.axis_mf = imu_axis.axis;
    inc.axis_vf = avu_axis.axis;
    inc.sigma_imu_rad = std::sqrt(std::max(inc.E_imu_rad2.trace(), 0.0));
    inc.sigma_avu_rad = std::sqrt(std::max(inc.P_eps_avu_rad2.trace(), 0.0));
    inc.first_sample = iv.first_sample;
    inc.last_sample = iv.last_sample;
    tracker_.Add(inc);
    increments_.push_back(std::move(inc));
  }
  condition_ = tracker_.Report();
}

Result<Calibration> IncrementalCalibration::Solve() const {
  return Solve(options_.estimator);
}

Result<Calibration> IncrementalCalibration::Solve(const EstimatorOptions& options) const {
  if (increments_.size() < 2) {
    return InvalidArgument("too few increments: " + std::to_string(increments_.size()) + " usable (" +
                           std::to_string(rejected_.size()) + " rejected) from " +
                           std::to_string(epochs_.size()) + " usable epochs; at least 2 are needed");
  }
  if (!condition_.holds)
    return FailedPrecondition("the two-distinct-axes condition fails: " + condition_.advice);
  const SessionView view{&device_, epochs_, increments_};
  Calibration cal;
  cal.serial = device_.serial;
  // The paper's estimate is always computed (§7.4: reported beside the better one).
  EstimatorOptions paper_options = options;
  paper_options.kind = EstimatorKind::kPaper;
  Result<BetaEstimate> paper = Estimate(view, paper_options);
  if (paper.ok()) {
    cal.paper = paper.value();
  } else {
    cal.paper_status = paper.status().message();
  }
  if (options.kind == EstimatorKind::kPaper) {
    if (!paper.ok()) return paper.status();
    cal.estimate = std::move(paper).value();
  } else {
    Result<BetaEstimate> est = Estimate(view, options);
    if (!est.ok()) return est.status();
    cal.estimate = std::move(est).value();
  }
  if (Result<CramerRaoBound> crb = ComputeCramerRao(view, cal.estimate.C_vf_to_mf); crb.ok())
    cal.cramer_rao = crb.value();
  cal.P_clb_rad2 = CalibrationCovariance(cal.estimate.beta_rad, cal.estimate.P_beta_total_rad2);
  cal.epochs = epochs_;
  for (const EpochAttitude& e : epochs_)
    cal.P_mfa_rad2.push_back(MfAttitudeCovariance(cal.estimate.C_vf_to_mf, e.P_avu_rad2, cal.P_clb_rad2));
  cal.increments = increments_;
  cal.rejected = rejected_;
  cal.dropped_epochs = dropped_;
  cal.condition = condition_;
  cal.validation = ComputeValidation(epochs_, increments_, cal.estimate, cal.P_clb_rad2);
  cal.session_start_utc = FormatUtc(device_.t0_utc);
  cal.imu_samples = samples_;
  cal.unit_type = device_.unit_type;
  cal.acceptance = options_.acceptance;
  cal.verdict = JudgeCalibration(cal.estimate, options_.acceptance);  // SPEC §17
  return cal;
}

Status ReplaySession(std::span<const EpochMeasurement> epochs, std::span<const ImuBlock> imu,
                     IncrementalCalibration& cal) {
  StreamVisitor visit;
  visit.on_epoch = [&](size_t e) { return cal.AddEpoch(epochs[e]); };
  visit.on_samples = [&](size_t b, size_t first, size_t count) {
    const ImuBlock& block = imu[b];
    return cal.AddImu(block.first_k + static_cast<int64_t>(first),
                      std::span<const Vector3d>(block.rho_rad.data() + first, count));
  };
  return ForEachInStreamOrder(epochs, imu, cal.device().imu, visit);
}

}  // namespace astrocal
