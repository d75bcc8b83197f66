// What the estimators of estimators.h (SPEC §7.4, §13) share, private to core/src:
//   rotation_manifold.cpp  Ceres on the rotation manifold: the manifold, the solver's options and summary,
//                          the covariance of C's tangent;
//   factors.cpp            the costs of the factors (weighted: the increment; batch: stars, gyro, priors);
//   cramer_rao.cpp         the batch's joint linearised model, its marginal of C and the Cramér–Rao bound;
//   hand_eye.cpp           the start of the Ceres estimators;
//   estimators.cpp         the dispatcher and the checks and residuals every estimator shares.
#pragma once

#include <ceres/cost_function.h>
#include <ceres/manifold.h>
#include <ceres/problem.h>
#include <ceres/sized_cost_function.h>
#include <ceres/solver.h>

#include <Eigen/Dense>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "astrocal/core/estimator.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/gyro.h"
#include "astrocal/core/increment.h"
#include "astrocal/core/session_data.h"
#include "astrocal/core/star_attitude.h"
#include "astrocal/core/status.h"

namespace astrocal::internal {

using Matrix34 = Eigen::Matrix<double, 3, 4>;
using Matrix43 = Eigen::Matrix<double, 4, 3>;
using Eigen::MatrixXd;
using Eigen::VectorXd;

// A floor of (1e-10 rad)² on an increment's noise before it becomes a weight: the weighted and robust
// estimators' W_n = (C P_εavu Cᵀ + E_imu + floor·I)⁻¹, the batch's gyro factor and the Cramér–Rao model's
// (E_white + floor·I)⁻¹. It keeps a noiseless gyro's weight finite (≤ 1e20 rad⁻²) and the whitened Ceres
// problem scaled: a model quantity, part of every such estimate. Not the same thing as the §6 condition's
// kZeroCovarianceGuardRad2 (1e-30 rad², condition.cpp), a pure guard below the round-off of any real
// covariance; either in the other's place would move the numbers of real sessions (1e-20 is 1e-9 of a star
// increment's ≈ 1e-11 rad²).
inline constexpr double kGyroWhiteFloorRad2 = 1e-20;

// ---- rotation_manifold.cpp ----

// ∂δ/∂q for q ← Exp(δ)∘q at δ = 0 (the pseudo-inverse of the manifold's PlusJacobian): 2·[0 I]·R(q)ᵀ.
Matrix34 TangentFromAmbient(const Vector4d& q);

// The rotation manifold with the project's left error (SPEC §1: θ_clb is a left rotation in MF):
// Plus(q, δ) = Exp(δ)∘q, δ a rotation vector (the full angle, unlike ceres::QuaternionManifold's half angle).
class LeftRotationManifold final : public ceres::Manifold {
 public:
  int AmbientSize() const override { return 4; }
  int TangentSize() const override { return 3; }
  bool Plus(const double* x, const double* delta, double* out) const override;
  bool PlusJacobian(const double* x, double* jacobian) const override;
  bool Minus(const double* y, const double* x, double* out) const override;
  bool MinusJacobian(const double* x, double* jacobian) const override;
};

// The unit quaternion of a 4-parameter block.
Vector4d QuatOf(const double* q);

// Dense QR for the one-block problems; the batch graph (a chain of epochs tied to a few global blocks) is
// sparse: normal equations by sparse Cholesky (SuiteSparse, as Debian's Ceres is built).
ceres::Solver::Options SolverOptions(int max_iterations, bool sparse = false);

// NotConverged, with the iterations and Ceres' reason: no β is given.
Status SolverFailure(const char* estimator, const ceres::Solver::Summary& summary);

// Iterations, cost per iteration (2× Ceres' ½|r|²), last step, termination and Ceres' message of a solve.
// Not its time: the caller sums Ceres' total_time_in_seconds into EstimatorSummary::solver_time_s.
void FillSummary(const ceres::Solver::Summary& summary, EstimatorSummary& out);

// The covariance of the first parameter block's tangent (3 columns) from the Jacobian at the solution, loss
// functions applied as in the solve: a sparse LDLT of JᵀJ with the columns in the given order. Deterministic:
// the same session gives the same bits in every process (ceres::Covariance orders its columns by the blocks'
// memory addresses, so its last bits change with the heap: a crash campaign found stored P_β differing in the
// 16th digit between the streamed and the replayed session). nullopt when the session does not determine it.
std::optional<Matrix3d> LeadingTangentCovariance(ceres::Problem& problem, const std::vector<double*>& order);

// ---- factors.cpp ----

// Upper factor Lᵀ of W = L Lᵀ, so that |Lᵀ r|² = rᵀ W r.
Matrix3d WhiteningFromInformation(const Matrix3d& W);
// The same for W = (P + floor·I)⁻¹.
Matrix3d WhiteningFromCovariance(const Matrix3d& P_rad2, double floor_rad2);

// One camera's stars at one epoch, whitened: r_i = S_i (φ + C_i δα_i) − o_i with S_iᵀS_i = W_i and
// S_iᵀ o_i = g_i (star_attitude.h). A camera with one star gives 2 rows, with more 3.
struct CameraRows {
  MatrixXd S;  // k × 3
  VectorXd o;  // k
  Matrix3d C_cf_to_vf = Matrix3d::Identity();
  int alpha_slot = -1;  // index of the camera among the co-estimated ones, −1 if none
};

// The cameras of an epoch with stars; estimated_cameras: the indices of the co-estimated cameras.
std::vector<CameraRows> EpochCameraRows(const DeviceDescription& device, const EpochAttitude& epoch,
                                        const std::vector<int>& estimated_cameras);
// The rows of an epoch's star factor.
int RowCount(const std::vector<CameraRows>& rows);

// Weighted/robust: one increment, r = Lᵀ f_n(C) (SPEC §7.1).
class IncrementCost final : public ceres::SizedCostFunction<3, 4> {
 public:
  IncrementCost(const Matrix3d& A_imu, const Matrix3d& A_avu, const Matrix3d& whitening)
      : A_imu_(A_imu), A_avu_(A_avu), Lt_(whitening) {}
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override;

