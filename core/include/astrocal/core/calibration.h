// A session's calibration, built one packet at a time (SPEC §4–§9).
//
// IncrementalCalibration is what a session job holds: adding an epoch solves its star attitude (§5); adding
// IMU samples runs the streaming integrator (§4), and every interval they close becomes an increment (§5.5)
// that updates the §6 condition at once. Memory holds the per-epoch and per-increment results the
// estimators need, never the raw IMU stream. Solve() runs the estimator (§7) and derives P_clb, P_mfa (§8)
// and the validation figures (§9).
#pragma once

#include <Eigen/Dense>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "astrocal/core/condition.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/gyro.h"
#include "astrocal/core/increment.h"
#include "astrocal/core/session_data.h"
#include "astrocal/core/star_attitude.h"
#include "astrocal/core/status.h"
#include "astrocal/core/verdict.h"

namespace astrocal {

// What a jump forward of the IMU sample index after the first epoch means: the one policy of the server and
// of `astrocal solve` (which takes --allow-gaps for kRejectIncrements).
enum class GapPolicy {
  kRefuse,            // InvalidArgument naming the missing samples: the station must send them
  kRejectIncrements,  // the increments across the gap are rejected and listed; the session goes on
};

struct CalibrationOptions {
  StarUnitOptions star_unit;
  ConditionOptions condition;
  EstimatorOptions estimator;             // which estimator gives β (the paper's is always computed too)
  int min_stars_per_epoch = 2;            // epochs with fewer are dropped and reported (§5.3)
  double max_sample_increment_rad = 0.1;  // |ρ_k| above this is not a gyro sample (≈ 1100 °/s at 200 Hz)
  GapPolicy gaps = GapPolicy::kRefuse;
  AcceptanceLimits acceptance;  // what the verdict of a solve is judged against (SPEC §17)
  Status Validate() const;
};

// Bounds of a device description and of its epochs (README "Limits"; SPEC §14 "Bounds of the input"): values
// no unit has, or that the math cannot carry, are refused at the edge with the field named.
inline constexpr size_t kMaxSerialLength = 64;
inline constexpr size_t kMaxCameras = 16;
inline constexpr size_t kMaxUnitTypeLength = 64;  // bytes of DeviceDescription::unit_type
// One star's σ, the camera's sigma_star_rad and a star's own sigma_rad. Below 2e-8 rad (0.004″) no star unit
// measures, and such a star outweighs the other stars of its epoch beyond what double precision carries:
// Wahba's B = Σ σ⁻² r bᵀ (§5.3) then rounds away the other stars' say about the rotation about that star's
// line of sight (at 1e-15 rad the golden `paper` epoch 15 turned 93° about it; SPEC §14).
inline constexpr double kMinSigmaStarRad = 2e-8;
inline constexpr double kMaxSigmaStarRad = 0.01;  // ≈ 2063″
inline constexpr double kMinImuPeriodS = 1e-5;    // 100 kHz
inline constexpr double kMaxImuPeriodS = 1.0;     // 1 Hz
inline constexpr double kMaxAbsImuT0S = 1e9;      // |t_imu0_s|: ≈ 32 years either side of t0_utc
// The gyro σ's of SPEC §3: not negative, and at most what no gyro has.
inline constexpr double kMaxSigmaMisalignmentRad = 0.1;
inline constexpr double kMaxSigmaScaleFactor = 0.1;
inline constexpr double kMaxArwRadPerSqrtS = 0.01;    // ≈ 34 °/√h
inline constexpr double kMaxSigmaBiasRadPerS = 0.01;  // ≈ 2063 °/h
// A camera's stage-one P_α (§5.4): symmetric and positive semidefinite to this fraction of its largest entry,
// and a σ of at most kMaxSigmaAlphaRad about its worst axis (√ of its largest eigenvalue).
inline constexpr double kAlphaCovRelativeTolerance = 1e-9;
inline constexpr double kMaxSigmaAlphaRad = 0.01;
// Angles that name a direction (longitude, a camera's α, the stand's mounting): within one turn either way.
inline constexpr double kMaxAbsAngleRad = 2.0 * 3.14159265358979323846;

// How a caller names the fields that validation messages cite, and in which unit the messages give angles
// (DESIGN: validation once, at the edge, in the caller's vocabulary). Angles are shown as rad × angle_scale
// with angle_unit, small angles (σ) as rad × small_angle_scale with small_angle_unit, rates (the gyro bias)
// as rad/s × rate_scale with rate_unit, the angle random walk as rad/√s × arw_scale with arw_unit.
struct FieldVocabulary {
  const char* imu_period;
  const char* imu_t0;
  const char* sigma_misalignment;
  const char* sigma_scale_factor;
  const char* arw;
  const char* sigma_bias;
  const char* latitude;
  const char* longitude;
  const char* height;
  const char* refractive_index;
  const char* alpha;
  const char* alpha_cov;
  const char* sigma_star;
  const char* enu;
  const char* star_sigma;
  const char* stand;  // the header's stand and an epoch's stand angles
  const char* stand_angles;
  double angle_scale;
  const char* angle_unit;
  double small_angle_scale;
  const char* small_angle_unit;
  double rate_scale;
  const char* rate_unit;
  double arw_scale;
  const char* arw_unit;
};
extern const FieldVocabulary kServiceFields;  // the proto's names, SI units (latitude_rad, sigma_star_rad)
extern const FieldVocabulary kSessionFileFields;  // SPEC §12's names (latitude_deg, sigma_star_arcsec)

// The checks of data entering the core (core/src/validation.cpp), called once by the edge that reads them
// (the session file reader, the proto adapter); the core downstream (IncrementalCalibration) does not check
// again. A device: the serial [A-Za-z0-9._-]{1,64}, 1 to 16 cameras with distinct ids, finite values in the
// ranges above; a message names the field, its value and the range.
Status ValidateDevice(const DeviceDescription& device, const FieldVocabulary& fields = kServiceFields);
// A unit type's name (SPEC §12, §19): at most kMaxUnitTypeLength bytes, no control characters, no '/', no
// space at either end; "" (not named) passes. `where` names it in the error ("header: \"unit_type\"").
Status ValidateUnitType(const std::string& unit_type, const std::string& where);
// One epoch against its device: finite values, unit vectors (|b| within 1e-6 of 1), known cameras, each σ in
// [kMinSigmaStarRad, kMaxSigmaStarRad). Messages read "epoch 14: star 3: \"b\" is not a unit vector
// (|b| = 0.71)"; stars are counted from 0 as in the record's array.
Status ValidateEpoch(const DeviceDescription& device, const EpochMeasurement& epoch,
                     const FieldVocabulary& fields = kServiceFields);

// SPEC §8: P_clb = J(β) P_β J(β)ᵀ (MF). The calibration uses the total P_β of §13, so that the
// navigation filter is told the honest error.
Matrix3d CalibrationCovariance(const Vector3d& beta_rad, const Matrix3d& P_beta_rad2);
// SPEC §8 (8): P_mfa = C P_avu Cᵀ + P_clb (MF).
Matrix3d MfAttitudeCovariance(const Matrix3d& C_vf_to_mf, const Matrix3d& P_avu_rad2,
                              const Matrix3d& P_clb_rad2);

// SPEC §9, Fig. 2a: per increment, before calibration.
struct IncrementCheck {
  int64_t to_epoch_n = 0;
  double t_s = 0.0;
  double phi_difference_rad = 0.0;  // φ_avu − φ_imu
  double sigma_sum_rad = 0.0;       // σ_Σ = √(σ_imu² + σ_avu²)
};

// SPEC §9, Fig. 3: dead reckoning from the first epoch of a chain of consecutive increments.
struct DeadReckoningPoint {
  int64_t epoch_n = 0;
  double t_s = 0.0;
  Vector3d theta_difference_rad = Vector3d::Zero();  // vee-log(C̃ᵀ C_mf_to_gcrs) in MF
  Vector3d sigma_rad = Vector3d::Zero();             // 1σ per component
};

struct ValidationFigures {
  std::vector<IncrementCheck> before_calibration;
  int increments_beyond_3sigma_before = 0;
  Vector3d residual_mean_rad = Vector3d::Zero();  // Fig. 2b: final residuals per MF axis
  Vector3d residual_rms_rad = Vector3d::Zero();
  std::vector<DeadReckoningPoint> dead_reckoning;
  Vector3d fraction_inside_3sigma = Vector3d::Zero();  // per component
  double fraction_inside_3sigma_all = 0.0;             // all components of all points
};

// Everything SPEC §11 asks a stored calibration to hold.
struct Calibration {
  std::string serial;
  std::string unit_type;                     // the header's (DeviceDescription::unit_type)
  BetaEstimate estimate;                     // of the chosen estimator (CalibrationOptions::estimator.kind)
  std::optional<BetaEstimate> paper;         // the paper's (§7.2–§7.3), always computed beside it
  std::string paper_status;                  // why the paper's estimate is missing, when it is
  std::optional<CramerRaoBound> cramer_rao;  // of the session at the estimate
  Matrix3d P_clb_rad2 = Matrix3d::Zero();
  std::vector<EpochAttitude> epochs;
  std::vector<Matrix3d> P_mfa_rad2;   // per epoch, same order
  std::vector<Increment> increments;  // used, same order as estimate.residuals_rad
  std::vector<RejectedIncrement> rejected;
  std::vector<DroppedEpoch> dropped_epochs;
  ConditionReport condition;
  ValidationFigures validation;
  std::string session_start_utc;  // the header's t0_utc
  int64_t imu_samples = 0;        // IMU samples integrated (the report's count, offline and served alike)
  AcceptanceLimits acceptance;    // the limits it was judged against (CalibrationOptions::acceptance)
  Judgement verdict;              // SPEC §17: accepted, accepted widened, or outside the limits
};

// SPEC §9 figures for an estimate.
ValidationFigures ComputeValidation(std::span<const EpochAttitude> epochs,
                                    std::span<const Increment> increments, const BetaEstimate& estimate,
                                    const Matrix3d& P_clb_rad2);

class IncrementalCalibration {
 public:
  // The device has passed ValidateDevice at its edge (the file reader, the proto adapter, or it was made by
  // the simulator); the options are checked here.
  static Result<IncrementalCalibration> Create(DeviceDescription device, CalibrationOptions options = {});

