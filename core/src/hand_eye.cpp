// SPEC §7.4: the closed-form hand-eye rotation, the start of the Ceres estimators (estimators.h).
#include <Eigen/Dense>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <span>

#include "astrocal/core/estimators.h"
#include "astrocal/core/increment.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/status.h"
#include "estimators_internal.h"

namespace astrocal {

Result<Matrix3d> HandEyeRotation(std::span<const Increment> inc) {
  if (inc.size() < 2) return InvalidArgument("the hand-eye start needs at least 2 increments");
  Eigen::MatrixXd M(4 * inc.size(), 4);
  for (size_t n = 0; n < inc.size(); ++n) {
    const Vector4d q_imu = so3::MatrixToQuat(inc[n].A_imu);
    const Vector4d q_avu = so3::MatrixToQuat(inc[n].A_avu);
    const double sigma = std::max(std::hypot(inc[n].sigma_imu_rad, inc[n].sigma_avu_rad), 1e-12);
    // q_imu ∘ q_C − q_C ∘ q_avu = (L(q_imu) − R(q_avu))·q_C.
    M.middleRows<4>(4 * static_cast<Eigen::Index>(n)) =
        (so3::QuatLeftMatrix(q_imu) - so3::QuatRightMatrix(q_avu)) / sigma;
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(M, Eigen::ComputeFullV);
  const Vector4d s = svd.singularValues();
  // One axis only leaves a two-dimensional null space: the two smallest singular values are then alike
  // (both rounding or both noise), while two axes separate them.
  if (!(s[2] > 1e-12 * s[0]) || !(s[2] > 3.0 * s[3]))
    return FailedPrecondition(
        "the increments turn about one axis only: the hand-eye equations do not fix C_VF^MF");
  return so3::QuatToMatrix(Vector4d(svd.matrixV().col(3)).normalized());
}

namespace internal {

Result<Matrix3d> StartRotation(const SessionView& view, const EstimatorOptions& options) {
  if (options.start_C_vf_to_mf) return so3::Orthonormalize(*options.start_C_vf_to_mf);
  return HandEyeRotation(view.increments);
}

}  // namespace internal

}  // namespace astrocal
