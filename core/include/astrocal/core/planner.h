// The planner of the next hold and the stop rule (SPEC §16 [beyond], issue 16).
//
// From the session so far — the batch estimator's joint information (SPEC §7.4: β, every epoch's attitude,
// the 12 gyro constants and the cameras' stage-one errors with their priors) — the planner predicts, for each
// candidate turn of the stand within its limits and each hold length, the information that the turn and the
// hold's epochs would add (noise-free predicted measurements through the same model: the stand's kinematics
// on the rotating Earth, gyro samples through the §4 integrator, the session's mean star pattern per camera),
// and scores the candidates by the predicted decrease of σ_total of β per minute of station time. The stop
// rule says `enough` when every angle's predicted σ_total is at or below the target, or when no candidate
// gains more than min_gain_per_minute.
//
// The predicted σ_total is the Cramér–Rao bound of the batch model at the current estimate, which is what the
// batch estimator reports (SPEC §14: to 0.1 % on golden `paper`); after an adaptive stop the stored σ is
// still the σ to trust, since the stop depends on the data only through the linearisation point and the star
// counts.
#pragma once

#include <Eigen/Dense>
#include <string>
#include <vector>

#include "astrocal/core/estimators.h"
#include "astrocal/core/session_data.h"
#include "astrocal/core/status.h"

namespace astrocal {

struct PlannerOptions {
  // Per angle ψ, ϑ, γ; a zero component has no target (the stop rule then rests on the gain alone).
  Vector3d target_sigma_rad = Vector3d::Zero();
  // Stop when the best candidate's predicted relative decrease of the objective is below this per minute.
  double min_gain_per_minute = 0.02;
  double epoch_spacing_s = 30.0;  // the star unit's cadence in a hold
  std::vector<int> hold_epochs = {2, 3, 4, 6};
  std::vector<double> azimuth_steps_rad;  // empty: ±15°, ±30°, ±60°, ±90°, 180°
  double tilt_step_rad = 15.0 * 3.14159265358979323846 / 180.0;  // tilt levels from the lower limit
  Status Validate() const;
};

// One candidate hold: a single-axis turn from the stand's angles at the last epoch, then the hold's epochs.
struct HoldCandidate {
  double azimuth_rad = 0.0;  // the stand's angles in the hold
  double tilt_rad = 0.0;
  int hold_epochs = 0;
  double station_time_s = 0.0;  // settling, turn, settling, the hold's epochs
  Vector3d predicted_sigma_total_rad = Vector3d::Zero();
  double gain_per_minute = 0.0;  // relative decrease of the objective
};

struct HoldPlan {
  double next_azimuth_rad = 0.0;
  double next_tilt_rad = 0.0;
  int hold_epochs = 0;
  double station_time_s = 0.0;
  Vector3d sigma_total_rad = Vector3d::Zero();            // now (the bound at the current estimate)
  Vector3d predicted_sigma_total_rad = Vector3d::Zero();  // after the planned hold
  Vector3d floor_sigma_rad = Vector3d::Zero();            // what holds at every candidate attitude approach
  bool enough = false;
  bool target_reachable = true;           // the floor is at or below the target on every angle
  std::string reason;                     // in words, for the operator
  std::vector<HoldCandidate> candidates;  // every candidate scored, best first
};

// Needs the header's stand (DeviceDescription::stand) and the stand's angles on the last usable epoch.
// C_vf_to_mf is the current estimate (any rotation before β is determined: only the linearisation point).
Result<HoldPlan> PlanNextHold(const SessionView& session, const Matrix3d& C_vf_to_mf,
                              const PlannerOptions& options = {});

// The Earth's rotation rate (the ERA rate, rad/s), as the simulator's site turns (sim/station.h).
inline constexpr double kEarthRotationRateRadPerS =
    2.0 * 3.14159265358979323846 * 1.00273781191135448 / 86400.0;

// The body rate in MF of a unit on the stand (SPEC §16): the table's rate, the Earth's (earth_rate_enu) plus
// the stand's, R_x(tilt)ᵀ e_z·ȧz + e_x·tilṫ (from Cᵀ Ċ of R_z(az)·R_x(tilt)), carried to MF. The simulator's
// station and the planner's prediction both use it.
Vector3d StandBodyRateMf(const Matrix3d& C_mf_to_table, const Vector3d& earth_rate_enu, double azimuth_rad,
                         double tilt_rad, double azimuth_rate, double tilt_rate);

// The duration of a single-axis turn of `angle_rad` by the stand's raised-cosine profile at its largest rate:
// D = π|A| / (2 ω_max), at least 1 s. The simulator's adaptive station turns with the same profile.
double StandTurnDuration(const StandSpec& stand, double angle_rad);

}  // namespace astrocal
