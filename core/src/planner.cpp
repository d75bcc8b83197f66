// The planner of the next hold and the stop rule (SPEC §16); see planner.h.
#include "astrocal/core/planner.h"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "astrocal/core/covariance.h"
#include "astrocal/core/gyro.h"
#include "astrocal/core/increment.h"
#include "astrocal/core/so3.h"
#include "estimators_internal.h"

namespace astrocal {

using internal::MatrixXd;
using so3::kArcsecToRad;
using so3::kDegToRad;
using so3::kPi;
using so3::kRadToDeg;

namespace {

// A prior of (1 rad)² on β's tangent keeps the information invertible before the two-axes condition holds
// (SPEC §6); once β is determined it changes σ by ~10⁻¹⁰ relative.
constexpr double kWeakPriorOnBetaPerRad2 = 1.0;
// The floor: every candidate's information a thousand times over.
constexpr double kFloorRepeats = 1000.0;
// A candidate longer than this (a slow stand, a long cadence) is not considered: its samples alone would be
// millions.
constexpr double kMaxCandidateS = 3600.0;

std::string Num(double x, const char* format = "%.2f") {
  char buf[64];
  std::snprintf(buf, sizeof buf, format, x);
  return buf;
}

std::string Arcsec3(const Vector3d& v_rad) {
  return "(" + Num(v_rad[0] / kArcsecToRad) + ", " + Num(v_rad[1] / kArcsecToRad) + ", " +
         Num(v_rad[2] / kArcsecToRad) + ")″";
}

// The stand on the rotating Earth from the last epoch on (SPEC §16): ENU turns with the Earth at the site's
// rate, C_enu_to_gcrs(t) = C_enu_to_gcrs(t_L)·Exp(ω_E,enu (t − t_L)); the table at Rz(az)·Rx(tilt) in ENU;
// MF at C_mf_to_table = C_vf_to_table·C_vf_to_mfᵀ on the table.
struct StandGeometry {
  double t_last_s = 0.0;
  Matrix3d C_enu_to_gcrs_last;
  Vector3d earth_rate_enu;
  Matrix3d C_mf_to_table;
  Matrix3d C_vf_to_mf;
  Matrix3d C_enu_to_gcrs(double t_s) const {
    return C_enu_to_gcrs_last * so3::Exp(earth_rate_enu * (t_s - t_last_s));
  }
};

// A single-axis raised-cosine turn (the simulator's profile) of d_az or d_tilt starting at t_turn_s.
struct StandMotion {
  double azimuth0_rad = 0.0, tilt0_rad = 0.0;
  double t_turn_s = 0.0, duration_s = 1.0;
  double d_azimuth_rad = 0.0, d_tilt_rad = 0.0;
  void Angles(double t, double* az, double* tilt, double* az_rate, double* tilt_rate) const {
    const double u = (t - t_turn_s) / duration_s;
    const double p = u <= 0 ? 0.0 : u >= 1 ? 1.0 : 0.5 * (1.0 - std::cos(kPi * u));
    const double r = (u <= 0 || u >= 1) ? 0.0 : 0.5 * kPi * std::sin(kPi * u) / duration_s;
    *az = azimuth0_rad + d_azimuth_rad * p;
    *tilt = tilt0_rad + d_tilt_rad * p;
    *az_rate = d_azimuth_rad * r;
    *tilt_rate = d_tilt_rad * r;
  }
};

Vector3d OmegaMf(const StandGeometry& g, const StandMotion& m, double t) {
  double az, tilt, az_rate, tilt_rate;
  m.Angles(t, &az, &tilt, &az_rate, &tilt_rate);
  return StandBodyRateMf(g.C_mf_to_table, g.earth_rate_enu, az, tilt, az_rate, tilt_rate);
}

Matrix3d VfToGcrs(const StandGeometry& g, const StandMotion& m, double t) {
  double az, tilt, az_rate, tilt_rate;
  m.Angles(t, &az, &tilt, &az_rate, &tilt_rate);
  return g.C_enu_to_gcrs(t) * so3::Rz(az) * so3::Rx(tilt) * g.C_mf_to_table * g.C_vf_to_mf;
}

// The information on the states `keep` with the states `drop` marginalised (Schur complement):
// Λ_kk − Λ_kd Λ_dd⁻¹ Λ_dk; nullopt when Λ_dd is not positive definite.
std::optional<MatrixXd> Marginalised(const MatrixXd& information, const std::vector<int>& keep,
                                     const std::vector<int>& drop) {
  MatrixXd A(keep.size(), keep.size()), B(keep.size(), drop.size()), D(drop.size(), drop.size());
  for (size_t i = 0; i < keep.size(); ++i) {
    for (size_t j = 0; j < keep.size(); ++j) A(i, j) = information(keep[i], keep[j]);
    for (size_t j = 0; j < drop.size(); ++j) B(i, j) = information(keep[i], drop[j]);
  }
  for (size_t i = 0; i < drop.size(); ++i)
    for (size_t j = 0; j < drop.size(); ++j) D(i, j) = information(drop[i], drop[j]);
  if (drop.empty()) return A;
  Eigen::LDLT<MatrixXd> ldlt(D);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 0.0)) return std::nullopt;
  return MatrixXd(A - B * ldlt.solve(B.transpose()));
}

