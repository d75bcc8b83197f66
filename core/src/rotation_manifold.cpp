// Ceres on the rotation (SPEC §1's left error θ_clb, §7.4): the manifold, the solver's options and summary,
// and the covariance of C's tangent; see estimators_internal.h.
#include <ceres/crs_matrix.h>
#include <ceres/iteration_callback.h>
#include <ceres/problem.h>
#include <ceres/solver.h>
#include <ceres/types.h>

#include <Eigen/Dense>
#include <Eigen/SparseCholesky>
#include <Eigen/SparseCore>
#include <optional>
#include <string>
#include <vector>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/status.h"
#include "estimators_internal.h"

namespace astrocal::internal {

Matrix34 TangentFromAmbient(const Vector4d& q) {
  return 2.0 * so3::QuatRightMatrix(q).transpose().bottomRows<3>();
}

bool LeftRotationManifold::Plus(const double* x, const double* delta, double* out) const {
  Vector4d q =
      so3::QuatMultiply(so3::QuatExp(Eigen::Map<const Vector3d>(delta)), Eigen::Map<const Vector4d>(x));
  Eigen::Map<Vector4d> out_map(out);
  out_map = q.normalized();
  return true;
}

bool LeftRotationManifold::PlusJacobian(const double* x, double* jacobian) const {
  const Matrix43 J = 0.5 * so3::QuatRightMatrix(Eigen::Map<const Vector4d>(x)).rightCols<3>();
  Eigen::Map<Eigen::Matrix<double, 4, 3, Eigen::RowMajor>> jacobian_map(jacobian);
  jacobian_map = J;
  return true;
}

bool LeftRotationManifold::Minus(const double* y, const double* x, double* out) const {
  const Vector4d d =
      so3::QuatMultiply(Eigen::Map<const Vector4d>(y), so3::QuatConjugate(Eigen::Map<const Vector4d>(x)));
  Eigen::Map<Vector3d> out_map(out);
  out_map = so3::Log(so3::QuatToMatrix(d.normalized()));
  return true;
}

bool LeftRotationManifold::MinusJacobian(const double* x, double* jacobian) const {
  Eigen::Map<Eigen::Matrix<double, 3, 4, Eigen::RowMajor>> jacobian_map(jacobian);
  jacobian_map = TangentFromAmbient(Eigen::Map<const Vector4d>(x));
  return true;
}

Vector4d QuatOf(const double* q) {
  return Eigen::Map<const Vector4d>(q).normalized();
}

ceres::Solver::Options SolverOptions(int max_iterations, bool sparse) {
  ceres::Solver::Options o;
  o.linear_solver_type = sparse ? ceres::SPARSE_NORMAL_CHOLESKY : ceres::DENSE_QR;
  o.max_num_iterations = max_iterations;
  o.function_tolerance = 1e-14;
  o.gradient_tolerance = 1e-14;
  o.parameter_tolerance = 1e-13;
  o.logging_type = ceres::SILENT;
  o.minimizer_progress_to_stdout = false;
  o.num_threads = 1;
  return o;
}

Status SolverFailure(const char* estimator, const ceres::Solver::Summary& s) {
  std::string msg = std::string("the ") + estimator + " estimator did not converge in " +
                    std::to_string(s.iterations.empty() ? 0 : s.iterations.size() - 1) + " iterations (" +
                    s.message + "): no β is given";
  return Status(StatusCode::kNotConverged, msg);
}

void FillSummary(const ceres::Solver::Summary& s, EstimatorSummary& out) {
  out.iterations = static_cast<int>(s.iterations.size()) - 1;
  out.cost_per_iteration.clear();
  for (const ceres::IterationSummary& it : s.iterations) out.cost_per_iteration.push_back(2.0 * it.cost);
  out.last_step_rad = s.iterations.empty() ? 0.0 : s.iterations.back().step_norm;
  out.termination =
      s.termination_type == ceres::CONVERGENCE ? Termination::kConverged : Termination::kNoConvergence;
  out.message = s.message;
}

std::optional<Matrix3d> LeadingTangentCovariance(ceres::Problem& problem, const std::vector<double*>& order) {
  ceres::Problem::EvaluateOptions eo;
  eo.parameter_blocks = order;
  eo.apply_loss_function = true;
  eo.num_threads = 1;
  ceres::CRSMatrix crs;
  double cost = 0.0;
  if (!problem.Evaluate(eo, &cost, nullptr, nullptr, &crs) || crs.num_cols < 3) return std::nullopt;
  std::vector<Eigen::Triplet<double>> entries;
  entries.reserve(crs.values.size());
  for (int r = 0; r < crs.num_rows; ++r)
    for (int k = crs.rows[static_cast<size_t>(r)]; k < crs.rows[static_cast<size_t>(r) + 1]; ++k)
      entries.emplace_back(r, crs.cols[static_cast<size_t>(k)], crs.values[static_cast<size_t>(k)]);
  Eigen::SparseMatrix<double> J(crs.num_rows, crs.num_cols);
  J.setFromTriplets(entries.begin(), entries.end());
  const Eigen::SparseMatrix<double> H = J.transpose() * J;
  const Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt(H);
  if (ldlt.info() != Eigen::Success) return std::nullopt;
  // Rank: a pivot many orders below the largest means a direction the session does not determine (the test
  // of ceres::Covariance's sparse QR, |R_ii| ≥ 1e-14 |R|max, on D = diag(R)²).
  const VectorXd D = ldlt.vectorD();
  if (!(D.minCoeff() > 1e-28 * D.maxCoeff())) return std::nullopt;
  MatrixXd unit = MatrixXd::Zero(crs.num_cols, 3);
  unit.topRows<3>().setIdentity();
  const MatrixXd X = ldlt.solve(unit);
  const Matrix3d P = X.topRows<3>();
  if (!P.allFinite()) return std::nullopt;
  return Symmetrized(P);
}

}  // namespace astrocal::internal
