// The checks of data entering the core (ValidateDevice, ValidateEpoch; see calibration.h): once, at the edge,
// in the caller's vocabulary. The bounds are calibration.h's, README "Limits" and SPEC §14 "Bounds of the
// input".
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cctype>
#include <cmath>
#include <sstream>
#include <unordered_set>

#include "astrocal/core/calibration.h"
#include "astrocal/core/so3.h"
#include "number_text.h"

namespace astrocal {

using internal::NumberText;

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
                                        " rad",
                                        1.0,
                                        " rad/s",
                                        1.0,
                                        " rad/√s"};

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
                                            "″",
                                            so3::kRadToDeg * 3600.0,  // rad/s → °/h
                                            "°/h",
                                            so3::kRadToDeg * 60.0,  // rad/√s → °/√h (√h = 60 √s)
                                            "°/√h"};

namespace {

bool Finite(const Vector3d& v) {
  return v.allFinite();
}

// 'field' in double quotes, as the messages cite it.
std::string Q(const char* field) {
  return std::string("\"") + field + "\"";
}

// Why a σ below the floor is refused, the same words for a camera's and a star's (SPEC §14).
std::string SigmaStarRange(const FieldVocabulary& v) {
  return "[" + NumberText(kMinSigmaStarRad * v.small_angle_scale) + ", " +
         NumberText(kMaxSigmaStarRad * v.small_angle_scale) + ")" + v.small_angle_unit + "; below " +
         NumberText(kMinSigmaStarRad) + " rad (" + NumberText(kMinSigmaStarRad * so3::kRadToArcsec, 2) +
         "″) no star unit measures, and one such star outweighs the other stars of its epoch beyond what "
         "double precision carries (SPEC §14)";
}

// A σ at the floor written in arcsec and read back may return one rounding below it: 1e-12 of it is forgiven.
bool SigmaStarOk(double sigma_rad) {
  return std::isfinite(sigma_rad) && sigma_rad >= kMinSigmaStarRad * (1.0 - 1e-12) &&
         sigma_rad < kMaxSigmaStarRad;
}

// Each of three angles within one turn either way; else what is wrong ("an angle of 400°: …"), empty when
// they are.
std::string AnglesOutsideOneTurn(const Vector3d& angles_rad, const FieldVocabulary& v) {
  const double largest = angles_rad.cwiseAbs().maxCoeff();
  if (largest <= kMaxAbsAngleRad) return {};
  return "an angle of " + NumberText(largest * v.angle_scale) + v.angle_unit + ": each must be in [" +
         NumberText(-kMaxAbsAngleRad * v.angle_scale) + ", " + NumberText(kMaxAbsAngleRad * v.angle_scale) +
         "]" + v.angle_unit;
}

Status ValidateImu(const ImuSpec& imu, const FieldVocabulary& v) {
  if (!(std::isfinite(imu.period_s) && imu.period_s >= kMinImuPeriodS && imu.period_s <= kMaxImuPeriodS))
    return InvalidArgument("header: " + Q(v.imu_period) + " is " + NumberText(imu.period_s) +
                           ": the IMU period must be in [" + NumberText(kMinImuPeriodS) + ", " +
                           NumberText(kMaxImuPeriodS) + "] s (100 kHz to 1 Hz)");
  if (!(std::isfinite(imu.t_imu0_s) && std::abs(imu.t_imu0_s) <= kMaxAbsImuT0S))
    return InvalidArgument("header: " + Q(v.imu_t0) + " is " + NumberText(imu.t_imu0_s) +
                           ": the time of IMU sample 0 must be within ±" + NumberText(kMaxAbsImuT0S) +
                           " s (≈ 32 years) of t0_utc");
  struct GyroSigma {
    double value, max, scale;
    const char* field;
    const char* unit;
    const char* what;
  };
  const GyroSigma sigmas[] = {
      {imu.sigma_misalignment_rad, kMaxSigmaMisalignmentRad, v.small_angle_scale, v.sigma_misalignment,
       v.small_angle_unit, "the σ of the gyros' misalignment"},
      {imu.sigma_scale_factor, kMaxSigmaScaleFactor, 1.0, v.sigma_scale_factor, "",
       "the σ of the gyros' scale factor error"},
      {imu.arw_rad_per_sqrt_s, kMaxArwRadPerSqrtS, v.arw_scale, v.arw, v.arw_unit, "the angle random walk"},
      {imu.sigma_bias_rad_per_s, kMaxSigmaBiasRadPerS, v.rate_scale, v.sigma_bias, v.rate_unit,
       "the σ of the gyros' bias"}};
  for (const GyroSigma& s : sigmas) {
    if (!(std::isfinite(s.value) && s.value >= 0.0 && s.value <= s.max))
      return InvalidArgument("header: " + Q(s.field) + " is " + NumberText(s.value * s.scale) + ": " +
                             s.what + " (SPEC §3) must be in [0, " + NumberText(s.max * s.scale) + "]" +
                             s.unit + ": not negative, and no gyro has more");
  }
  return Status::Ok();
}

// A camera's stage-one covariance P_α (§5.4): finite, symmetric and positive semidefinite relative to its own
// size (an absolute tolerance would pass any asymmetry of a P_α of 1e-10 rad²; a zero matrix is fine), and a
// σ of at most kMaxSigmaAlphaRad about its worst axis.
Status ValidateAlphaCov(const Matrix3d& P, const std::string& where, const FieldVocabulary& v) {
  const double s2 = v.small_angle_scale * v.small_angle_scale;
  const std::string unit2 = std::string(v.small_angle_unit) + "²";
  if (!P.allFinite()) return InvalidArgument(where + Q(v.alpha_cov) + " is not finite");
  const double size = P.cwiseAbs().maxCoeff();
  const double tolerance = kAlphaCovRelativeTolerance * size;
  int wi = 0, wj = 1;
  for (int i = 0; i < 3; ++i)
    for (int j = i + 1; j < 3; ++j)
      if (std::abs(P(i, j) - P(j, i)) > std::abs(P(wi, wj) - P(wj, wi))) wi = i, wj = j;
  if (std::abs(P(wi, wj) - P(wj, wi)) > tolerance)
    return InvalidArgument(where + Q(v.alpha_cov) + " is not symmetric: row " + std::to_string(wi) +
                           " column " + std::to_string(wj) + " is " + NumberText(P(wi, wj) * s2, 9) + unit2 +
                           ", row " + std::to_string(wj) + " column " + std::to_string(wi) + " is " +
                           NumberText(P(wj, wi) * s2, 9) + unit2 + "; a covariance matrix is symmetric");
  const Vector3d eigenvalues =
      Eigen::SelfAdjointEigenSolver<Matrix3d>(P, Eigen::EigenvaluesOnly).eigenvalues();
  if (eigenvalues[0] < -tolerance)
    return InvalidArgument(where + Q(v.alpha_cov) + " is not positive semidefinite: its eigenvalues are (" +
                           NumberText(eigenvalues[0] * s2) + ", " + NumberText(eigenvalues[1] * s2) + ", " +
                           NumberText(eigenvalues[2] * s2) + ")" + unit2 +
                           "; a variance is not negative about any axis");
  const double sigma_rad = std::sqrt(std::max(eigenvalues[2], 0.0));
  if (sigma_rad > kMaxSigmaAlphaRad)
    return InvalidArgument(where + Q(v.alpha_cov) + " has a σ of " +
                           NumberText(sigma_rad * v.small_angle_scale) + v.small_angle_unit +
                           " about its worst axis: a camera's stage-one σ must be at most " +
                           NumberText(kMaxSigmaAlphaRad * v.small_angle_scale) + v.small_angle_unit +
                           " (SPEC §5.4 is linear in it)");
  return Status::Ok();
}

}  // namespace