 private:
  Matrix3d A_imu_, A_avu_, Lt_;
};

// Batch: the stars of one epoch, camera by camera. Blocks: X_n (4), C (4) and, when co-estimated, the
// cameras' stage-one errors (3 per estimated camera).
class StarCost final : public ceres::CostFunction {
 public:
  StarCost(const Matrix3d& C_vf_to_gcrs, std::vector<CameraRows> rows, int estimated_cameras);
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override;

 private:
  Matrix3d C_star_;
  std::vector<CameraRows> rows_;
  int n_alpha_ = 0;
};

// Batch: the gyro increment between two epochs. Blocks: X_a (4), X_b (4) and, when co-estimated, the
// active gyro constants (SPEC §13's S, the columns of the active ones in S_active).
class GyroCost final : public ceres::CostFunction {
 public:
  GyroCost(const Matrix3d& A_imu, const Matrix3d& whitening, const MatrixXd& S_active,
           std::vector<int> active);
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override;

 private:
  Matrix3d A_imu_, Lt_;
  MatrixXd S_active_;
  std::vector<int> active_;
};

// A Gaussian prior N(0, P) on a vector block: r = L x with LᵀL = P⁻¹.
class PriorCost final : public ceres::CostFunction {
 public:
  explicit PriorCost(MatrixXd whitening);
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override;

 private:
  MatrixXd L_;
};

// ---- cramer_rao.cpp ----

// The states the batch model can hold beside C and the epochs' attitudes.
struct Systematics {
  std::vector<int> gyro;        // indices of m with a positive prior σ
  std::vector<int> cameras;     // camera indices with a non-zero P_α
  GyroConstants gyro_variance;  // diag P_M
};
Systematics ActiveSystematics(const DeviceDescription& device);

// P_α⁻¹, regularised by 1e-9·tr P_α so that a camera error known about one axis only stays invertible.
MatrixXd CameraPriorInformation(const Matrix3d& P_alpha_rad2);

// Epochs used by increments, in order, and the index of each epoch's state.
std::map<int, int> EpochStates(std::span<const Increment> increments);

// The joint linearised model of the batch estimator, dense: states [δC (3), δX_n (3 each), m (active gyro
// constants), δα (3 per active camera)]; information = Σ Jᵀ Σ⁻¹ J over the star and gyro factors, plus
// the priors of m and δα (kept apart so that "known" systematics can drop them).
struct JointModel {
  MatrixXd information;  // without priors
  MatrixXd prior;        // priors of m and δα (same size)
  int n_x = 0, off_m = 0, n_m = 0, off_a = 0, n_a = 0;
  int size() const { return static_cast<int>(information.rows()); }
};
// At C and the epochs' attitudes X (indexed by states), with the systematics sys.
JointModel BuildJointModel(const SessionView& view, const Matrix3d& C, const std::map<int, int>& states,
                           const std::vector<Matrix3d>& X, const Systematics& sys);

// Marginal covariance of δC when the states `est` are estimated (their information and priors), and the
// systematic part from the states `sys_idx` that are not estimated but random with their priors:
// δx̂ = −Λ_ee⁻¹ Λ_es s, Cov = Λ_ee⁻¹ + Λ_ee⁻¹ Λ_es P_s Λ_seᵀ Λ_ee⁻¹ (C block).
struct MarginalC {
  Matrix3d estimated = Matrix3d::Zero();
  Matrix3d gyro = Matrix3d::Zero();
  Matrix3d camera = Matrix3d::Zero();
  bool ok = true;
};
MarginalC MarginalOfC(const JointModel& jm, bool estimate_m, bool estimate_a, bool systematics_random);

// ---- hand_eye.cpp ----

// The start of the Ceres estimators: the one given, or the hand-eye solution (§7.4).
Result<Matrix3d> StartRotation(const SessionView& view, const EstimatorOptions& options);

// ---- estimators.cpp ----

// The device is there, at least 2 increments, and every increment's epochs are in the session.
Status CheckSession(const SessionView& view);

// f_n(Ĉ) per increment and σ_x, σ_y, σ_z of §7.3 at the estimate's C_vf_to_mf.
void FillResiduals(std::span<const Increment> increments, BetaEstimate& out);

// χ²_k at 0.999: the exact kChiSquare3Quantile999 for k = 3, Wilson–Hilferty at kNormalQuantile999 otherwise
// (estimators.h).
double ChiSquareQuantile999(int k);

// A number in a message, 4 significant digits.
std::string Fmt(double x);

}  // namespace astrocal::internal