  // The epoch has passed ValidateEpoch at its edge. Checks its order (number and time), solves its attitude
  // and announces it to the integrator. An epoch with too few stars is dropped and recorded (Ok); an epoch
  // out of order is InvalidArgument and changes nothing.
  Status AddEpoch(const EpochMeasurement& epoch);
  // Consecutive samples from first_k. Samples that are not gyro increments (NaN, |ρ| too large) or indices
  // going back are InvalidArgument and change nothing; a jump forward after the first epoch is a gap, refused
  // or rejecting the increments across it by options().gaps.
  Status AddImu(int64_t first_k, std::span<const Vector3d> rho_rad);

  // Data checked against the session as it is, and not yet taken (issue 24): a service checks a packet,
  // stores it, and only then applies it in place, with no copy of the session. Prepare finds every refusal
  // AddEpoch and AddImu would give (in the order they would meet them) and solves the epochs' attitudes,
  // changing nothing; Apply takes what Prepare accepted and cannot fail. AddEpoch and AddImu are Prepare and
  // Apply.
  struct Prepared {
    struct Epoch {
      int64_t n = 0;
      double t_s = 0.0;
      std::optional<EpochAttitude> attitude;  // none: the epoch is dropped, for dropped_reason
      std::string dropped_reason;
    };
    std::vector<Epoch> epochs;
    int64_t first_k = 0;
    std::span<const Vector3d> rho_rad;  // the caller's samples: they must outlive Apply
  };
  // The epochs in order, then the samples from first_k (none: an empty span). On a refusal, *failed (when
  // given) is the index of the epoch refused, or -1 for the samples.
  Result<Prepared> Prepare(std::span<const EpochMeasurement> epochs, int64_t first_k,
                           std::span<const Vector3d> rho_rad, int* failed = nullptr) const;
  void Apply(Prepared prepared);

