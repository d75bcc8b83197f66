// SPEC §7.4: the weighted and the robust estimator, Σ f_nᵀ W_n f_n by Ceres on the rotation manifold, with
// their total covariance of §13 (estimators.h).
#include <ceres/loss_function.h>
#include <ceres/problem.h>
#include <ceres/solver.h>
#include <ceres/types.h>

#include <Eigen/Dense>
#include <string>
#include <vector>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/increment.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/status.h"
#include "estimators_internal.h"

namespace astrocal {

Result<BetaEstimate> EstimateWeighted(const SessionView& view, const EstimatorOptions& options, bool robust) {
  using internal::CheckSession;
  using internal::FillResiduals;
  using internal::FillSummary;
  using internal::IncrementCost;
  using internal::kGyroWhiteFloorRad2;
  using internal::LeftRotationManifold;
  using internal::SolverFailure;
  using internal::SolverOptions;
  using internal::StartRotation;
  using internal::WhiteningFromInformation;
  if (Status s = options.Validate(); !s.ok()) return s;
  if (Status s = CheckSession(view); !s.ok()) return s;
  Result<Matrix3d> start = StartRotation(view, options);
  if (!start.ok()) return start.status();
  const Matrix3d C0 = start.value();
  const size_t N = view.increments.size();
  std::vector<Matrix3d> W(N), Lt(N);
  Vector4d q = so3::MatrixToQuat(C0);
  ceres::Solver::Summary summary;
  double solver_time_s = 0.0;  // Ceres' own clock, summed over the passes
  const char* name = EstimatorKindName(robust ? EstimatorKind::kRobust : EstimatorKind::kWeighted);
  // W_n depends on C: solve, re-weight at the solution, solve again. The robust estimator does both with a
  // Cauchy loss, then flags the increments beyond χ²₃(0.999) and solves once more without them.
  std::vector<bool> keep(N, true);
  std::vector<int> flagged;
  const int passes = robust ? 3 : 2;
  for (int pass = 0; pass < passes; ++pass) {
    const Matrix3d C = so3::QuatToMatrix(q.normalized());
    for (size_t n = 0; n < N; ++n) {
      const Increment& inc = view.increments[n];
      const Matrix3d R = C * inc.P_eps_avu_rad2 * C.transpose() + inc.E_imu_rad2 +
                         kGyroWhiteFloorRad2 * Matrix3d::Identity();
      W[n] = Symmetrized(R.inverse());
      Lt[n] = WhiteningFromInformation(W[n]);
    }
    if (robust && pass == 2) {
      for (size_t n = 0; n < N; ++n) {
        const Increment& inc = view.increments[n];
        if ((Lt[n] * IncrementResidual(inc.A_imu, inc.A_avu, C)).squaredNorm() > options.outlier_chi2) {
          keep[n] = false;
          flagged.push_back(static_cast<int>(n));
        }
      }
      if (static_cast<int>(N) - static_cast<int>(flagged.size()) < 2)
        return FailedPrecondition(std::string(name) + ": " + std::to_string(flagged.size()) + " of " +
                                  std::to_string(N) + " increments are outlying: too few are left to give β");
    }
    ceres::Problem::Options po;
    po.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    ceres::Problem problem(po);
    LeftRotationManifold manifold;
    for (size_t n = 0; n < N; ++n) {
      if (!keep[n]) continue;
      const Increment& inc = view.increments[n];
      problem.AddResidualBlock(new IncrementCost(inc.A_imu, inc.A_avu, Lt[n]),
                               robust && pass < 2 ? new ceres::CauchyLoss(options.robust_scale) : nullptr,
                               q.data());
    }
    problem.SetManifold(q.data(), &manifold);
    ceres::Solve(SolverOptions(options.max_iterations), &problem, &summary);
    solver_time_s += summary.total_time_in_seconds;
    if (summary.termination_type != ceres::CONVERGENCE) return SolverFailure(name, summary);
  }
  BetaEstimate out;
  out.estimator = name;
  out.C_vf_to_mf = so3::QuatToMatrix(q.normalized());
  out.beta_rad = so3::MatrixToEuler(out.C_vf_to_mf);
  out.outliers = flagged;
  FillSummary(summary, out.summary);
  out.summary.solver_time_s = solver_time_s;
  FillResiduals(view.increments, out);
  // The increments left out have no weight in the normal equations or the budget.
  std::vector<Matrix3d> W_eff = W;
  Matrix3d A = Matrix3d::Zero();
  for (size_t n = 0; n < N; ++n) {
    if (!keep[n]) W_eff[n].setZero();
    const Matrix3d H =
        IncrementResidualJacobian(view.increments[n].A_imu, view.increments[n].A_avu, out.C_vf_to_mf);
    A += H.transpose() * W_eff[n] * H;
  }
  out.P_beta_rad2 = ThetaToBetaCovariance(out.beta_rad, A.inverse());
  const CovarianceBudget budget = IncrementEstimatorBudget(view, out.C_vf_to_mf, W_eff);
  out.P_beta_camera_rad2 = ThetaToBetaCovariance(out.beta_rad, budget.camera);
  out.P_beta_gyro_rad2 = ThetaToBetaCovariance(out.beta_rad, budget.gyro);
  out.P_beta_total_rad2 = ThetaToBetaCovariance(out.beta_rad, budget.Total());
  out.summary.message = std::string(name) + ": " + out.summary.message;
  return out;
}

}  // namespace astrocal
