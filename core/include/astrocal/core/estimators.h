// Estimators of β beyond the paper's (SPEC §7.4) and the honest covariance of every estimator (SPEC §13),
// with the Cramér–Rao bound of a session.
//
// All estimators return a BetaEstimate. The rotation is estimated on the manifold: C_VF^MF ← Exp([δ×])·C
// (the left error θ_clb of SPEC §1, in MF), and covariances are computed for δ first, then carried to the
// Euler angles with θ_clb = J(β) δβ (§8).
//
//   paper     §7.2–§7.3 exactly (estimator.h); P_β,total adds the camera and gyro terms of §13.
//   weighted  Σ f_nᵀ W_n f_n, W_n = (C P_εavu,n Cᵀ + E_imu,n)⁻¹, Ceres on the rotation manifold, analytic
//             Jacobians; P_β = (HᵀWH)⁻¹.
//   robust    weighted with a Cauchy loss; increments whose whitened residual is beyond χ²₃(0.999) are
//             flagged and listed (the outliers the paper saw in its Fig. 2).
//   batch     one factor graph over every epoch (§7.4), robust to faulty epochs: C_VF^MF, the MF attitude X_n
//             of every epoch, the 12 gyro constants and the cameras' stage-one errors with their priors;
//             factors: the star attitude of each epoch (covariance: its star noise), the gyro increment
//             between neighbours (its white noise, the constants through the §13 sensitivity S_n). P_β from a
//             sparse LDLT of JᵀJ in a fixed column order (the same bits in every process).
//
// For the estimators that difference epochs (paper, weighted, robust) the total is the first-order error
// of their own normal equations: the white part with the correlation of neighbouring increments (they share
// an epoch, §5.5), and the sensitivities G_α, G_M to the camera angles and gyro constants.
#pragma once

#include <Eigen/Dense>
#include <array>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/increment.h"
#include "astrocal/core/model_check.h"
#include "astrocal/core/session_data.h"
#include "astrocal/core/star_attitude.h"
#include "astrocal/core/status.h"

