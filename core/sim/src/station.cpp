// The station simulator; see station.h.
#include "astrocal/sim/station.h"

#include <erfa.h>

#include <algorithm>
#include <cmath>

#include "astrocal/core/so3.h"
#include "astrocal/core/star_attitude.h"

namespace astrocal::sim {

using so3::kArcsecToRad;
using so3::kDegToRad;
using so3::kPi;

double Random::Uniform() {
  return static_cast<double>(engine_() >> 11) * 0x1.0p-53;
}

double Random::Normal() {
  if (has_spare_) {
    has_spare_ = false;
    return spare_;
  }
  double u1 = Uniform();
  while (u1 <= 0.0) u1 = Uniform();
  const double u2 = Uniform();
  const double r = std::sqrt(-2.0 * std::log(u1));
  spare_ = r * std::sin(2.0 * kPi * u2);
  has_spare_ = true;
  return r * std::cos(2.0 * kPi * u2);
}

SiteModel::SiteModel(const Site& site, const UtcInstant& t0) {
  double utc1 = 0, utc2 = 0, tai1 = 0, tai2 = 0, tt1 = 0, tt2 = 0;
  eraDtf2d("UTC", t0.year, t0.month, t0.day, t0.hour, t0.minute, t0.second, &utc1, &utc2);
  eraUtctai(utc1, utc2, &tai1, &tai2);
  eraTaitt(tai1, tai2, &tt1, &tt2);
  double rc2i[3][3];
  eraC2i06a(tt1, tt2, rc2i);  // r_cirs = rc2i · r_gcrs
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) C_cirs_to_gcrs_(j, i) = rc2i[i][j];
  era0_rad_ = eraEra00(utc1, utc2);  // UT1 = UTC
  const double sl = std::sin(site.latitude_rad), cl = std::cos(site.latitude_rad);
  const double so = std::sin(site.longitude_rad), co = std::cos(site.longitude_rad);
  C_enu_to_itrs_ << -so, -sl * co, cl * co,  //
      co, -sl * so, cl * so,                 //
      0.0, cl, sl;
  earth_rate_enu_ = kEarthRotationRateRadPerS * Vector3d(0.0, cl, sl);
}

Matrix3d SiteModel::C_enu_to_gcrs(double t_s) const {
  // r_itrs = R3(ERA) r_cirs with ERFA's frame rotation R3, so C_itrs_to_cirs = Rz(ERA) (active).
  return C_cirs_to_gcrs_ * so3::Rz(era0_rad_ + kEarthRotationRateRadPerS * t_s) * C_enu_to_itrs_;
}

namespace {
double Profile(double u) {
  return u <= 0 ? 0.0 : u >= 1 ? 1.0 : 0.5 * (1.0 - std::cos(kPi * u));
}
double ProfileRate(double u) {
  return (u <= 0 || u >= 1) ? 0.0 : 0.5 * kPi * std::sin(kPi * u);
}
}  // namespace

StandSchedule::StandSchedule(std::vector<StandSegment> segments, double az0, double tilt0)
    : segments_(std::move(segments)) {
  double t = 0.0, az = az0, tilt = tilt0;
  for (const StandSegment& s : segments_) {
    starts_s_.push_back(t);
    azimuth_before_.push_back(az);
    tilt_before_.push_back(tilt);
    if (s.kind != StandSegment::Kind::kHold) {
      kinks_s_.push_back(t);
      kinks_s_.push_back(t + s.duration_s);
    }
    if (s.kind == StandSegment::Kind::kAzimuthTurn) az += s.amplitude_rad;
    if (s.kind == StandSegment::Kind::kTiltTurn) tilt += s.amplitude_rad;
    t += s.duration_s;
  }
  duration_s_ = t;
  starts_s_.push_back(t);
  azimuth_before_.push_back(az);
  tilt_before_.push_back(tilt);
}