// The information of a candidate on [β, X_last, m, δα] (the new epochs' attitudes marginalised), one matrix
// per hold length 1 … epochs.
struct CandidateInformation {
  std::vector<MatrixXd> by_epochs;  // [h − 1]: after h epochs
  std::vector<double> epoch_times_s;
  bool ok = true;
};

CandidateInformation PredictCandidate(const SessionView& view, const StandGeometry& g, const StandMotion& m,
                                      const std::vector<double>& epoch_times,
                                      const std::vector<Matrix3d>& mean_W, const internal::Systematics& sys,
                                      int base_k) {
  CandidateInformation out;
  out.epoch_times_s = epoch_times;
  const auto Failed = [] {
    CandidateInformation failed;
    failed.ok = false;
    return failed;
  };
  const DeviceDescription& d = *view.device;
  const EpochAttitude& last = view.epochs.back();
  // Noise-free gyro samples through the §4 integrator: A_imu, S_imu and E_white as a real session's.
  GyroIntegrator integrator(d.imu);
  std::vector<ImuInterval> intervals;
  if (!integrator.AddEpochTime(last.t_s).ok()) return Failed();
  for (double t : epoch_times)
    if (!integrator.AddEpochTime(t).ok()) return Failed();
  const double T = d.imu.period_s;
  const int64_t k0 = static_cast<int64_t>(std::floor((last.t_s - d.imu.t_imu0_s) / T)) - 1;
  const int64_t k1 = static_cast<int64_t>(std::ceil((epoch_times.back() - d.imu.t_imu0_s) / T)) + 2;
  std::vector<Vector3d> rho(static_cast<size_t>(k1 - k0 + 1));
  static const double x3[3] = {-0.7745966692414834, 0.0, 0.7745966692414834};
  static const double w3[3] = {5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0};
  // Before the turn and after it the stand is still: the rate is one value there, evaluated once (most
  // samples of a candidate are in its hold; StandMotion's angles at u ≤ 0 and at u ≥ 1 do not depend on t, so
  // the sum below has the same bits as evaluating it at every node).
  const Vector3d w_before = OmegaMf(g, m, m.t_turn_s - 1.0);
  const Vector3d w_after = OmegaMf(g, m, m.t_turn_s + m.duration_s + 1.0);
  for (int64_t k = k0; k <= k1; ++k) {
    const double t1 = d.imu.SampleTime(k), mid = t1 - 0.5 * T;
    const double u_first = (mid + 0.5 * T * x3[0] - m.t_turn_s) / m.duration_s;
    const double u_last = (mid + 0.5 * T * x3[2] - m.t_turn_s) / m.duration_s;
    const Vector3d* still = u_last <= 0 ? &w_before : u_first >= 1 ? &w_after : nullptr;
    Vector3d sum = Vector3d::Zero();
    for (int i = 0; i < 3; ++i) sum += w3[i] * (still ? *still : OmegaMf(g, m, mid + 0.5 * T * x3[i]));
    rho[static_cast<size_t>(k - k0)] = 0.5 * T * sum;
  }
  if (!integrator.AddSamples(k0, rho.data(), rho.size(), &intervals).ok() ||
      intervals.size() != epoch_times.size())
    return Failed();

  std::vector<EpochAttitude> epochs(epoch_times.size() + 1);
  epochs[0].n = last.n;
  epochs[0].t_s = last.t_s;
  epochs[0].C_vf_to_gcrs = last.C_vf_to_gcrs;  // its stars are in the session's information already
  std::vector<Increment> increments;
  for (size_t i = 0; i < epoch_times.size(); ++i) {
    EpochAttitude& e = epochs[i + 1];
    e.n = last.n + static_cast<int64_t>(i) + 1;
    e.t_s = epoch_times[i];
    e.C_vf_to_gcrs = VfToGcrs(g, m, e.t_s);
    e.W_camera = mean_W;
    e.g_camera.assign(mean_W.size(), Vector3d::Zero());
    const ImuInterval& iv = intervals[i];
    if (!iv.usable) return Failed();
    Increment inc;
    inc.from_epoch = static_cast<int>(i);
    inc.to_epoch = static_cast<int>(i) + 1;
    inc.A_imu = iv.A_imu;
    inc.E_imu_rad2 = iv.E_imu_rad2;
    inc.E_white_rad2 = iv.E_white_rad2;
    inc.S_imu = iv.S_imu;
    increments.push_back(inc);
  }
  // Hold length h: the first h new epochs and their increments. The new attitudes are marginalised onto
  // [β (3), X_last (3), m, δα] by the Schur complement.
  for (size_t h = 1; h <= epoch_times.size(); ++h) {
    SessionView part{view.device, std::span<const EpochAttitude>(epochs.data(), h + 1),
                     std::span<const Increment>(increments.data(), h)};
    std::map<int, int> states;
    std::vector<Matrix3d> X;
    for (size_t s = 0; s <= h; ++s) {
      states.emplace(static_cast<int>(s), static_cast<int>(s));
      X.push_back(epochs[s].C_vf_to_gcrs * g.C_vf_to_mf.transpose());
    }
    const internal::JointModel jm = internal::BuildJointModel(part, g.C_vf_to_mf, states, X, sys);
    const int n_new = 3 * static_cast<int>(h);
    std::vector<int> keep, drop;
    for (int i = 0; i < 6; ++i) keep.push_back(i);
    for (int i = 6; i < 6 + n_new; ++i) drop.push_back(i);
    for (int i = jm.off_m; i < jm.size(); ++i) keep.push_back(i);
    if (static_cast<int>(keep.size()) != base_k) return Failed();
    std::optional<MatrixXd> reduced = Marginalised(jm.information, keep, drop);
    if (!reduced) return Failed();
    out.by_epochs.push_back(std::move(*reduced));
  }
  return out;
}

