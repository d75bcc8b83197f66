// SPEC §7.1–§7.3.
#include "astrocal/core/estimator.h"

#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <cmath>
#include <sstream>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/so3.h"

namespace astrocal {

Vector3d IncrementResidual(const Matrix3d& A_imu, const Matrix3d& A_avu, const Matrix3d& C) {
  const Matrix3d F = A_imu.transpose() * C * A_avu * C.transpose();
  return 0.5 * Vector3d(F(2, 1) - F(1, 2), F(0, 2) - F(2, 0), F(1, 0) - F(0, 1));
}

Vector3d BetaErrorRad(const Matrix3d& C_estimated_vf_to_mf, const Vector3d& beta_true_rad) {
  const Vector3d theta = so3::Log(C_estimated_vf_to_mf * so3::EulerToMatrix(beta_true_rad).transpose());
  return so3::EulerJacobian(beta_true_rad).inverse() * theta;
}

Vector3d EulerAngleDifferenceRad(const Vector3d& beta_estimated_rad, const Vector3d& beta_true_rad) {
  return beta_estimated_rad - beta_true_rad;
}

Status GaussNewtonOptions::Validate() const {
  if (!(step_rad > 0.0 && step_rad < 1e-2)) return InvalidArgument("step_rad must be in (0, 1e-2)");
  if (!(tolerance_rad > 0.0)) return InvalidArgument("tolerance_rad must be positive");
  if (max_iterations < 1 || max_iterations > 10000)
    return InvalidArgument("max_iterations must be in [1, 10000]");
  if (beta0_rad && !beta0_rad->allFinite()) return InvalidArgument("beta0 must be finite");
  return Status::Ok();
}

const char* TerminationName(Termination t) {
  switch (t) {
    case Termination::kConverged:
      return "converged";
    case Termination::kNoConvergence:
      return "no_convergence";
    case Termination::kSingular:
      return "singular";
  }
  return "unknown";
}

namespace {

// f_Σ(β): 3(N−1) stacked residuals.
Eigen::VectorXd StackedResiduals(std::span<const Increment> inc, const Vector3d& beta) {
  const Matrix3d C = so3::EulerToMatrix(beta);
  Eigen::VectorXd f(3 * inc.size());
  for (size_t n = 0; n < inc.size(); ++n)
    f.segment<3>(3 * n) = IncrementResidual(inc[n].A_imu, inc[n].A_avu, C);
  return f;
}

}  // namespace

Result<BetaEstimate> EstimatePaper(std::span<const Increment> inc, const GaussNewtonOptions& options) {
  if (Status s = options.Validate(); !s.ok()) return s;
  if (inc.size() < 2) {
    return InvalidArgument("only " + std::to_string(inc.size()) +
                           " usable increment(s): the estimator needs at least 2 (3 epochs)");
  }
  BetaEstimate out;
  out.estimator = EstimatorKindName(EstimatorKind::kPaper);
  Vector3d beta = options.beta0_rad.value_or(Vector3d::Zero());
  const Eigen::Index rows = static_cast<Eigen::Index>(3 * inc.size());
  Eigen::MatrixXd H(rows, 3);
  Eigen::VectorXd f = StackedResiduals(inc, beta);
  out.summary.cost_per_iteration.push_back(f.squaredNorm());

  auto jacobian = [&](const Vector3d& b, const Eigen::VectorXd& f0) {
    for (int x = 0; x < 3; ++x) {
      Vector3d bd = b;
      bd[x] += options.step_rad;
      H.col(x) = (StackedResiduals(inc, bd) - f0) / options.step_rad;
    }
  };

  bool converged = false;
  for (int j = 1; j <= options.max_iterations; ++j) {
    jacobian(beta, f);
    const Matrix3d HtH = H.transpose() * H;
    Eigen::LDLT<Matrix3d> ldlt(HtH);
    if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 1e-14 * ldlt.vectorD().maxCoeff())) {
      out.summary.termination = Termination::kSingular;
      out.summary.iterations = j;
      out.summary.message = "HᵀH is singular: the increments do not determine β (see the §6 condition)";
      return Status(StatusCode::kFailedPrecondition, out.summary.message);
    }
    const Vector3d delta = -ldlt.solve(H.transpose() * f);
    beta += delta;
    f = StackedResiduals(inc, beta);
    out.summary.cost_per_iteration.push_back(f.squaredNorm());
    out.summary.iterations = j;
    out.summary.last_step_rad = delta.norm();
    if (!beta.allFinite()) break;
    if (delta.norm() < options.tolerance_rad) {
      converged = true;
      break;
    }
  }
  if (!converged) {
    std::ostringstream os;
    os << "Gauss–Newton did not converge in " << options.max_iterations << " iterations (last step "
       << out.summary.last_step_rad * so3::kRadToArcsec << "″): no β is given";
    out.summary.termination = Termination::kNoConvergence;
    out.summary.message = os.str();
    return Status(StatusCode::kNotConverged, os.str());
  }
  out.summary.termination = Termination::kConverged;
  {
    std::ostringstream os;
    os << "converged: |Δβ| = " << out.summary.last_step_rad << " rad < " << options.tolerance_rad << " rad";
    out.summary.message = os.str();
  }

  // §7.3 with the Jacobian at the estimate.
  jacobian(beta, f);
  const size_t n_inc = inc.size();
  Vector3d var = Vector3d::Zero();
  out.residuals_rad.resize(n_inc);
  for (size_t n = 0; n < n_inc; ++n) {
    out.residuals_rad[n] = f.segment<3>(3 * n);
    var += out.residuals_rad[n].cwiseAbs2();
  }
  var /= static_cast<double>(n_inc);
  out.residual_sigma_rad = var.cwiseSqrt();
  const Matrix3d HtH_inv = (H.transpose() * H).inverse();
  Matrix3d HtRH = Matrix3d::Zero();
  for (size_t n = 0; n < n_inc; ++n) {
    const Eigen::Matrix<double, 3, 3> Hn = H.middleRows<3>(3 * static_cast<Eigen::Index>(n));
    HtRH += Hn.transpose() * var.asDiagonal() * Hn;
  }
  out.P_beta_rad2 = Symmetrized(HtH_inv * HtRH * HtH_inv);
  out.beta_rad = beta;
  out.C_vf_to_mf = so3::EulerToMatrix(beta);
  return out;
}

}  // namespace astrocal