void StandSchedule::Angles(double t, double* az, double* tilt, double* az_rate, double* tilt_rate) const {
  const size_t n = segments_.size();
  size_t i = static_cast<size_t>(std::upper_bound(starts_s_.begin(), starts_s_.end(), t) - starts_s_.begin());
  i = i == 0 ? 0 : i - 1;
  *az = azimuth_before_[std::min(i, n)];
  *tilt = tilt_before_[std::min(i, n)];
  *az_rate = *tilt_rate = 0.0;
  if (i >= n) return;
  const StandSegment& s = segments_[i];
  if (s.kind == StandSegment::Kind::kHold) return;
  const double u = (t - starts_s_[i]) / s.duration_s;
  const double angle = s.amplitude_rad * Profile(u), rate = s.amplitude_rad * ProfileRate(u) / s.duration_s;
  if (s.kind == StandSegment::Kind::kAzimuthTurn) {
    *az += angle;
    *az_rate = rate;
  } else {
    *tilt += angle;
    *tilt_rate = rate;
  }
}

bool StandSchedule::StillThrough(double t0, double t1) const {
  // The segment of t0 found as Angles() finds it.
  size_t i =
      static_cast<size_t>(std::upper_bound(starts_s_.begin(), starts_s_.end(), t0) - starts_s_.begin());
  i = i == 0 ? 0 : i - 1;
  if (i >= segments_.size()) return true;
  if (segments_[i].kind != StandSegment::Kind::kHold || t0 < starts_s_[i]) return false;
  return i + 1 >= starts_s_.size() || t1 < starts_s_[i + 1];
}

Result<Scenario> ParseScenario(const std::string& name) {
  if (name == "paper") return Scenario::kPaper;
  if (name == "single-axis") return Scenario::kSingleAxis;
  if (name == "static") return Scenario::kStatic;
  if (name == "short") return Scenario::kShort;
  if (name == "adaptive") return Scenario::kAdaptive;
  return InvalidArgument("unknown scenario \"" + name +
                         "\" (known: paper, single-axis, static, short, adaptive)");
}

const char* ScenarioName(Scenario s) {
  switch (s) {
    case Scenario::kPaper:
      return "paper";
    case Scenario::kSingleAxis:
      return "single-axis";
    case Scenario::kStatic:
      return "static";
    case Scenario::kShort:
      return "short";
    case Scenario::kAdaptive:
      return "adaptive";
  }
  return "unknown";
}

StandSegment HoldSegment(int epochs, double settle_s, double epoch_spacing_s) {
  StandSegment hold;
  hold.kind = StandSegment::Kind::kHold;
  hold.epochs = epochs;
  hold.duration_s = 2.0 * settle_s + epoch_spacing_s * (epochs - 1);
  return hold;
}

std::vector<StandSegment> ScenarioSegments(Scenario scenario) {
  using K = StandSegment::Kind;
  if (scenario == Scenario::kAdaptive) return {HoldSegment(2, StandSpec().settle_s, 30.0)};
  if (scenario == Scenario::kShort) {
    // Azimuth at tilt 0, tilt, azimuth at tilt 10°, back: the paper's three bundles twice, 3 epochs a hold.
    const std::pair<K, double> turns[6] = {{K::kAzimuthTurn, 15},  {K::kTiltTurn, 10},
                                           {K::kAzimuthTurn, -15}, {K::kTiltTurn, -10},
                                           {K::kAzimuthTurn, 15},  {K::kTiltTurn, 10}};
    std::vector<StandSegment> out;
    for (int h = 0; h < 7; ++h) {
      StandSegment hold;
      hold.kind = K::kHold;
      hold.epochs = 3;
      hold.duration_s = 30.0 * (hold.epochs - 1) + 15.0;
      out.push_back(hold);
      if (h < 6) {
        StandSegment turn;
        turn.duration_s = 15.0;
        turn.kind = turns[h].first;
        turn.amplitude_rad = turns[h].second * kDegToRad;
        out.push_back(turn);
      }
    }
    return out;
  }
  // 13 holds (8 of 6 epochs, 5 of 5: 73 epochs) and 12 turns of 15 s between them.
  const int epochs_per_hold[13] = {6, 5, 6, 5, 6, 6, 5, 6, 5, 6, 6, 5, 6};
  std::vector<std::pair<K, double>> turns;
  switch (scenario) {
    case Scenario::kPaper:
      // Azimuth at tilt 0 (VF z), tilt (VF x), azimuth at tilt 10° (VF [0, sin 10°, cos 10°]): three bundles.
      turns = {{K::kAzimuthTurn, 15},  {K::kAzimuthTurn, -15}, {K::kAzimuthTurn, 15},  {K::kTiltTurn, 10},
               {K::kAzimuthTurn, -15}, {K::kAzimuthTurn, 15},  {K::kAzimuthTurn, -15}, {K::kTiltTurn, -10},
               {K::kTiltTurn, 10},     {K::kTiltTurn, -10},    {K::kTiltTurn, 10},     {K::kTiltTurn, -10}};
      break;
    case Scenario::kSingleAxis:
      for (int i = 0; i < 12; ++i) turns.push_back({K::kAzimuthTurn, i % 2 ? -15.0 : 15.0});
      break;
    case Scenario::kStatic:
    case Scenario::kShort:
    case Scenario::kAdaptive:
      break;
  }
  std::vector<StandSegment> out;
  for (int h = 0; h < 13; ++h) {
    StandSegment hold;
    hold.kind = K::kHold;
    hold.epochs = epochs_per_hold[h];
    hold.duration_s = 30.0 * (hold.epochs - 1) + 15.0;
    out.push_back(hold);
    if (h < 12) {
      StandSegment turn;
      turn.duration_s = 15.0;
      if (!turns.empty()) {
        turn.kind = turns[h].first;
        turn.amplitude_rad = turns[h].second * kDegToRad;
      }  // static: a hold in place of the turn, without epochs
      out.push_back(turn);
    }
  }
  return out;
}

