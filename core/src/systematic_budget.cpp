// SPEC §13: the total covariance of the estimators that difference epochs (paper, weighted, robust), the
// first-order error of their normal equations (estimators.h).
#include <Eigen/Dense>
#include <span>
#include <vector>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/gyro.h"
#include "astrocal/core/increment.h"
#include "astrocal/core/session_data.h"
#include "astrocal/core/star_attitude.h"

namespace astrocal {

CovarianceBudget IncrementEstimatorBudget(const SessionView& view, const Matrix3d& C,
                                          std::span<const Matrix3d> weights) {
  CovarianceBudget out;
  const auto inc = view.increments;
  const size_t N = inc.size();
  std::vector<Matrix3d> B(N);  // H_nᵀ W_n
  Matrix3d A = Matrix3d::Zero();
  for (size_t n = 0; n < N; ++n) {
    const Matrix3d H = IncrementResidualJacobian(inc[n].A_imu, inc[n].A_avu, C);
    B[n] = weights.empty() ? Matrix3d(H.transpose()) : Matrix3d(H.transpose() * weights[n]);
    A += B[n] * H;
  }
  const Matrix3d Ainv = A.inverse();
  // White: R_nn = C P_εavu,white Cᵀ + E_white; neighbours sharing epoch b: R_n,n+1 = −C P_white,b A_avu,n+1
  // Cᵀ.
  Matrix3d V = Matrix3d::Zero();
  for (size_t n = 0; n < N; ++n) {
    const EpochAttitude& a = view.epochs[static_cast<size_t>(inc[n].from_epoch)];
    const EpochAttitude& b = view.epochs[static_cast<size_t>(inc[n].to_epoch)];
    const Matrix3d P_eps = StarIncrementCovariance(inc[n].A_avu, a.P_avu_white_rad2, b.P_avu_white_rad2);
    V += B[n] * (C * P_eps * C.transpose() + inc[n].E_white_rad2) * B[n].transpose();
    if (n + 1 < N && inc[n + 1].from_epoch == inc[n].to_epoch) {
      const Matrix3d R = -C * b.P_avu_white_rad2 * inc[n + 1].A_avu * C.transpose();
      const Matrix3d cross = B[n] * R * B[n + 1].transpose();
      V += cross + cross.transpose();
    }
  }
  out.white = Ainv * V * Ainv.transpose();
  // Cameras: ∂f_n/∂δα_i = C (D_b,i − A_avu,nᵀ D_a,i).
  const DeviceDescription& d = *view.device;
  for (size_t i = 0; i < d.cameras.size(); ++i) {
    if (d.cameras[i].P_alpha_rad2.trace() <= 0.0) continue;
    Matrix3d g = Matrix3d::Zero();
    for (size_t n = 0; n < N; ++n) {
      const EpochAttitude& a = view.epochs[static_cast<size_t>(inc[n].from_epoch)];
      const EpochAttitude& b = view.epochs[static_cast<size_t>(inc[n].to_epoch)];
      if (a.D_camera.size() <= i || b.D_camera.size() <= i) continue;
      g += B[n] * C * (b.D_camera[i] - inc[n].A_avu.transpose() * a.D_camera[i]);
    }
    const Matrix3d G = Ainv * g;
    out.camera += G * d.cameras[i].P_alpha_rad2 * G.transpose();
  }
  // Gyro constants: ∂f_n/∂m = −S_n.
  Eigen::Matrix<double, 3, 12> g = Eigen::Matrix<double, 3, 12>::Zero();
  for (size_t n = 0; n < N; ++n) g -= B[n] * inc[n].S_imu;
  const Eigen::Matrix<double, 3, 12> G = Ainv * g;
  out.gyro = G * GyroConstantsVariance(d.imu).asDiagonal() * G.transpose();
  out.white = Symmetrized(out.white);
  out.camera = Symmetrized(out.camera);
  out.gyro = Symmetrized(out.gyro);
  return out;
}

void AddPaperSystematics(const SessionView& view, BetaEstimate& est) {
  const CovarianceBudget budget = IncrementEstimatorBudget(view, est.C_vf_to_mf, {});
  est.P_beta_camera_rad2 = ThetaToBetaCovariance(est.beta_rad, budget.camera);
  est.P_beta_gyro_rad2 = ThetaToBetaCovariance(est.beta_rad, budget.gyro);
  est.P_beta_total_rad2 = est.P_beta_rad2 + est.P_beta_camera_rad2 + est.P_beta_gyro_rad2;
}

}  // namespace astrocal
