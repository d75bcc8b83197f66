#include "synthetic_session.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "astrocal/core/so3.h"
#include "astrocal/core/star_attitude.h"

namespace astrocal::testing {

using so3::Exp;

std::vector<Turn> DefaultTurns() {
  return {{60.0, 20.0, Vector3d::UnitZ(), 0.25},
          {140.0, 20.0, Vector3d::UnitX(), 0.20},
          {220.0, 20.0, Vector3d::UnitZ(), -0.25},
          {300.0, 20.0, Vector3d::UnitY(), 0.22},
          {380.0, 20.0, Vector3d(1, 1, 0).normalized(), -0.18},
          {460.0, 20.0, Vector3d::UnitY(), -0.22}};
}

SyntheticStation::SyntheticStation(SyntheticOptions options) : options_(std::move(options)) {
  if (options_.turns.empty()) options_.turns = DefaultTurns();
  if (options_.epoch_times_s.empty())
    for (double t = 1.7; t < options_.duration_s - 1.0; t += 20.0) options_.epoch_times_s.push_back(t);
  earth_axis_gcrs_ = Vector3d::UnitZ();
  // MF at t = 0: boresight (VF z, ≈ MF z for small β) near the zenith of a site at 55.7° N.
  const double lat = 55.7 * so3::kDegToRad;
  up0_gcrs_ = Vector3d(std::cos(lat), 0.0, std::sin(lat));
  // ENU at t = 0 in GCRS: east = z × up, north = up × east.
  const Vector3d east = earth_axis_gcrs_.cross(up0_gcrs_).normalized();
  const Vector3d north = up0_gcrs_.cross(east);
  Matrix3d C_enu_to_gcrs;
  C_enu_to_gcrs << east, north, up0_gcrs_;
  C_mf0_to_gcrs_ = C_enu_to_gcrs * so3::Rz(-0.3) * so3::Rx(0.05);
  // The stand's attitude after each whole turn, multiplied in the order Stand() multiplies (Profile(u ≥ 1) is
  // 1): a sample then costs one Exp, not one per turn before it (the generator was 95 % of the tests that use
  // it).
  Matrix3d S = Matrix3d::Identity();
  for (const Turn& turn : options_.turns) {
    S = S * Exp(turn.axis_mf * turn.angle_rad * 1.0);
    after_turn_.push_back(S);
  }
}

namespace {
// Raised-cosine profile: fraction of the turn done at u ∈ [0, 1] and its derivative.
double Profile(double u) {
  return u <= 0 ? 0.0 : u >= 1 ? 1.0 : 0.5 * (1.0 - std::cos(so3::kPi * u));
}
double ProfileRate(double u) {
  return (u <= 0 || u >= 1) ? 0.0 : 0.5 * so3::kPi * std::sin(so3::kPi * u);
}
}  // namespace

Matrix3d SyntheticStation::Stand(double t) const {
  Matrix3d S = Matrix3d::Identity();
  bool all_done = true;  // every turn so far is over: S is the product kept for it, the same bits
  for (size_t i = 0; i < options_.turns.size(); ++i) {
    const Turn& turn = options_.turns[i];
    const double u = (t - turn.start_s) / turn.duration_s;
    if (u <= 0) break;
    all_done = all_done && u >= 1;
    S = all_done ? after_turn_[i] : Matrix3d(S * Exp(turn.axis_mf * turn.angle_rad * Profile(u)));
  }
  return S;
}

Matrix3d SyntheticStation::C_mf_to_gcrs(double t) const {
  return Exp(earth_axis_gcrs_ * options_.earth_rate_rad_per_s * t) * C_mf0_to_gcrs_ * Stand(t);
}

Vector3d SyntheticStation::omega_mf(double t) const {
  // C = E(t) C0 S(t): ω_mf = Sᵀ C0ᵀ ω_e + (turn in progress: its axis times its rate).
  const Matrix3d S = Stand(t);
  Vector3d w = S.transpose() * C_mf0_to_gcrs_.transpose() * earth_axis_gcrs_ * options_.earth_rate_rad_per_s;
  for (const Turn& turn : options_.turns) {
    const double u = (t - turn.start_s) / turn.duration_s;
    if (u > 0 && u < 1) w += turn.axis_mf * turn.angle_rad * ProfileRate(u) / turn.duration_s;
  }
  return w;
}

Vector3d SyntheticStation::IntegratedRate(double t0, double t1) const {
  static const double x[5] = {-0.9061798459386640, -0.5384693101056831, 0.0, 0.5384693101056831,
                              0.9061798459386640};
  static const double w[5] = {0.2369268850561891, 0.4786286704993665, 0.5688888888888889, 0.4786286704993665,
                              0.2369268850561891};
  // The rate's derivative jumps where a turn starts and ends: split there so each piece is smooth.
  std::vector<double> cuts = {t0};
  for (const Turn& turn : options_.turns)
    for (double c : {turn.start_s, turn.start_s + turn.duration_s})
      if (c > t0 && c < t1) cuts.push_back(c);
  std::sort(cuts.begin(), cuts.end());
  cuts.push_back(t1);
  Vector3d sum = Vector3d::Zero();
  for (size_t p = 0; p + 1 < cuts.size(); ++p) {
    const double half = 0.5 * (cuts[p + 1] - cuts[p]), mid = 0.5 * (cuts[p + 1] + cuts[p]);
    for (int i = 0; i < 5; ++i) sum += half * w[i] * omega_mf(mid + half * x[i]);
  }
  return sum;
}

SyntheticSession SyntheticStation::Generate() const {
  const SyntheticOptions& o = options_;
  SyntheticSession out;
  out.C_vf_to_mf = so3::EulerToMatrix(o.beta_rad);
  DeviceDescription& d = out.file.device;
  d.serial = "SYN-0001";
  d.t0_utc = {2026, 2, 10, 19, 0, 0.0};
  d.site = {55.7 * so3::kDegToRad, 37.6 * so3::kDegToRad, 200.0, o.refractive_index};
  d.imu.period_s = o.period_s;
  d.imu.t_imu0_s = o.t_imu0_s;
  d.imu.sigma_misalignment_rad = 3.0 * so3::kArcsecToRad;
  d.imu.sigma_scale_factor = 1e-5;
  d.imu.arw_rad_per_sqrt_s = 0.0012 * so3::kDegToRad / 60.0;
  d.imu.sigma_bias_rad_per_s = 0.007 * so3::kDegToRad / 3600.0;
  const Vector3d alphas[3] = {Vector3d::Zero(), Vector3d(3.0, 9.0, 0.5) * so3::kDegToRad,
                              Vector3d(-2.0, 0.4, -9.0) * so3::kDegToRad};
  for (int i = 0; i < 3; ++i) {
    CameraSpec c;
    c.id = i + 1;
    c.alpha_rad = alphas[i];
    c.P_alpha_rad2 = Matrix3d::Zero();
    c.sigma_star_rad = o.star_sigma_rad > 0 ? o.star_sigma_rad : 2.0 * so3::kArcsecToRad;
    d.cameras.push_back(c);
  }
  std::mt19937_64 rng(o.seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);

  // IMU samples covering [0, duration].
  ImuBlock block;
  block.first_k = 0;
  for (int64_t k = 0; d.imu.SampleTime(k) <= o.duration_s; ++k) {
    const double t1 = d.imu.SampleTime(k);
    Vector3d rho = IntegratedRate(t1 - o.period_s, t1);
    if (o.gyro_white_rad > 0) rho += o.gyro_white_rad * Vector3d(normal(rng), normal(rng), normal(rng));
    block.rho_rad.push_back(rho);
  }
  out.file.imu.push_back(std::move(block));

  // Epochs.
  int64_t n = 1;
  for (double t : o.epoch_times_s) {
    EpochMeasurement e;
    e.n = n++;
    e.t_s = t;
    const Matrix3d C_vf_gcrs = C_mf_to_gcrs(t) * out.C_vf_to_mf;
    const Vector3d up_gcrs = Exp(earth_axis_gcrs_ * o.earth_rate_rad_per_s * t) * up0_gcrs_;
    const Vector3d up_vf = C_vf_gcrs.transpose() * up_gcrs;
    if (o.with_enu) {
      const Vector3d east = earth_axis_gcrs_.cross(up_gcrs).normalized();
      const Vector3d north = up_gcrs.cross(east);
      Matrix3d C_enu_to_gcrs;
      C_enu_to_gcrs << east, north, up_gcrs;
      e.enu_rad = so3::MatrixToEnuAngles(C_enu_to_gcrs.transpose() * C_vf_gcrs);
    }
    for (int i = 0; i < 3; ++i) {
      const Matrix3d C_cf_vf = so3::EulerToMatrix(d.cameras[i].alpha_rad);
      for (int j = 0; j < o.stars_per_camera; ++j) {
        // Uniform in a cone of 4° half angle about the camera's boresight.
        const double rho_dist = 4.0 * so3::kDegToRad * std::sqrt(uniform(rng));
        const double az = 2.0 * so3::kPi * uniform(rng);
        const Vector3d b_true_cf(std::sin(rho_dist) * std::cos(az), std::sin(rho_dist) * std::sin(az),
                                 std::cos(rho_dist));
        StarObservation s;
        s.camera_index = i;
        s.r_gcrs = C_vf_gcrs * C_cf_vf * b_true_cf;
        // Apparent direction: refraction applied with ratio 1/n (the inverse of §5.2's removal).
        Vector3d b_vf = RemoveRefraction(C_cf_vf * b_true_cf, up_vf, 1.0 / o.refractive_index);
        Vector3d b_cf = C_cf_vf.transpose() * b_vf;
        if (o.star_sigma_rad > 0) {
          b_cf = Exp(o.star_sigma_rad * Vector3d(normal(rng), normal(rng), normal(rng))) * b_cf;
        }
        s.b_cf = b_cf.normalized();
        s.sigma_rad = d.cameras[i].sigma_star_rad;
        e.stars.push_back(s);
      }
    }
    out.file.epochs.push_back(std::move(e));
  }
  const Vector3d beta_deg = o.beta_rad * so3::kRadToDeg;
  char json[160];
  std::snprintf(json, sizeof json, "{\"type\":\"truth\",\"beta_deg\":[%.17g,%.17g,%.17g]}", beta_deg[0],
                beta_deg[1], beta_deg[2]);
  out.file.truth = format::SessionTruth{o.beta_rad, out.C_vf_to_mf, json};
  return out;
}

}  // namespace astrocal::testing