std::vector<CameraModel> SimulationOptions::DefaultCameras() {
  std::vector<CameraModel> cams(3);
  cams[0].sigma_alpha_arcsec = 0.0;
  cams[1].alpha_rad = Vector3d(3.0, 9.0, 0.5) * kDegToRad;
  cams[2].alpha_rad = Vector3d(-2.0, 0.4, -9.0) * kDegToRad;
  return cams;
}

ImuSpec SimulationOptions::DefaultImu() {
  ImuSpec imu;  // the paper's IMU (SPEC §3)
  imu.period_s = 0.005;
  imu.sigma_misalignment_rad = 3.0 * kArcsecToRad;
  imu.sigma_scale_factor = 1e-5;
  imu.arw_rad_per_sqrt_s = 0.0012 * kDegToRad / 60.0;
  imu.sigma_bias_rad_per_s = 0.007 * kDegToRad / 3600.0;
  return imu;
}

bool SimulationOptions::ErrorScale::IsDeclared() const {
  return gyro_misalignment == 1.0 && gyro_scale_factor == 1.0 && gyro_bias == 1.0 && camera_alpha == 1.0 &&
         star_noise == 1.0 && gyro_noise == 1.0;
}

void SimulationOptions::SetNoiseless() {
  gyro_white_noise = gyro_bias = gyro_scale_and_misalignment = false;
  star_noise = camera_alpha_errors = false;
}

Status SimulationOptions::Validate() const {
  if (cameras.empty()) return InvalidArgument("the star unit needs at least one camera");
  if (cameras[0].alpha_rad.norm() != 0.0) return InvalidArgument("camera 1 is VF: its angles must be zero");
  for (const CameraModel& c : cameras) {
    if (!(c.half_field_rad > 0 && c.half_field_rad < 0.5))
      return InvalidArgument("camera half field must be in (0, 28)°");
    if (!(c.sigma_star_arcsec > 0)) return InvalidArgument("camera star σ must be positive");
  }
  if (!(imu.period_s > 0 && imu.period_s <= 0.1)) return InvalidArgument("IMU period must be in (0, 0.1] s");
  if (!beta_rad.allFinite()) return InvalidArgument("β must be finite");
  const ErrorScale& k = true_error_scale;
  for (double f :
       {k.gyro_misalignment, k.gyro_scale_factor, k.gyro_bias, k.camera_alpha, k.star_noise, k.gyro_noise})
    if (!(f >= 0.0 && f <= 1000.0)) return InvalidArgument("a true error scale must be in [0, 1000]");
  return Status::Ok();
}

Station::Station(const SimulationOptions& options, StandSchedule schedule)
    : options_(options),
      schedule_(std::move(schedule)),
      site_(options.site, options.t0_utc),
      C_mf_to_table_(options.C_mf_to_table.value_or(so3::EulerToMatrix(options.beta_rad).transpose())) {}