// The session's information on [β, X_last, m, δα], every other epoch's attitude marginalised.
Result<MatrixXd> BaseInformation(const SessionView& view, const Matrix3d& C,
                                 const internal::Systematics& sys) {
  std::map<int, int> states = internal::EpochStates(view.increments);
  const int last = static_cast<int>(view.epochs.size()) - 1;
  if (!states.count(last)) {
    states.emplace(last, 0);
    int i = 0;
    for (auto& [epoch, index] : states) index = i++;
  }
  std::vector<Matrix3d> X(states.size());
  for (const auto& [epoch, s] : states)
    X[static_cast<size_t>(s)] = view.epochs[static_cast<size_t>(epoch)].C_vf_to_gcrs * C.transpose();
  const internal::JointModel jm = internal::BuildJointModel(view, C, states, X, sys);
  MatrixXd full = jm.information + jm.prior;
  full.topLeftCorner<3, 3>() += kWeakPriorOnBetaPerRad2 * Matrix3d::Identity();
  const int x_last = 3 + 3 * states.at(last);
  std::vector<int> keep = {0, 1, 2, x_last, x_last + 1, x_last + 2}, drop;
  for (int i = jm.off_m; i < jm.size(); ++i) keep.push_back(i);
  for (int i = 3; i < jm.off_m; ++i)
    if (i < x_last || i >= x_last + 3) drop.push_back(i);
  std::optional<MatrixXd> reduced = Marginalised(full, keep, drop);
  if (!reduced)
    return FailedPrecondition("the session's information is singular: no epoch attitude is determined");
  return std::move(*reduced);
}

struct Predicted {
  Matrix3d P_theta;  // β's tangent (MF)
  Vector3d sigma_beta_rad;
  bool ok = false;
};

