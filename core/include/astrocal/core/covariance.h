// The small operations on 3×3 covariances that every layer needs, written once (issue 13): σ from a
// covariance's diagonal, the symmetric part, and P_θ → P_β of SPEC §8.
#pragma once

#include <Eigen/Dense>

#include "astrocal/core/so3.h"

namespace astrocal {

using Eigen::Matrix3d;
using Eigen::Vector3d;

// σ per axis: the square roots of P's diagonal, a negative round-off clamped to 0.
inline Vector3d SigmaOf(const Matrix3d& P) {
  return P.diagonal().cwiseMax(0.0).cwiseSqrt();
}

// ½(P + Pᵀ), the symmetric part of a covariance whose products leave a round-off asymmetry. A new matrix,
// so `P = Symmetrized(P)` is safe (Eigen evaluates `P = 0.5 * (P + P.transpose())` in place, with P's
// lower half already overwritten when it reads the upper one).
inline Matrix3d Symmetrized(const Matrix3d& P) {
  return 0.5 * (P + P.transpose());
}

// P_β = J(β)⁻¹ P_θ J(β)⁻ᵀ, θ_clb = J(β) δβ (§8): a covariance of the left rotation error θ_clb (MF) carried
// to the Euler angles β.
inline Matrix3d ThetaToBetaCovariance(const Vector3d& beta_rad, const Matrix3d& P_theta_rad2) {
  const Matrix3d J_inv = so3::EulerJacobian(beta_rad).inverse();
  const Matrix3d P = J_inv * P_theta_rad2 * J_inv.transpose();
  return Symmetrized(P);
}

}  // namespace astrocal
