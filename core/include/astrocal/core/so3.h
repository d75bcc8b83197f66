// SO(3) helpers and the conventions of SPEC §1, stated once here and pinned by tests/core/so3_test.cpp.
//
//  * C_x1_to_x2 maps coordinates from frame X1 to frame X2: r_x2 = C_x1_to_x2 * r_x1 (SPEC writes C_X1^X2).
//  * Skew([a]) b = a × b; Vee(Skew(a)) = a = [S32, S13, S21].
//  * Exp(theta) is the rotation by |theta| about theta/|theta| (Rodrigues); Log is its inverse with
//    |result| in [0, π].
//  * Quaternions are Hamilton, stored [q0, q1, q2, q3] with q0 scalar (Eigen::Vector4d, NOT
//  Eigen::Quaterniond,
//    whose storage order differs); the quaternion of Exp(theta) is [cos(|θ|/2), sin(|θ|/2) θ/|θ|], and
//    QuatToMatrix(q ∘ p) = QuatToMatrix(q) * QuatToMatrix(p).
//  * Error conventions [SPEC §1 choice]: star attitude Ĉ = C·Exp(θ_avu) (right, VF); increments Â = A·Exp(ε)
//    (right, frame at the later instant); calibration Ĉ_vf_to_mf = Exp(θ_clb)·C_vf_to_mf (left, MF).
//  * β = [ψ, ϑ, γ] (yaw, pitch, roll): C_vf_to_mf(β) = Rz(ψ)·Rx(ϑ)·Ry(γ) with active elementary rotations.
#pragma once

#include <Eigen/Dense>
#include <cmath>

namespace astrocal::so3 {

using Eigen::Matrix3d;
using Eigen::Matrix4d;
using Eigen::Vector3d;
using Eigen::Vector4d;

constexpr double kPi = 3.14159265358979323846;
constexpr double kDegToRad = kPi / 180.0;
constexpr double kRadToDeg = 180.0 / kPi;
constexpr double kArcsecToRad = kPi / (180.0 * 3600.0);
constexpr double kRadToArcsec = 1.0 / kArcsecToRad;

Matrix3d Skew(const Vector3d& a);
Vector3d Vee(const Matrix3d& skew);

// Rodrigues' formula; uses the Taylor series below |θ| = 1e-4 rad so that tiny rotations keep full precision.
Matrix3d Exp(const Vector3d& theta_rad);
// Inverse of Exp, robust near 0 (series) and near π (axis from the symmetric part). Input must be a rotation.
Vector3d Log(const Matrix3d& C);

// Rotation angle in [0, π] of C, computed without arccos loss near 0 (atan2 of |vee| against the trace).
double RotationAngle(const Matrix3d& C);
// Angle between two rotations, |Log(Aᵀ B)| (DESIGN habit 7: compare rotations by angle).
double AngleBetween(const Matrix3d& A, const Matrix3d& B);

// Axis e and angle φ of a rotation (SPEC §6); the axis is the eigenvector for eigenvalue 1 with the
// direction that makes φ ∈ [0, π]. For φ = 0 the axis is undefined and [0, 0, 1] is returned.
struct AxisAngle {
  Vector3d axis;
  double angle_rad;
};
AxisAngle ToAxisAngle(const Matrix3d& C);

// Hamilton quaternions [q0, q1, q2, q3].
Vector4d MatrixToQuat(const Matrix3d& C);  // q0 ≥ 0

// The small quaternion functions are inline: the gyro integrator calls them per sample.
inline Vector4d QuatMultiply(const Vector4d& q, const Vector4d& p) {
  return {q[0] * p[0] - q[1] * p[1] - q[2] * p[2] - q[3] * p[3],
          q[0] * p[1] + q[1] * p[0] + q[2] * p[3] - q[3] * p[2],
          q[0] * p[2] - q[1] * p[3] + q[2] * p[0] + q[3] * p[1],
          q[0] * p[3] + q[1] * p[2] - q[2] * p[1] + q[3] * p[0]};
}

inline Vector4d QuatConjugate(const Vector4d& q) {
  return {q[0], -q[1], -q[2], -q[3]};
}

// Left product matrix: p ∘ q = QuatLeftMatrix(p) · q (Hamilton, [q0, q1, q2, q3], q0 scalar).
Matrix4d QuatLeftMatrix(const Vector4d& p);
// Right product matrix: p ∘ q = QuatRightMatrix(q) · p (Hamilton, [q0, q1, q2, q3], q0 scalar).
Matrix4d QuatRightMatrix(const Vector4d& q);

// cos(|θ|/2) and sin(|θ|/2)/|θ| from |θ|², the two numbers of QuatExp. Below |θ| = 1e-2 rad a series to
// the |θ|⁶ term (multiplications only; the first term left out is below 1e-19), trigonometry above.
inline void HalfAngleCoefficients(double angle2, double& cos_half, double& sin_half_over_angle) {
  if (angle2 < 1e-4) [[likely]] {
    cos_half = 1.0 + angle2 * (-1.0 / 8.0 + angle2 * (1.0 / 384.0 - angle2 * (1.0 / 46080.0)));
    sin_half_over_angle = 0.5 + angle2 * (-1.0 / 48.0 + angle2 * (1.0 / 3840.0 - angle2 * (1.0 / 645120.0)));
  } else {
    const double x = std::sqrt(angle2);
    cos_half = std::cos(0.5 * x);
    sin_half_over_angle = std::sin(0.5 * x) / x;
  }
}

inline Vector4d QuatExp(const Vector3d& theta_rad) {
  double c, s;
  HalfAngleCoefficients(theta_rad.squaredNorm(), c, s);
  return {c, s * theta_rad.x(), s * theta_rad.y(), s * theta_rad.z()};
}

inline Matrix3d QuatToMatrix(const Vector4d& q) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  Matrix3d C;
  C << 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),  //
      2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),   //
      2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y);
  return C;
}

