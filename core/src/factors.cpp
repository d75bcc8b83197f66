// The factors of the estimators (SPEC §7.1, §7.4): the increment's residual Jacobian, the batch's star and
// gyro factors (estimators.h) and their Ceres costs, whitened (estimators_internal.h).
#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <utility>
#include <vector>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/session_data.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/star_attitude.h"
#include "estimators_internal.h"

namespace astrocal {

Matrix3d IncrementResidualJacobian(const Matrix3d& A_imu, const Matrix3d& A_avu, const Matrix3d& C) {
  const Matrix3d F = A_imu.transpose() * C * A_avu * C.transpose();
  const double tr = F.trace();
  const Matrix3d I = Matrix3d::Identity();
  return 0.5 * ((tr * I - F) * A_imu.transpose() - (tr * I - F.transpose()));
}

StarFactorJacobians StarFactor(const Matrix3d& X, const Matrix3d& C, const Matrix3d& C_star) {
  StarFactorJacobians f;
  const Matrix3d Y = X * C;
  f.r = so3::Log(Y.transpose() * C_star);
  // (XC)' = Exp(δx + X δc)·XC, so φ ≈ φ0 − J_l⁻¹(φ0)·Yᵀ(δx + X δc) and YᵀX = Cᵀ.
  const Matrix3d Ji = so3::LeftJacobianInverse(f.r);
  f.d_X = -Ji * Y.transpose();
  f.d_C = -Ji * C.transpose();
  return f;
}

GyroFactorJacobians GyroFactor(const Matrix3d& X_a, const Matrix3d& X_b, const Matrix3d& A_imu,
                               const Eigen::Matrix<double, 3, 12>& S, const Eigen::Matrix<double, 12, 1>& m) {
  GyroFactorJacobians f;
  const Vector3d r0 = so3::Log(X_b.transpose() * X_a * A_imu);
  f.r = r0 - S * m;
  // X_bᵀ Exp(−δb) Exp(δa) X_a Â = Exp(X_bᵀ(δa − δb))·X_bᵀ X_a Â.
  const Matrix3d JiXbt = so3::LeftJacobianInverse(r0) * X_b.transpose();
  f.d_Xa = JiXbt;
  f.d_Xb = -JiXbt;
  return f;
}

namespace internal {

namespace {

template <int Rows, int Cols>
void StoreRowMajor(const Eigen::Matrix<double, Rows, Cols>& m, double* out) {
  Eigen::Map<Eigen::Matrix<double, Rows, Cols, Eigen::RowMajor>>(out, m.rows(), m.cols()) = m;
}
void StoreRowMajorX(const MatrixXd& m, double* out) {
  Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(out, m.rows(),
                                                                                     m.cols()) = m;
}

}  // namespace

Matrix3d WhiteningFromInformation(const Matrix3d& W) {
  Eigen::LLT<Matrix3d> llt(Symmetrized(W));
  return llt.matrixU();
}

Matrix3d WhiteningFromCovariance(const Matrix3d& P, double floor_rad2) {
  const Matrix3d Pf = Symmetrized(P) + floor_rad2 * Matrix3d::Identity();
  return WhiteningFromInformation(Pf.inverse());
}

std::vector<CameraRows> EpochCameraRows(const DeviceDescription& d, const EpochAttitude& e,
                                        const std::vector<int>& estimated_cameras) {
  std::vector<CameraRows> rows;
  for (size_t i = 0; i < e.W_camera.size(); ++i) {
    const Matrix3d W = Symmetrized(e.W_camera[i]);
    if (W.trace() <= 0.0) continue;
    Eigen::SelfAdjointEigenSolver<Matrix3d> eig(W);
    const double top = eig.eigenvalues().maxCoeff();
    CameraRows c;
    int k = 0;
    for (int a = 0; a < 3; ++a) k += eig.eigenvalues()[a] > 1e-9 * top ? 1 : 0;
    c.S.resize(k, 3);
    c.o.resize(k);
    int row = 0;
    for (int a = 0; a < 3; ++a) {
      const double lambda = eig.eigenvalues()[a];
      if (!(lambda > 1e-9 * top)) continue;
      const Vector3d u = eig.eigenvectors().col(a);
      c.S.row(row) = std::sqrt(lambda) * u.transpose();
      c.o[row] = u.dot(e.g_camera[i]) / std::sqrt(lambda);
      ++row;
    }
    c.C_cf_to_vf = so3::EulerToMatrix(d.cameras[i].alpha_rad);
    for (size_t s = 0; s < estimated_cameras.size(); ++s)
      if (estimated_cameras[s] == static_cast<int>(i)) c.alpha_slot = static_cast<int>(s);
    rows.push_back(std::move(c));
  }
  return rows;
}

int RowCount(const std::vector<CameraRows>& rows) {
  int n = 0;
  for (const CameraRows& c : rows) n += static_cast<int>(c.S.rows());
  return n;
}

bool IncrementCost::Evaluate(double const* const* p, double* residuals, double** jacobians) const {
  const Vector4d q = QuatOf(p[0]);
  const Matrix3d C = so3::QuatToMatrix(q);
  Eigen::Map<Vector3d> residuals_map(residuals);
  residuals_map = Lt_ * IncrementResidual(A_imu_, A_avu_, C);
  if (jacobians && jacobians[0]) {
    const Matrix34 J = Lt_ * IncrementResidualJacobian(A_imu_, A_avu_, C) * TangentFromAmbient(q);
    StoreRowMajor(J, jacobians[0]);
  }
  return true;
}

StarCost::StarCost(const Matrix3d& C_vf_to_gcrs, std::vector<CameraRows> rows, int estimated_cameras)
    : C_star_(C_vf_to_gcrs), rows_(std::move(rows)), n_alpha_(3 * estimated_cameras) {
  set_num_residuals(RowCount(rows_));
  mutable_parameter_block_sizes()->push_back(4);
  mutable_parameter_block_sizes()->push_back(4);
  if (n_alpha_ > 0) mutable_parameter_block_sizes()->push_back(n_alpha_);
}

bool StarCost::Evaluate(double const* const* p, double* residuals, double** jacobians) const {
  const Vector4d qx = QuatOf(p[0]), qc = QuatOf(p[1]);
  const StarFactorJacobians f = StarFactor(so3::QuatToMatrix(qx), so3::QuatToMatrix(qc), C_star_);
  const int n = num_residuals();
  Eigen::Map<VectorXd> r(residuals, n);
  MatrixXd JX(n, 3), JC(n, 3), JA = MatrixXd::Zero(n, std::max(n_alpha_, 1));
  int row = 0;
  for (const CameraRows& c : rows_) {
    const int k = static_cast<int>(c.S.rows());
    Vector3d u = f.r;
    if (c.alpha_slot >= 0) {
      const Vector3d dalpha = Eigen::Map<const Vector3d>(p[2] + 3 * c.alpha_slot);
      u += c.C_cf_to_vf * dalpha;
      JA.block(row, 3 * c.alpha_slot, k, 3) = c.S * c.C_cf_to_vf;
    }
    r.segment(row, k) = c.S * u - c.o;
    JX.middleRows(row, k) = c.S * f.d_X;
    JC.middleRows(row, k) = c.S * f.d_C;
    row += k;
  }
  if (jacobians) {
    if (jacobians[0]) StoreRowMajorX(JX * TangentFromAmbient(qx), jacobians[0]);
    if (jacobians[1]) StoreRowMajorX(JC * TangentFromAmbient(qc), jacobians[1]);
    if (n_alpha_ > 0 && jacobians[2]) StoreRowMajorX(JA, jacobians[2]);
  }
  return true;
}

GyroCost::GyroCost(const Matrix3d& A_imu, const Matrix3d& whitening, const MatrixXd& S_active,
                   std::vector<int> active)
    : A_imu_(A_imu), Lt_(whitening), S_active_(S_active), active_(std::move(active)) {
  set_num_residuals(3);
  mutable_parameter_block_sizes()->push_back(4);
  mutable_parameter_block_sizes()->push_back(4);
  if (!active_.empty()) mutable_parameter_block_sizes()->push_back(static_cast<int>(active_.size()));
}

bool GyroCost::Evaluate(double const* const* p, double* residuals, double** jacobians) const {
  const Vector4d qa = QuatOf(p[0]), qb = QuatOf(p[1]);
  Eigen::Matrix<double, 12, 1> m = Eigen::Matrix<double, 12, 1>::Zero();
  Eigen::Matrix<double, 3, 12> S = Eigen::Matrix<double, 3, 12>::Zero();
  for (size_t i = 0; i < active_.size(); ++i) {
    m[active_[i]] = p[2][i];
    S.col(active_[i]) = S_active_.col(static_cast<Eigen::Index>(i));
  }
  const GyroFactorJacobians f = GyroFactor(so3::QuatToMatrix(qa), so3::QuatToMatrix(qb), A_imu_, S, m);
  Eigen::Map<Vector3d> residuals_map(residuals);
  residuals_map = Lt_ * f.r;
  if (jacobians) {
    if (jacobians[0]) StoreRowMajor(Matrix34(Lt_ * f.d_Xa * TangentFromAmbient(qa)), jacobians[0]);
    if (jacobians[1]) StoreRowMajor(Matrix34(Lt_ * f.d_Xb * TangentFromAmbient(qb)), jacobians[1]);
    if (!active_.empty() && jacobians[2]) StoreRowMajorX(MatrixXd(-Lt_ * S_active_), jacobians[2]);
  }
  return true;
}

PriorCost::PriorCost(MatrixXd whitening) : L_(std::move(whitening)) {
  set_num_residuals(static_cast<int>(L_.rows()));
  mutable_parameter_block_sizes()->push_back(static_cast<int>(L_.cols()));
}

bool PriorCost::Evaluate(double const* const* p, double* residuals, double** jacobians) const {
  Eigen::Map<VectorXd>(residuals, L_.rows()) = L_ * Eigen::Map<const VectorXd>(p[0], L_.cols());
  if (jacobians && jacobians[0]) StoreRowMajorX(L_, jacobians[0]);
  return true;
}

}  // namespace internal

}  // namespace astrocal