Status ValidateUnitType(const std::string& unit_type, const std::string& where) {
  const bool control = std::any_of(unit_type.begin(), unit_type.end(),
                                   [](char c) { return static_cast<unsigned char>(c) < 0x20 || c == 0x7f; });
  if (unit_type.size() > kMaxUnitTypeLength || control)
    return InvalidArgument(where + " must be at most " + std::to_string(kMaxUnitTypeLength) +
                           " bytes without control characters; got " + Quoted(unit_type));
  if (unit_type.find('/') != std::string::npos)
    return InvalidArgument(where +
                           " must not contain '/' (it names the type's page, /v1/types/{unit_type}); got " +
                           Quoted(unit_type));
  if (!unit_type.empty() && (unit_type.front() == ' ' || unit_type.back() == ' '))
    return InvalidArgument(where +
                           " must not start or end with a space (it would be a type of its own); got " +
                           Quoted(unit_type));
  return Status::Ok();
}

Status ValidateDevice(const DeviceDescription& d, const FieldVocabulary& v) {
  // A serial names the unit in paths (REST), file names and logs: letters, digits, '.', '_', '-'.
  const bool serial_ok =
      !d.serial.empty() && d.serial.size() <= kMaxSerialLength &&
      std::all_of(d.serial.begin(), d.serial.end(), [](char c) {
        return std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-';
      });
  if (!serial_ok)
    return InvalidArgument("header: \"serial\" must be 1 to " + std::to_string(kMaxSerialLength) +
                           " characters of A-Z, a-z, 0-9, '.', '_' and '-'; got " + Quoted(d.serial));
  // A unit type is a name for people, a key of the model check's pool and a path segment of
  // /v1/types/{unit_type}: printable, without control characters or '/', not starting or ending with a space
  // (which would make a second type that looks like the first). UTF-8 is taken as it is.
  if (Status st = ValidateUnitType(d.unit_type, "header: \"unit_type\""); !st.ok()) return st;
  if (Status s = ValidateImu(d.imu, v); !s.ok()) return s;
  const double a = v.angle_scale;
  if (!(std::isfinite(d.site.latitude_rad) && std::abs(d.site.latitude_rad) <= 0.5 * so3::kPi))
    return InvalidArgument("header: " + Q(v.latitude) + " must be in [" + NumberText(-0.5 * so3::kPi * a) +
                           ", " + NumberText(0.5 * so3::kPi * a) + "]" + v.angle_unit);
  if (!(std::isfinite(d.site.longitude_rad) && std::abs(d.site.longitude_rad) <= kMaxAbsAngleRad))
    return InvalidArgument("header: " + Q(v.longitude) + " is " + NumberText(d.site.longitude_rad * a) +
                           ": it must be in [" + NumberText(-kMaxAbsAngleRad * a) + ", " +
                           NumberText(kMaxAbsAngleRad * a) + "]" + v.angle_unit);
  if (!(std::isfinite(d.site.height_m) && d.site.height_m > -500.0 && d.site.height_m < 11000.0))
    return InvalidArgument("header: " + Q(v.height) + " must be in (−500, 11000) m, got " +
                           NumberText(d.site.height_m));
  if (d.site.refractive_index && !(std::isfinite(*d.site.refractive_index) &&
                                   *d.site.refractive_index >= 1.0 && *d.site.refractive_index < 1.001))
    return InvalidArgument("header: " + Q(v.refractive_index) + " must be in [1, 1.001), got " +
                           NumberText(*d.site.refractive_index, 9));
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
    if (std::string bad = AnglesOutsideOneTurn(c.alpha_rad, v); !bad.empty())
      return InvalidArgument(where + Q(v.alpha) + " has " + bad);
    if (Status s = ValidateAlphaCov(c.P_alpha_rad2, where, v); !s.ok()) return s;
    if (!SigmaStarOk(c.sigma_star_rad))
      return InvalidArgument(where + Q(v.sigma_star) + " is " +
                             NumberText(c.sigma_star_rad * v.small_angle_scale) +
                             ": a camera's σ of one star must be in " + SigmaStarRange(v));
  }
  if (d.stand) {
    const StandSpec& s = *d.stand;
    const std::string at = "header: " + Q(v.stand) + ": ";
    const double limit = 0.5 * so3::kPi;
    if (!(std::isfinite(s.tilt_min_rad) && std::isfinite(s.tilt_max_rad) && s.tilt_min_rad < s.tilt_max_rad &&
          s.tilt_min_rad >= -limit && s.tilt_max_rad <= limit))
      return InvalidArgument(at + "the tilt limits must be two increasing angles in [" +
                             NumberText(-limit * a) + ", " + NumberText(limit * a) + "]" + v.angle_unit);
    // At least 0.01 °/s: a slower stand would turn for hours, and the planner predicts every sample of a
    // turn.
    const double min_rate = 0.01 * so3::kDegToRad;
    if (!(std::isfinite(s.max_rate_rad_per_s) && s.max_rate_rad_per_s >= min_rate &&
          s.max_rate_rad_per_s <= 0.5 * so3::kPi))
      return InvalidArgument(at + "the largest rate must be in [" + NumberText(min_rate * a) + ", " +
                             NumberText(0.5 * so3::kPi * a) + "]" + v.angle_unit + "/s");
    if (!(std::isfinite(s.settle_s) && s.settle_s >= 0.0 && s.settle_s <= 600.0))
      return InvalidArgument(at + "the settling time must be in [0, 600] s");
    if (!Finite(s.mount_rad)) return InvalidArgument(at + "the mounting angles are not finite");
    if (std::string bad = AnglesOutsideOneTurn(s.mount_rad, v); !bad.empty())
      return InvalidArgument(at + "the mounting angles have " + bad);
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
                           NumberText((*e.stand_rad)[1] * v.angle_scale) + v.angle_unit +
                           ") is outside the stand's tilt limits");
  for (size_t j = 0; j < e.stars.size(); ++j) {
    const StarObservation& s = e.stars[j];
    const std::string at = where + "star " + std::to_string(j) + ": ";
    if (s.camera_index < 0 || s.camera_index >= static_cast<int>(d.cameras.size()))
      return InvalidArgument(at + "\"camera\" is not a camera of the header");
    if (!Finite(s.b_cf)) return InvalidArgument(at + "\"b\" is not finite");
    if (!Finite(s.r_gcrs)) return InvalidArgument(at + "\"r\" is not finite");
    if (std::abs(s.b_cf.norm() - 1.0) > 1e-6)
      return InvalidArgument(at + "\"b\" is not a unit vector (|b| = " + NumberText(s.b_cf.norm(), 9) + ")");
    if (std::abs(s.r_gcrs.norm() - 1.0) > 1e-6)
      return InvalidArgument(at + "\"r\" is not a unit vector (|r| = " + NumberText(s.r_gcrs.norm(), 9) +
                             ")");
    if (!SigmaStarOk(s.sigma_rad))
      return InvalidArgument(at + Q(v.star_sigma) + " is " + NumberText(s.sigma_rad * v.small_angle_scale) +
                             ": a star's σ must be in " + SigmaStarRange(v));
  }
  return Status::Ok();
}

}  // namespace astrocal