namespace astrocal {

// The p-quantile of χ²(k) by Wilson–Hilferty, z the standard normal quantile of p (< 0.5 % error for k ≥ 30,
// ≈ 1 % for k ≥ 3 in the body of the distribution, more in its tail: 1.7 % at k = 3, p = 0.999). The batch's
// thresholds on an epoch's k star rows and the NEES bands of the Monte Carlo use it.
double ChiSquareQuantile(double k, double z);
// z of the standard normal at p = 0.999, the level of every outlier test here.
inline constexpr double kNormalQuantile999 = 3.0902;
// χ²₃(0.999) = 16.266 (tables): the exact value, and the one source of it. A test of a 3-vector uses it
// rather than ChiSquareQuantile(3, kNormalQuantile999) = 16.55, which is 1.7 % high: the robust estimator's
// whitened increment residual (EstimatorOptions::outlier_chi2) and a batch epoch with 3 star rows.
inline constexpr double kChiSquare3Quantile999 = 16.27;

enum class EstimatorKind { kPaper, kWeighted, kRobust, kBatch };
// Every estimator, in the order the command lines and the docs list them.
inline constexpr std::array<EstimatorKind, 4> kEstimatorKinds = {
    EstimatorKind::kPaper, EstimatorKind::kWeighted, EstimatorKind::kRobust, EstimatorKind::kBatch};
// "paper", "weighted", "robust", "batch": the names in a calibration (BetaEstimate::estimator), on the
// command lines and in the service's configuration.
const char* EstimatorKindName(EstimatorKind kind);
// The kind of one of those names; nullopt for anything else.
std::optional<EstimatorKind> ParseEstimatorKind(std::string_view name);
// The names of kEstimatorKinds in their order (a command line's choices) and in words for a message:
// "paper, weighted, robust or batch".
std::vector<std::string> EstimatorKindNames();
std::string EstimatorKindChoices();
// The estimator the CLI and the service use unless told otherwise: the one docs/ACCURACY.md shows best
// with an honest covariance.
inline constexpr EstimatorKind kDefaultEstimator = EstimatorKind::kBatch;

struct EstimatorOptions {
  EstimatorKind kind = kDefaultEstimator;
  GaussNewtonOptions gauss_newton;  // the paper's (§7.2)
  int max_iterations = 100;         // Ceres iterations of weighted, robust and batch
  double robust_scale = 3.0;        // Cauchy scale on the whitened residual norm (≈ 1.7σ per axis)
  double outlier_chi2 = kChiSquare3Quantile999;  // whitened |f|² beyond χ²₃(0.999) flags an increment
  bool batch_gyro_constants = true;  // batch: co-estimate the 12 gyro constants (else: in the total)
  bool batch_camera_errors = true;   // batch: co-estimate the cameras' stage-one errors (else: total)
  // batch: a Huber loss on each epoch's star residuals, quadratic up to χ²_k(0.999) (k: the epoch's rows),
  // so that a faulty epoch (a time-sync fault, a blurred frame) cannot pull β; such epochs are flagged and
  // the increments that touch them listed as outliers.
  bool batch_robust = true;
  // batch: the model check of SPEC §15 after the solve (χ² of the co-estimated constants against their
  // priors and of the residuals), and the widened solve when it fails.
  ModelCheckOptions model_check;
  std::optional<Matrix3d>
      start_C_vf_to_mf;  // start of weighted/robust/batch; the hand-eye solution if absent
  Status Validate() const;
};

// What an estimator sees of a session: the device, the usable epochs and the increments between them.
struct SessionView {
  const DeviceDescription* device = nullptr;
  std::span<const EpochAttitude> epochs;
  std::span<const Increment> increments;
};

// §7.4 closed form: the rotation C with q_imu,n ∘ q_C = q_C ∘ q_avu,n for all n in the least-squares sense
// (the right singular vector of the stacked 4×4 blocks L(q_imu) − R(q_avu), each scaled by 1/σ_Σ,n).
// FailedPrecondition when the increments do not fix C (one axis only).
Result<Matrix3d> HandEyeRotation(std::span<const Increment> increments);

// ∂f_n/∂δ of the §7.1 residual for C ← Exp([δ×])·C: ½[(tr F·I − F)·A_imuᵀ − (tr F·I − Fᵀ)], F of §7.1
// (≈ A_imuᵀ − I = H_n of §6 at the solution).
Matrix3d IncrementResidualJacobian(const Matrix3d& A_imu, const Matrix3d& A_avu, const Matrix3d& C_vf_to_mf);

// P_β = J(β)⁻¹ P_θ J(β)⁻ᵀ (§8): ThetaToBetaCovariance in covariance.h.

// First-order error of an estimator that solves Σ H_nᵀ W_n f_n = 0 at C, in θ_clb (MF):
// white (star noise, with the correlation of increments that share an epoch, and the gyro's ARW),
// camera (G_α P_α G_αᵀ) and gyro (G_M P_M G_Mᵀ). W_n per increment; empty W means W_n = I (the paper).
struct CovarianceBudget {
  Matrix3d white = Matrix3d::Zero();
  Matrix3d camera = Matrix3d::Zero();
  Matrix3d gyro = Matrix3d::Zero();
  Matrix3d Total() const { return white + camera + gyro; }
};
CovarianceBudget IncrementEstimatorBudget(const SessionView& session, const Matrix3d& C_vf_to_mf,
                                          std::span<const Matrix3d> weights);

// Fills P_beta_total_rad2 and its systematic parts for the paper's estimate (SPEC §13: P_β + G_α P_α G_αᵀ +
// G_M P_M G_Mᵀ with the paper's equal weights).
void AddPaperSystematics(const SessionView& session, BetaEstimate& estimate);

Result<BetaEstimate> EstimateWeighted(const SessionView& session, const EstimatorOptions& options,
                                      bool robust);
Result<BetaEstimate> EstimateBatch(const SessionView& session, const EstimatorOptions& options);
// Runs options.kind (the paper's with its total covariance, or one of the above).
Result<BetaEstimate> Estimate(const SessionView& session, const EstimatorOptions& options);

// The Cramér–Rao bound of a session (the joint linearised model of the batch estimator at C and the
// epochs' attitudes X_n = C_VF^GCRS(n)·Cᵀ): β, every X_n, the 12 gyro constants and the cameras'
// stage-one errors unknown with their priors; and the same with the constants and camera errors known.
struct CramerRaoBound {
  Matrix3d P_beta_unknown_rad2 = Matrix3d::Zero();  // systematics unknown (priors from the header)
  Matrix3d P_beta_known_rad2 = Matrix3d::Zero();    // systematics known exactly
  Vector3d sigma_unknown_rad() const { return SigmaOf(P_beta_unknown_rad2); }
  Vector3d sigma_known_rad() const { return SigmaOf(P_beta_known_rad2); }
};
Result<CramerRaoBound> ComputeCramerRao(const SessionView& session, const Matrix3d& C_vf_to_mf);

// The factors of the batch estimator, exposed so that tests can check their analytic Jacobians against
// numerical ones. Perturbations are left ones, X ← Exp([δ×])·X, C ← Exp([δ×])·C.
//   star: φ = Log((X C)ᵀ Ĉ), the error of the epoch's star attitude Ĉ = C_VF^GCRS; each camera i then gives
//         the residual W_i^½ (φ + C_CFᵢ^VF δα_i) − W_i^−½ g_i (star_attitude.h's W_i, g_i);
//   gyro: r = Log(X_bᵀ X_a Â_imu) − S m     (§13's S)
struct StarFactorJacobians {
  Vector3d r;         // φ
  Matrix3d d_X, d_C;  // ∂φ/∂δX, ∂φ/∂δC
};
StarFactorJacobians StarFactor(const Matrix3d& X, const Matrix3d& C, const Matrix3d& C_vf_to_gcrs);
struct GyroFactorJacobians {
  Vector3d r;
  Matrix3d d_Xa, d_Xb;  // ∂r/∂m = −S
};
GyroFactorJacobians GyroFactor(const Matrix3d& X_a, const Matrix3d& X_b, const Matrix3d& A_imu,
                               const Eigen::Matrix<double, 3, 12>& S, const Eigen::Matrix<double, 12, 1>& m);

}  // namespace astrocal
