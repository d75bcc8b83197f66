// SPEC §4–§9 put together for one session; see calibration.h.
#include "astrocal/core/calibration.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cctype>
#include <cmath>
#include <sstream>
#include <unordered_set>

#include "astrocal/core/covariance.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/stream_order.h"

namespace astrocal {

namespace {

bool Finite(const Vector3d& v) {
  return v.allFinite();
}

std::string Fmt(double x, int precision = 6) {
  std::ostringstream os;
  os.precision(precision);
  os << x;
  return os.str();
}

}  // namespace

Status CalibrationOptions::Validate() const {
  if (Status s = condition.Validate(); !s.ok()) return s;
  if (Status s = estimator.Validate(); !s.ok()) return s;
  if (min_stars_per_epoch < 2) return InvalidArgument("min_stars_per_epoch must be at least 2");
  if (!(max_sample_increment_rad > 0.0)) return InvalidArgument("max_sample_increment_rad must be positive");
  return Status::Ok();
}

const FieldVocabulary kServiceFields = {"imu.period_s",
                                        "imu.t_imu0_s",
                                        "imu.sigma_misalignment_rad",
                                        "imu.sigma_scale_factor",
                                        "imu.arw_rad_per_sqrt_s",
                                        "imu.sigma_bias_rad_per_s",
                                        "site.latitude_rad",
                                        "site.longitude_rad",
                                        "site.height_m",
                                        "site.refractive_index",
                                        "alpha_rad",
                                        "alpha_cov_rad2",
                                        "sigma_star_rad",
                                        "enu_rad",
                                        "sigma_rad",
                                        "stand",
                                        "stand_rad",
                                        1.0,
                                        " rad",
                                        1.0,
                                        " rad"};

const FieldVocabulary kSessionFileFields = {"imu.period_s",
                                            "imu.t_imu0_s",
                                            "imu.sigma_misalignment_arcsec",
                                            "imu.sigma_scale_factor",
                                            "imu.arw_deg_per_sqrt_h",
                                            "imu.sigma_bias_deg_per_h",
                                            "site.latitude_deg",
                                            "site.longitude_deg",
                                            "site.height_m",
                                            "site.refractive_index",
                                            "alpha_deg",
                                            "alpha_cov_arcsec2",
                                            "sigma_star_arcsec",
                                            "enu_deg",
                                            "sigma_arcsec",
                                            "stand",
                                            "stand_deg",
                                            so3::kRadToDeg,
                                            "°",
                                            so3::kRadToArcsec,
                                            "″"};

namespace {

// 'field' in double quotes, as the messages cite it.
std::string Q(const char* field) {
  return std::string("\"") + field + "\"";
}

}  // namespace

Status ValidateDevice(const DeviceDescription& d, const FieldVocabulary& v) {
  const ImuSpec& imu = d.imu;
  // A serial names the unit in paths (REST), file names and logs: letters, digits, '.', '_', '-'.
  const bool serial_ok =
      !d.serial.empty() && d.serial.size() <= kMaxSerialLength &&
      std::all_of(d.serial.begin(), d.serial.end(), [](char c) {
        return std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-';
      });
  if (!serial_ok)
    return InvalidArgument("header: \"serial\" must be 1 to " + std::to_string(kMaxSerialLength) +
                           " characters of A-Z, a-z, 0-9, '.', '_' and '-'; got " + Quoted(d.serial));
  if (!(std::isfinite(imu.period_s) && imu.period_s > 0.0 && imu.period_s <= 1.0))
    return InvalidArgument("header: " + Q(v.imu_period) + " must be in (0, 1] s, got " + Fmt(imu.period_s));
  if (!std::isfinite(imu.t_imu0_s)) return InvalidArgument("header: " + Q(v.imu_t0) + " is not finite");
  const double specs[] = {imu.sigma_misalignment_rad, imu.sigma_scale_factor, imu.arw_rad_per_sqrt_s,
                          imu.sigma_bias_rad_per_s};
  const char* names[] = {v.sigma_misalignment, v.sigma_scale_factor, v.arw, v.sigma_bias};
  for (int i = 0; i < 4; ++i) {
    if (!(std::isfinite(specs[i]) && specs[i] >= 0.0))
      return InvalidArgument("header: " + Q(names[i]) + " must be finite and not negative");
  }
  const double a = v.angle_scale;
  if (!(std::isfinite(d.site.latitude_rad) && std::abs(d.site.latitude_rad) <= 0.5 * so3::kPi))
    return InvalidArgument("header: " + Q(v.latitude) + " must be in [" + Fmt(-0.5 * so3::kPi * a) + ", " +
                           Fmt(0.5 * so3::kPi * a) + "]" + v.angle_unit);
  if (!std::isfinite(d.site.longitude_rad))
    return InvalidArgument("header: " + Q(v.longitude) + " is not finite");
  if (!(std::isfinite(d.site.height_m) && d.site.height_m > -500.0 && d.site.height_m < 11000.0))
    return InvalidArgument("header: " + Q(v.height) + " must be in (−500, 11000) m, got " +
                           Fmt(d.site.height_m));
  if (d.site.refractive_index && !(std::isfinite(*d.site.refractive_index) &&
                                   *d.site.refractive_index >= 1.0 && *d.site.refractive_index < 1.001))
    return InvalidArgument("header: " + Q(v.refractive_index) + " must be in [1, 1.001), got " +
                           Fmt(*d.site.refractive_index, 9));
  if (d.cameras.empty())
    return InvalidArgument("header: \"cameras\" is empty: a star unit has at least one camera");
  if (d.cameras.size() > kMaxCameras)
    return InvalidArgument("header: " + std::to_string(d.cameras.size()) +
                           " cameras; a star unit has at most " + std::to_string(kMaxCameras));
  std::unordered_set<int> ids;
  for (size_t i = 0; i < d.cameras.size(); ++i) {
    const CameraSpec& c = d.cameras[i];
    const std::string where = "header: camera " + std::to_string(i) + " (id " + std::to_string(c.id) + "): ";
    if (!ids.insert(c.id).second) return InvalidArgument(where + "\"id\" is used twice");
    if (!Finite(c.alpha_rad)) return InvalidArgument(where + Q(v.alpha) + " is not finite");
    if (i == 0 && c.alpha_rad.norm() > 1e-12)
      return InvalidArgument(where + "the first camera is VF (SPEC §5.1): its " + Q(v.alpha) +
                             " must be [0, 0, 0]");
    if (!c.P_alpha_rad2.allFinite() ||
        (c.P_alpha_rad2 - c.P_alpha_rad2.transpose()).norm() > 1e-9 * (1.0 + c.P_alpha_rad2.norm()))
      return InvalidArgument(where + Q(v.alpha_cov) + " must be a finite symmetric 3×3 matrix");
    Eigen::SelfAdjointEigenSolver<Matrix3d> eig(c.P_alpha_rad2);
    if (eig.eigenvalues()[0] < -1e-9 * (1.0 + c.P_alpha_rad2.norm()))
      return InvalidArgument(where + Q(v.alpha_cov) + " is not positive semidefinite");
    if (!(std::isfinite(c.sigma_star_rad) && c.sigma_star_rad > 0.0 && c.sigma_star_rad < kMaxSigmaStarRad))
      return InvalidArgument(where + Q(v.sigma_star) + " must be in (0, " +
                             Fmt(kMaxSigmaStarRad * v.small_angle_scale) + ")" + v.small_angle_unit);
  }
  if (d.stand) {
    const StandSpec& s = *d.stand;
    const std::string at = "header: " + Q(v.stand) + ": ";
    const double limit = 0.5 * so3::kPi;
    if (!(std::isfinite(s.tilt_min_rad) && std::isfinite(s.tilt_max_rad) && s.tilt_min_rad < s.tilt_max_rad &&
          s.tilt_min_rad >= -limit && s.tilt_max_rad <= limit))
      return InvalidArgument(at + "the tilt limits must be two increasing angles in [" + Fmt(-limit * a) +
                             ", " + Fmt(limit * a) + "]" + v.angle_unit);
    // At least 0.01 °/s: a slower stand would turn for hours, and the planner predicts every sample of a
    // turn.
    const double min_rate = 0.01 * so3::kDegToRad;
    if (!(std::isfinite(s.max_rate_rad_per_s) && s.max_rate_rad_per_s >= min_rate &&
          s.max_rate_rad_per_s <= 0.5 * so3::kPi))
      return InvalidArgument(at + "the largest rate must be in [" + Fmt(min_rate * a) + ", " +
                             Fmt(0.5 * so3::kPi * a) + "]" + v.angle_unit + "/s");
    if (!(std::isfinite(s.settle_s) && s.settle_s >= 0.0 && s.settle_s <= 600.0))
      return InvalidArgument(at + "the settling time must be in [0, 600] s");
    if (!Finite(s.mount_rad)) return InvalidArgument(at + "the mounting angles are not finite");
  }
  return Status::Ok();
}

Status ValidateEpoch(const DeviceDescription& d, const EpochMeasurement& e, const FieldVocabulary& v) {
  const std::string where = "epoch " + std::to_string(e.n) + ": ";
  if (!std::isfinite(e.t_s)) return InvalidArgument(where + "\"t_s\" is not finite");
  if (e.enu_rad && !Finite(*e.enu_rad)) return InvalidArgument(where + Q(v.enu) + " is not finite");
  if (e.stand_rad && !e.stand_rad->allFinite())
    return InvalidArgument(where + Q(v.stand_angles) + " is not finite");
  if (e.stand_rad && d.stand &&
      ((*e.stand_rad)[1] < d.stand->tilt_min_rad - 1e-6 || (*e.stand_rad)[1] > d.stand->tilt_max_rad + 1e-6))
    return InvalidArgument(where + "the tilt of " + Q(v.stand_angles) + " (" +
                           Fmt((*e.stand_rad)[1] * v.angle_scale) + v.angle_unit +
                           ") is outside the stand's tilt limits");
  for (size_t j = 0; j < e.stars.size(); ++j) {
    const StarObservation& s = e.stars[j];
    const std::string at = where + "star " + std::to_string(j) + ": ";
    if (s.camera_index < 0 || s.camera_index >= static_cast<int>(d.cameras.size()))
      return InvalidArgument(at + "\"camera\" is not a camera of the header");
    if (!Finite(s.b_cf)) return InvalidArgument(at + "\"b\" is not finite");
    if (!Finite(s.r_gcrs)) return InvalidArgument(at + "\"r\" is not finite");
    if (std::abs(s.b_cf.norm() - 1.0) > 1e-6)
      return InvalidArgument(at + "\"b\" is not a unit vector (|b| = " + Fmt(s.b_cf.norm(), 9) + ")");
    if (std::abs(s.r_gcrs.norm() - 1.0) > 1e-6)
      return InvalidArgument(at + "\"r\" is not a unit vector (|r| = " + Fmt(s.r_gcrs.norm(), 9) + ")");
    if (!(std::isfinite(s.sigma_rad) && s.sigma_rad > 0.0 && s.sigma_rad < kMaxSigmaStarRad))
      return InvalidArgument(at + Q(v.star_sigma) + " must be in (0, " +
                             Fmt(kMaxSigmaStarRad * v.small_angle_scale) + ")" + v.small_angle_unit);
  }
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

Status IncrementalCalibration::AddEpoch(const EpochMeasurement& epoch) {
  if (has_epoch_ && epoch.n <= last_epoch_n_) {
    return InvalidArgument("epoch " + std::to_string(epoch.n) +
                           ": \"n\" does not follow the previous epoch " + std::to_string(last_epoch_n_) +
                           ": epochs must come in increasing order");
  }
  const auto drop = [&](std::string reason) {
    dropped_.push_back({epoch.n, epoch.t_s, std::move(reason)});
    has_epoch_ = true;
    last_epoch_n_ = epoch.n;
    return Status::Ok();
  };
  if (static_cast<int>(epoch.stars.size()) < options_.min_stars_per_epoch) {
    // Time order is still checked so that a dropped epoch cannot hide a stream out of order.
    if (!epochs_.empty() && epoch.t_s <= epochs_.back().t_s)
      return InvalidArgument("epoch " + std::to_string(epoch.n) + ": \"t_s\" goes back in time");
    return drop("only " + std::to_string(epoch.stars.size()) + " star(s); at least " +
                std::to_string(options_.min_stars_per_epoch) + " are needed");
  }
  Result<EpochAttitude> attitude = star_unit_.Solve(epoch);
  if (!attitude.ok()) return drop(attitude.status().message());
  if (Status s = integrator_.AddEpochTime(epoch.t_s); !s.ok())
    return InvalidArgument("epoch " + std::to_string(epoch.n) + ": " + s.message());
  epochs_.push_back(std::move(attitude).value());
  has_epoch_ = true;
  last_epoch_n_ = epoch.n;
  return Status::Ok();
}

Status IncrementalCalibration::AddImu(int64_t first_k, std::span<const Vector3d> rho) {
  if (first_k < 0) return InvalidArgument("IMU sample index k=" + std::to_string(first_k) + " is negative");
  // Indices going back: the integrator's own check (one message). A jump forward: the gap policy.
  if (integrator_.has_samples() && first_k > integrator_.last_sample() + 1 && !epochs_.empty() &&
      options_.gaps == GapPolicy::kRefuse)
    return InvalidArgument("IMU samples k=" + std::to_string(integrator_.last_sample() + 1) + ".." +
                           std::to_string(first_k - 1) +
                           " are missing inside an epoch interval (after epoch " +
                           std::to_string(last_epoch_n_) + "); a gap there is refused: send them");
  for (size_t i = 0; i < rho.size(); ++i) {
    const int64_t k = first_k + static_cast<int64_t>(i);
    if (!rho[i].allFinite())
      return InvalidArgument("IMU sample k=" + std::to_string(k) + ": \"rho_rad\" is not finite");
    if (rho[i].norm() > options_.max_sample_increment_rad)
      return InvalidArgument("IMU sample k=" + std::to_string(k) + ": |rho_rad| = " + Fmt(rho[i].norm()) +
                             " rad is not a gyro increment (limit " + Fmt(options_.max_sample_increment_rad) +
                             " rad)");
  }
  scratch_.clear();
  if (Status s = integrator_.AddSamples(first_k, rho.data(), rho.size(), &scratch_); !s.ok()) return s;
  samples_ += static_cast<int64_t>(rho.size());
  TakeIntervals(scratch_);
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
