// Estimating β (SPEC §7). The paper's Gauss–Newton (§7.2) with the residual-based P_β (§7.3).
#pragma once

#include <Eigen/Dense>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "astrocal/core/increment.h"
#include "astrocal/core/model_check.h"
#include "astrocal/core/status.h"

namespace astrocal {

// SPEC §7.1: F = A_imuᵀ·C·A_avu·Cᵀ, f = ½[F₃₂ − F₂₃, F₁₃ − F₃₁, F₂₁ − F₁₂].
Vector3d IncrementResidual(const Matrix3d& A_imu, const Matrix3d& A_avu, const Matrix3d& C_vf_to_mf);

struct GaussNewtonOptions {
  double step_rad = 1e-7;             // forward-difference step dx of §7.2
  double tolerance_rad = 1e-10;       // stop when |Δβ| falls below this
  int max_iterations = 50;            // more is NotConverged, never a result
  std::optional<Vector3d> beta0_rad;  // start; the paper's rough start β₀ = 0 when absent
  Status Validate() const;
};

enum class Termination { kConverged, kNoConvergence, kSingular };
const char* TerminationName(Termination t);

// What the solver did (DESIGN habit 3: a summary, not a bool).
struct EstimatorSummary {
  Termination termination = Termination::kNoConvergence;
  int iterations = 0;
  std::vector<double> cost_per_iteration;  // e(β_j) = f_Σᵀ f_Σ (rad²), j = 0 … iterations
  double last_step_rad = 0.0;
  // Why it stopped, in words: the same for the same session in every run (no clock, no time in it).
  std::string message;
  // The Ceres estimators (weighted, robust, batch; 0 for the paper's): Ceres' own total_time_in_seconds,
  // summed over the estimator's solves. A time: never compare it, never store it as a result.
  double solver_time_s = 0.0;
  // The batch (SPEC §7.4; 0 for the others): the epochs whose attitudes X_n are in the graph, and the gyro
  // constants and the cameras co-estimated with β.
  int epochs = 0;
  int gyro_constants_estimated = 0;
  int cameras_estimated = 0;
  // The batch with its robust loss: when most epochs' stars disagree with the gyro beyond χ²(0.999), the
  // error model does not fit the session and nothing is left out; this counts those epochs (0 otherwise).
  int misfit_epochs = 0;
};

struct BetaEstimate {
  std::string estimator;  // EstimatorKindName of the estimator (estimators.h)
  Vector3d beta_rad = Vector3d::Zero();
  Matrix3d C_vf_to_mf = Matrix3d::Identity();
  Matrix3d P_beta_rad2 = Matrix3d::Zero();  // the estimator's own covariance (paper: §7.3)
  // SPEC §13: P_β,total = P_β + G_α P_α G_αᵀ + G_M P_M G_Mᵀ (estimators.h computes it; an estimator that
  // co-estimates some constants has them in P_β already and leaves them out of the systematic parts).
  Matrix3d P_beta_total_rad2 = Matrix3d::Zero();
  Matrix3d P_beta_camera_rad2 = Matrix3d::Zero();  // the cameras' stage-one part of the total
  Matrix3d P_beta_gyro_rad2 = Matrix3d::Zero();    // the 12 gyro constants' part of the total
  std::vector<int> outliers;                       // indices into the increments flagged as outlying
  Eigen::VectorXd gyro_constants;                  // co-estimated m (gyro.h order), empty when not
  std::vector<Vector3d> camera_errors_rad;         // co-estimated δα per camera (CF_i), empty when not
  Vector3d residual_sigma_rad = Vector3d::Zero();  // σ_x, σ_y, σ_z of §7.3
  std::vector<Vector3d> residuals_rad;             // f_n(β̂) per increment, MF
  EstimatorSummary summary;
  // The batch (SPEC §15): the header's error model tested against the data; when it failed, β and every
  // covariance above are those of the widened model, and the check keeps the header's P_β,total beside.
  std::optional<ModelCheck> model_check;
};

// The error of an estimate of β against a known truth (simulated sessions, tests): the rotation error
// θ = Log(Ĉ·C(β)ᵀ) (the left error θ_clb of SPEC §1, MF) carried to the Euler angles at the truth,
// δβ = J(β)⁻¹·θ (§8). Triples that differ by 2π or by the (ψ+π, π−ϑ, γ+π) ambiguity of the Euler angles are
// the same rotation, without error. The truth as β, not as C(β): J is taken at the angles it was given in.
Vector3d BetaErrorRad(const Matrix3d& C_estimated_vf_to_mf, const Vector3d& beta_true_rad);
// β̂ − β, the plain difference of the Euler angles: only for the `truth_error_arcsec` of `astrocal solve
// --json`, whose numbers are a contract. It equals BetaErrorRad to first order when both triples are on the
// same branch; a wrap by 2π or the other branch shows in it in full. Everything else uses BetaErrorRad.
Vector3d EulerAngleDifferenceRad(const Vector3d& beta_estimated_rad, const Vector3d& beta_true_rad);

// SPEC §7.2–§7.3 exactly: equal weights, forward-difference Jacobian, Gauss–Newton from β₀.
// NotConverged when the iteration cap is hit; InvalidArgument for fewer than 2 increments.
Result<BetaEstimate> EstimatePaper(std::span<const Increment> increments, const GaussNewtonOptions& options);

}  // namespace astrocal