// Elementary active rotations of SPEC §1.
Matrix3d Rx(double angle_rad);
Matrix3d Ry(double angle_rad);
Matrix3d Rz(double angle_rad);

// C_vf_to_mf(β) = Rz(ψ)·Rx(ϑ)·Ry(γ) (SPEC §1).
Matrix3d EulerToMatrix(const Vector3d& beta_rad);
// Inverse of EulerToMatrix with ϑ ∈ [−π/2, π/2]; ψ, γ ∈ (−π, π].
Vector3d MatrixToEuler(const Matrix3d& C);
// J(β) of SPEC §8: θ_clb = J(β)·δβ for C(β + δβ) ≈ Exp(θ_clb)·C(β); columns [e_z, Rz(ψ)e_x, Rz(ψ)Rx(ϑ)e_y].
Matrix3d EulerJacobian(const Vector3d& beta_rad);

// ENU angles of VF [SPEC §1 choice]: C_vf_to_enu = Rz(−heading)·Rx(pitch)·Ry(roll).
Matrix3d EnuAnglesToMatrix(const Vector3d& heading_pitch_roll_rad);

// Inverse of EnuAnglesToMatrix: [heading, pitch, roll] with pitch ∈ [−π/2, π/2].
Vector3d MatrixToEnuAngles(const Matrix3d& C_vf_to_enu);

// Projects a nearly orthonormal matrix to the nearest rotation (SVD).
Matrix3d Orthonormalize(const Matrix3d& C);

// Inverse of the left Jacobian of SO(3): Log(Exp(v)·Exp(φ)) ≈ φ + J_l(φ)⁻¹ v for small v.
// J_l⁻¹(φ) = I − ½[φ×] + (1/|φ|² − (1 + cos|φ|)/(2|φ| sin|φ|))·[φ×]².
Matrix3d LeftJacobianInverse(const Vector3d& phi_rad);

}  // namespace astrocal::so3