Predicted CovarianceOfBeta(const MatrixXd& information, const Matrix3d& C) {
  Predicted p;
  Eigen::LDLT<MatrixXd> ldlt(information);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 0.0)) return p;
  MatrixXd rhs = MatrixXd::Zero(information.rows(), 3);
  rhs.topRows<3>().setIdentity();
  p.P_theta = Symmetrized(Matrix3d(ldlt.solve(rhs).topRows<3>()));
  p.sigma_beta_rad = SigmaOf(ThetaToBetaCovariance(so3::MatrixToEuler(C), p.P_theta));
  p.ok = p.sigma_beta_rad.allFinite();
  return p;
}

// With a target: Σ over the targeted angles of max(σ/target, 1)² − 1 (zero when every one is reached);
// without: Σ σ² in arcsec².
double Objective(const Vector3d& sigma, const Vector3d& target) {
  double J = 0.0;
  const bool any_target = (target.array() > 0.0).any();
  for (int i = 0; i < 3; ++i) {
    if (any_target) {
      if (target[i] <= 0.0) continue;
      const double r = std::max(sigma[i] / target[i], 1.0);
      J += r * r - 1.0;
    } else {
      J += std::pow(sigma[i] / kArcsecToRad, 2);
    }
  }
  return J;
}

// The least determined rotation of β in VF words: "VF x", or the axis's components.
std::string LeastDeterminedAxis(const Matrix3d& P_theta_mf, const Matrix3d& C_vf_to_mf) {
  Eigen::SelfAdjointEigenSolver<Matrix3d> eig(P_theta_mf);
  const Vector3d v_vf = C_vf_to_mf.transpose() * eig.eigenvectors().col(2);
  int i = 0;
  v_vf.cwiseAbs().maxCoeff(&i);
  if (std::abs(v_vf[i]) >= 0.9) return std::string("VF ") + "xyz"[i];
  const Vector3d u = v_vf[i] < 0 ? Vector3d(-v_vf) : v_vf;
  return "VF [" + Num(u[0]) + ", " + Num(u[1]) + ", " + Num(u[2]) + "]";
}

std::string Signed(double deg) {
  return Num(deg, "%+.0f") + "°";
}

}  // namespace

Vector3d StandBodyRateMf(const Matrix3d& C_mf_to_table, const Vector3d& earth_rate_enu, double az,
                         double tilt, double az_rate, double tilt_rate) {
  const Matrix3d Rx = so3::Rx(tilt);
  const Matrix3d C_table_to_enu = so3::Rz(az) * Rx;
  const Vector3d w_table = C_table_to_enu.transpose() * earth_rate_enu +
                           Rx.transpose() * Vector3d::UnitZ() * az_rate + Vector3d::UnitX() * tilt_rate;
  return C_mf_to_table.transpose() * w_table;
}

double StandTurnDuration(const StandSpec& stand, double angle_rad) {
  return std::max(1.0, 0.5 * kPi * std::abs(angle_rad) / stand.max_rate_rad_per_s);
}

Status PlannerOptions::Validate() const {
  if (!(target_sigma_rad.allFinite() && (target_sigma_rad.array() >= 0.0).all()))
    return InvalidArgument("the planner's target σ must be finite and not negative");
  if (!(std::isfinite(min_gain_per_minute) && min_gain_per_minute >= 0.0))
    return InvalidArgument("the planner's min_gain_per_minute must be finite and not negative");
  if (!(std::isfinite(epoch_spacing_s) && epoch_spacing_s > 0.0 && epoch_spacing_s <= 3600.0))
    return InvalidArgument("the planner's epoch spacing must be in (0, 3600] s");
  if (hold_epochs.empty()) return InvalidArgument("the planner needs at least one hold length");
  for (int h : hold_epochs)
    if (h < 1 || h > 100) return InvalidArgument("a planned hold has 1 to 100 epochs");
  if (!(std::isfinite(tilt_step_rad) && tilt_step_rad > 0.0))
    return InvalidArgument("the planner's tilt step must be positive");
  for (double a : azimuth_steps_rad)
    if (!(std::isfinite(a) && a != 0.0))
      return InvalidArgument("an azimuth step must be finite and not zero");
  return Status::Ok();
}