  const DeviceDescription& device() const { return device_; }
  const CalibrationOptions& options() const { return options_; }
  const std::vector<EpochAttitude>& epochs() const { return epochs_; }
  const std::vector<Increment>& increments() const { return increments_; }
  const std::vector<RejectedIncrement>& rejected() const { return rejected_; }
  const std::vector<DroppedEpoch>& dropped_epochs() const { return dropped_; }
  const ConditionReport& condition() const { return condition_; }
  size_t pending_epochs() const { return integrator_.pending_epochs(); }
  int64_t samples_integrated() const { return samples_; }
  // Index of the last IMU sample consumed, when there is one.
  std::optional<int64_t> last_sample_index() const {
    return integrator_.has_samples() ? std::optional<int64_t>(integrator_.last_sample()) : std::nullopt;
  }

  // Runs the estimator on the increments so far. FailedPrecondition (with the missing axis in the message)
  // when the §6 condition fails; InvalidArgument for too few increments; NotConverged from the estimator.
  Result<Calibration> Solve() const;
  // Solve with other estimator options.
  Result<Calibration> Solve(const EstimatorOptions& estimator) const;

 private:
  IncrementalCalibration(DeviceDescription device, CalibrationOptions options);
  void TakeIntervals(std::vector<ImuInterval>& closed);

  DeviceDescription device_;
  CalibrationOptions options_;
  StarUnit star_unit_;
  GyroIntegrator integrator_;
  ConditionTracker tracker_;
  ConditionReport condition_;
  std::vector<EpochAttitude> epochs_;
  std::vector<Increment> increments_;
  std::vector<RejectedIncrement> rejected_;
  std::vector<DroppedEpoch> dropped_;
  int64_t samples_ = 0;
  int64_t last_epoch_n_ = 0;
  bool has_epoch_ = false;
  std::vector<ImuInterval> scratch_;
};

// Feeds a whole in-memory session in time order: every epoch before the IMU sample that closes it
// (SPEC §12). Used by `astrocal solve` and by tests; the server feeds packets as they arrive instead.
Status ReplaySession(std::span<const EpochMeasurement> epochs, std::span<const ImuBlock> imu,
                     IncrementalCalibration& calibration);

}  // namespace astrocal