Result<Station> Station::Create(const SimulationOptions& options) {
  if (Status s = options.Validate(); !s.ok()) return s;
  return Station(
      options, StandSchedule(options.segments.empty() ? ScenarioSegments(options.scenario) : options.segments,
                             0.0, 0.0));
}

Matrix3d Station::C_mf_to_gcrs(double t) const {
  double az, tilt, az_rate, tilt_rate;
  schedule_.Angles(t, &az, &tilt, &az_rate, &tilt_rate);
  return site_.C_enu_to_gcrs(t) * so3::Rz(az) * so3::Rx(tilt) * C_mf_to_table_;
}

Vector3d Station::omega_mf(double t) const {
  double az, tilt, az_rate, tilt_rate;
  schedule_.Angles(t, &az, &tilt, &az_rate, &tilt_rate);
  return StandBodyRateMf(C_mf_to_table_, site_.earth_rate_enu(), az, tilt, az_rate, tilt_rate);
}

Vector3d Station::IntegratedRate(double t0, double t1) const {
  static const double x[5] = {-0.9061798459386640, -0.5384693101056831, 0.0, 0.5384693101056831,
                              0.9061798459386640};
  static const double w[5] = {0.2369268850561891, 0.4786286704993665, 0.5688888888888889, 0.4786286704993665,
                              0.2369268850561891};
  double cuts[4] = {t0, 0, 0, 0};
  int n = 1;
  const auto& kinks = schedule_.kinks_s();
  for (auto it = std::upper_bound(kinks.begin(), kinks.end(), t0); it != kinks.end() && *it < t1 && n < 3;
       ++it)
    cuts[n++] = *it;
  cuts[n++] = t1;
  Vector3d sum = Vector3d::Zero();
  if (n == 2 && schedule_.StillThrough(t0, t1)) {
    // A sample inside a hold (most of a session): the rate is one value at every node, evaluated once; the
    // sum is the same five terms, so the same bits as evaluating it five times.
    const Vector3d w_still = omega_mf(t0);
    const double half = 0.5 * (t1 - t0);
    for (int i = 0; i < 5; ++i) sum += half * w[i] * w_still;
    return sum;
  }
  for (int p = 0; p + 1 < n; ++p) {
    const double half = 0.5 * (cuts[p + 1] - cuts[p]), mid = 0.5 * (cuts[p + 1] + cuts[p]);
    for (int i = 0; i < 5; ++i) sum += half * w[i] * omega_mf(mid + half * x[i]);
  }
  return sum;
}

std::vector<double> Station::EpochTimes(Random& rng) const {
  std::vector<double> times;
  const auto& segs = schedule_.segments();
  const auto& starts = schedule_.segment_starts_s();
  for (size_t i = 0; i < segs.size(); ++i) {
    const StandSegment& s = segs[i];
    if (s.kind != StandSegment::Kind::kHold || s.epochs == 0) continue;
    const double span = options_.epoch_spacing_s * (s.epochs - 1);
    const double slack = std::max(0.0, 0.5 * (s.duration_s - span) - 2.0);  // ≥ 2 s from the turns
    const double first = starts[i] + 0.5 * (s.duration_s - span);
    for (int e = 0; e < s.epochs; ++e) {
      const double jitter = (2.0 * rng.Uniform() - 1.0) * std::min(slack, 3.0);
      times.push_back(std::max(first + e * options_.epoch_spacing_s + jitter, 0.5));
    }
  }
  return times;
}