Result<HoldPlan> PlanNextHold(const SessionView& view, const Matrix3d& C, const PlannerOptions& options) {
  if (Status s = options.Validate(); !s.ok()) return s;
  if (view.device == nullptr) return InvalidArgument("the planner needs the session's device");
  if (!view.device->stand)
    return FailedPrecondition("the header describes no stand (\"stand\"): the planner needs its limits");
  if (view.epochs.empty())
    return FailedPrecondition("no usable epoch yet: the planner starts after the first");
  const EpochAttitude& last = view.epochs.back();
  if (!last.stand_rad)
    return FailedPrecondition(
        "epoch " + std::to_string(last.n) +
        " carries no stand angles (\"stand_deg\"): the planner needs where the stand is");
  const StandSpec& stand = *view.device->stand;
  const internal::Systematics sys = internal::ActiveSystematics(*view.device);
  Result<MatrixXd> base = BaseInformation(view, C, sys);
  if (!base.ok()) return base.status();
  const int base_k = static_cast<int>(base->rows());

  // The session's mean star pattern per camera (the information of one epoch's stars in VF).
  std::vector<Matrix3d> mean_W(view.device->cameras.size(), Matrix3d::Zero());
  for (const EpochAttitude& e : view.epochs)
    for (size_t i = 0; i < e.W_camera.size() && i < mean_W.size(); ++i)
      mean_W[i] += e.W_camera[i] / static_cast<double>(view.epochs.size());

  StandGeometry g;
  g.t_last_s = last.t_s;
  g.C_vf_to_mf = C;
  const Matrix3d C_vf_to_table = so3::EulerToMatrix(stand.mount_rad);
  const double az0 = (*last.stand_rad)[0], tilt0 = (*last.stand_rad)[1];
  g.C_enu_to_gcrs_last = last.C_vf_to_gcrs * (so3::Rz(az0) * so3::Rx(tilt0) * C_vf_to_table).transpose();
  const double lat = view.device->site.latitude_rad;
  g.earth_rate_enu = kEarthRotationRateRadPerS * Vector3d(0.0, std::cos(lat), std::sin(lat));
  g.C_mf_to_table = C_vf_to_table * C.transpose();

  // Candidate turns: azimuth steps at this tilt, and tilt levels within the limits.
  std::vector<StandMotion> motions;
  std::vector<double> az_steps = options.azimuth_steps_rad;
  if (az_steps.empty())
    for (double deg : {15.0, -15.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 180.0})
      az_steps.push_back(deg * kDegToRad);
  for (double step : az_steps) motions.push_back({az0, tilt0, 0.0, 1.0, step, 0.0});
  std::vector<double> tilts = {0.0};
  for (double t = stand.tilt_min_rad; t <= stand.tilt_max_rad + 1e-9; t += options.tilt_step_rad)
    tilts.push_back(t);
  tilts.push_back(stand.tilt_max_rad);
  std::sort(tilts.begin(), tilts.end());
  tilts.erase(
      std::unique(tilts.begin(), tilts.end(), [](double a, double b) { return std::abs(a - b) < 1e-6; }),
      tilts.end());
  for (double t : tilts)
    if (t >= stand.tilt_min_rad - 1e-9 && t <= stand.tilt_max_rad + 1e-9 &&
        std::abs(t - tilt0) >= 5.0 * kDegToRad)
      motions.push_back({az0, tilt0, 0.0, 1.0, 0.0, t - tilt0});

  const int max_h = *std::max_element(options.hold_epochs.begin(), options.hold_epochs.end());
  const Predicted now = CovarianceOfBeta(*base, C);
  if (!now.ok) return FailedPrecondition("the session's information is singular");
  const double J_now = Objective(now.sigma_beta_rad, options.target_sigma_rad);

  HoldPlan plan;
  plan.sigma_total_rad = now.sigma_beta_rad;
  MatrixXd floor_info = *base;
  for (StandMotion& m : motions) {
    const double angle = std::abs(m.d_azimuth_rad) + std::abs(m.d_tilt_rad);
    m.t_turn_s = last.t_s + stand.settle_s;
    m.duration_s = StandTurnDuration(stand, angle);
    std::vector<double> times;
    for (int h = 0; h < max_h; ++h)
      times.push_back(m.t_turn_s + m.duration_s + stand.settle_s + h * options.epoch_spacing_s);
    if (times.back() - last.t_s > kMaxCandidateS) continue;  // hours of station time: not a candidate
    const CandidateInformation info = PredictCandidate(view, g, m, times, mean_W, sys, base_k);
    if (!info.ok) continue;
    floor_info += kFloorRepeats * info.by_epochs.back();
    for (int h : options.hold_epochs) {
      const Predicted after = CovarianceOfBeta(*base + info.by_epochs[static_cast<size_t>(h - 1)], C);
      if (!after.ok) continue;
      HoldCandidate c;
      c.azimuth_rad = m.azimuth0_rad + m.d_azimuth_rad;
      c.tilt_rad = m.tilt0_rad + m.d_tilt_rad;
      c.hold_epochs = h;
      c.station_time_s = times[static_cast<size_t>(h - 1)] - last.t_s;
      c.predicted_sigma_total_rad = after.sigma_beta_rad;
      const double J = Objective(after.sigma_beta_rad, options.target_sigma_rad);
      c.gain_per_minute = J_now > 0.0 ? (J_now - J) / J_now / (c.station_time_s / 60.0) : 0.0;
      plan.candidates.push_back(c);
    }
  }
  if (plan.candidates.empty())
    return FailedPrecondition("no turn within the stand's limits could be predicted from epoch " +
                              std::to_string(last.n));
  std::stable_sort(
      plan.candidates.begin(), plan.candidates.end(),
      [](const HoldCandidate& a, const HoldCandidate& b) { return a.gain_per_minute > b.gain_per_minute; });
  const HoldCandidate& best = plan.candidates.front();
  plan.next_azimuth_rad = best.azimuth_rad;
  plan.next_tilt_rad = best.tilt_rad;
  plan.hold_epochs = best.hold_epochs;
  plan.station_time_s = best.station_time_s;
  plan.predicted_sigma_total_rad = best.predicted_sigma_total_rad;
  const Predicted floor = CovarianceOfBeta(floor_info, C);
  plan.floor_sigma_rad = floor.ok ? floor.sigma_beta_rad : Vector3d::Zero();
  const Vector3d& target = options.target_sigma_rad;
  const bool has_target = (target.array() > 0.0).any();
  for (int i = 0; i < 3; ++i)
    if (target[i] > 0.0 && plan.floor_sigma_rad[i] > target[i]) plan.target_reachable = false;

  const std::string floor_words = "the predicted floor of this stand is " + Arcsec3(plan.floor_sigma_rad);
  const std::string unreachable =
      has_target && !plan.target_reachable
          ? "; the target " + Arcsec3(target) + " cannot be reached within the stand's limits: " + floor_words
          : "";
  if (has_target && J_now <= 0.0) {
    plan.enough = true;
    plan.reason = "every angle's σ_total " + Arcsec3(now.sigma_beta_rad) + " is at or below the target " +
                  Arcsec3(target) + ": finish the session";
    return plan;
  }
  if (best.gain_per_minute < options.min_gain_per_minute) {
    plan.enough = true;
    plan.reason = "no further hold gains more than " + Num(100.0 * options.min_gain_per_minute, "%.0f") +
                  " %/min (the best " + Num(100.0 * best.gain_per_minute, "%.1f") +
                  " %/min): finish the session" + (unreachable.empty() ? "; " + floor_words : unreachable);
    return plan;
  }
  const bool tilt_move = std::abs(best.tilt_rad - tilt0) > 1e-9;
  const std::string move = tilt_move ? "tilt to " + Signed(best.tilt_rad * kRadToDeg)
                                     : "turn the azimuth by " + Signed((best.azimuth_rad - az0) * kRadToDeg) +
                                           " to " + Num(best.azimuth_rad * kRadToDeg, "%.0f") + "°";
  Eigen::SelfAdjointEigenSolver<Matrix3d> eig(now.P_theta);
  plan.reason = move + ": the rotation about " + LeastDeterminedAxis(now.P_theta, C) +
                " is the least determined (σ " +
                Num(std::sqrt(std::max(0.0, eig.eigenvalues()[2])) / kArcsecToRad) + "″); after " +
                std::to_string(best.hold_epochs) + " epochs (" + Num(best.station_time_s / 60.0, "%.1f") +
                " min) σ_total " + Arcsec3(best.predicted_sigma_total_rad) + " is predicted" + unreachable;
  return plan;
}

}  // namespace astrocal