Result<SimulatedSession> Station::Simulate(const SkyIndex& sky) const {
  const SimulationOptions& o = options_;
  Random rng(o.seed);
  SimulatedSession out;
  SimulationTruth& truth = out.truth;
  truth.beta_rad = o.beta_rad;
  truth.C_vf_to_mf = so3::EulerToMatrix(o.beta_rad);
  const Matrix3d& C_vf_mf = truth.C_vf_to_mf;

  // Device description: what the station knows (the header).
  DeviceDescription& d = out.device;
  d.serial = o.serial;
  d.t0_utc = o.t0_utc;
  d.site = o.site;
  const double n_air = o.site.refractive_index.value_or(StandardAtmosphereRefractiveIndex(o.site.height_m));
  d.site.refractive_index = n_air;
  d.imu = o.imu;
  d.imu.t_imu0_s = rng.Uniform() * o.imu.period_s;
  // The header describes the unit as simulated: an error switched off is declared absent, so that the
  // estimators' error budgets (SPEC §13) are those of the session.
  if (!o.gyro_scale_and_misalignment) d.imu.sigma_misalignment_rad = d.imu.sigma_scale_factor = 0.0;
  if (!o.gyro_bias) d.imu.sigma_bias_rad_per_s = 0.0;
  if (!o.gyro_white_noise) d.imu.arw_rad_per_sqrt_s = 0.0;
  std::vector<Matrix3d> C_cf_vf_true;
  for (size_t i = 0; i < o.cameras.size(); ++i) {
    const CameraModel& cm = o.cameras[i];
    CameraSpec c;
    c.id = static_cast<int>(i) + 1;
    const double s_alpha = cm.sigma_alpha_arcsec * kArcsecToRad;
    c.P_alpha_rad2 = (i == 0 || !o.camera_alpha_errors ? 0.0 : s_alpha * s_alpha) * Matrix3d::Identity();
    const Matrix3d C_true = so3::EulerToMatrix(cm.alpha_rad);
    C_cf_vf_true.push_back(C_true);
    truth.alpha_true_rad.push_back(cm.alpha_rad);
    // Stage-one estimate: C_header = C_true·Exp(δα), δα ~ N(0, P_α) in CF_i (SPEC §5.4's error).
    Vector3d dalpha = o.true_error_scale.camera_alpha * s_alpha * rng.Normal3();
    if (i == 0 || !o.camera_alpha_errors) dalpha.setZero();
    c.alpha_rad = i == 0 ? Vector3d::Zero() : so3::MatrixToEuler(C_true * so3::Exp(dalpha));
    c.sigma_star_rad = cm.sigma_star_arcsec * kArcsecToRad;
    d.cameras.push_back(c);
  }

  // Gyro constants (SPEC §3), K× the declared σ when asked (true_error_scale).
  const SimulationOptions::ErrorScale& scale = o.true_error_scale;
  truth.M_G.setZero();
  truth.db_rad.setZero();
  if (o.gyro_scale_and_misalignment) {
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        truth.M_G(i, j) = rng.Normal() * (i == j ? scale.gyro_scale_factor * o.imu.sigma_scale_factor
                                                 : scale.gyro_misalignment * o.imu.sigma_misalignment_rad);
  }
  if (o.gyro_bias)
    truth.db_rad = scale.gyro_bias * o.imu.sigma_bias_rad_per_s * o.imu.period_s * rng.Normal3();

  d.stand = o.stand;
  if (d.stand) d.stand->mount_rad = so3::MatrixToEuler(C_mf_to_table_ * C_vf_mf);  // the unit as mounted
  // Epochs: stars in every camera's field, refracted, with noise. With prefix-stable noise, the epoch times,
  // the stars and the gyro draw from streams of their own (a longer schedule keeps its first part).
  Random times_rng(o.seed ^ 0x71e5ab1e0001ULL), stars_rng(o.seed ^ 0x57a25ab1e002ULL),
      gyro_rng(o.seed ^ 0x6790ab1e0003ULL);
  Random& star_noise = o.prefix_stable_noise ? stars_rng : rng;
  Random& gyro_noise = o.prefix_stable_noise ? gyro_rng : rng;
  const std::vector<double> times = EpochTimes(o.prefix_stable_noise ? times_rng : rng);
  // Time-sync faults (a separate stream: the rest of the session is the same with or without them).
  std::vector<Matrix3d> fault(times.size(), Matrix3d::Identity());
  if (o.outlier_epochs > 0 && times.size() > 2) {
    Random faults(o.seed ^ 0x5eed0f7a17ULL);
    for (int f = 0, guard = 0; f < o.outlier_epochs && guard < 1000; ++guard) {
      const size_t e = 1 + static_cast<size_t>(faults.Uniform() * static_cast<double>(times.size() - 2));
      if (!fault[e].isIdentity()) continue;
      fault[e] = so3::Exp(o.outlier_arcsec * kArcsecToRad * faults.Normal3().normalized());
      truth.outlier_epochs.push_back(static_cast<int64_t>(e) + 1);
      ++f;
    }
    std::sort(truth.outlier_epochs.begin(), truth.outlier_epochs.end());
  }
  int64_t n = 1;
  std::vector<const CatalogStar*> found;
  for (double t : times) {
    EpochMeasurement e;
    e.n = n++;
    e.t_s = t;
    const Matrix3d C_vf_gcrs = C_mf_to_gcrs(t) * C_vf_mf;
    const Vector3d up_gcrs = site_.up_gcrs(t);
    const Vector3d up_vf = C_vf_gcrs.transpose() * up_gcrs;
    if (o.with_enu) e.enu_rad = so3::MatrixToEnuAngles(site_.C_enu_to_gcrs(t).transpose() * C_vf_gcrs);
    if (o.stand) {
      double az, tilt, az_rate, tilt_rate;
      schedule_.Angles(t, &az, &tilt, &az_rate, &tilt_rate);
      e.stand_rad = Eigen::Vector2d(az, tilt);
    }
    const double sin_min_el = std::sin(o.min_elevation_rad);
    for (size_t i = 0; i < o.cameras.size(); ++i) {
      const CameraModel& cm = o.cameras[i];
      const Matrix3d C_cf_gcrs = C_vf_gcrs * C_cf_vf_true[i];
      found.clear();
      sky.Query(C_cf_gcrs.col(2), cm.half_field_rad, cm.magnitude_limit, &found);
      // The catalogue order is fixed, so the star order (and the file) is deterministic.
      std::sort(found.begin(), found.end(),
                [](const CatalogStar* a, const CatalogStar* b) { return a->hip < b->hip; });
      for (const CatalogStar* star : found) {
        if (star->r_gcrs.dot(up_gcrs) < sin_min_el) continue;
        Vector3d b_vf = C_vf_gcrs.transpose() * star->r_gcrs;
        if (o.refraction)
          b_vf = RemoveRefraction(b_vf, up_vf, 1.0 / n_air);  // apparent = refracted (§5.2 inverse)
        Vector3d b_cf = C_cf_vf_true[i].transpose() * fault[static_cast<size_t>(e.n - 1)] * b_vf;
        double sigma_arcsec = cm.sigma_star_arcsec;
        if (o.star_sigma_grows_with_magnitude)
          sigma_arcsec *= std::sqrt(1.0 + std::pow(10.0, 0.4 * (star->vmag - (cm.magnitude_limit - 1.0))));
        if (o.star_noise)
          b_cf = so3::Exp(scale.star_noise * sigma_arcsec * kArcsecToRad * star_noise.Normal3()) * b_cf;
        StarObservation s;
        s.camera_index = static_cast<int>(i);
        s.b_cf = b_cf.normalized();
        s.r_gcrs = star->r_gcrs;
        s.sigma_rad = sigma_arcsec * kArcsecToRad;
        s.hip = star->hip;
        e.stars.push_back(s);
      }
    }
    truth.epochs.push_back({e.n, e.t_s, C_vf_gcrs, static_cast<int>(e.stars.size())});
    out.epochs.push_back(std::move(e));
  }
  for (size_t i = 0; i < schedule_.segments().size(); ++i)
    if (schedule_.segments()[i].kind != StandSegment::Kind::kHold)
      truth.turn_times_s.push_back(schedule_.segment_starts_s()[i]);

  // IMU samples over the whole schedule.
  ImuBlock block;
  block.first_k = 0;
  const double T = d.imu.period_s;
  const double white = scale.gyro_noise * o.imu.arw_rad_per_sqrt_s * std::sqrt(T);
  const int64_t count = static_cast<int64_t>(std::floor((schedule_.duration_s() - d.imu.t_imu0_s) / T)) + 1;
  block.rho_rad.reserve(static_cast<size_t>(count));
  for (int64_t k = 0; k < count; ++k) {
    const double t1 = d.imu.SampleTime(k);
    const Vector3d rho_true = IntegratedRate(t1 - T, t1);
    Vector3d rho = rho_true + truth.M_G * rho_true + truth.db_rad;
    if (o.gyro_white_noise) rho += white * gyro_noise.Normal3();
    block.rho_rad.push_back(rho);
  }
  out.imu.push_back(std::move(block));
  return out;
}

}  // namespace astrocal::sim
