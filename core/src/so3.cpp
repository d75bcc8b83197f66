// SPEC §1 conventions; see so3.h.
#include "astrocal/core/so3.h"

#include <Eigen/SVD>
#include <algorithm>
#include <cmath>

namespace astrocal::so3 {

Matrix3d Skew(const Vector3d& a) {
  Matrix3d s;
  s << 0.0, -a.z(), a.y(),  //
      a.z(), 0.0, -a.x(),   //
      -a.y(), a.x(), 0.0;
  return s;
}

Vector3d Vee(const Matrix3d& s) {
  return {s(2, 1), s(0, 2), s(1, 0)};
}

Matrix3d Exp(const Vector3d& theta_rad) {
  const double angle2 = theta_rad.squaredNorm();
  const Matrix3d K = Skew(theta_rad);
  double a, b;  // sin(φ)/φ and (1 − cos φ)/φ²
  if (angle2 < 1e-8) {
    a = 1.0 - angle2 / 6.0 + angle2 * angle2 / 120.0;
    b = 0.5 - angle2 / 24.0 + angle2 * angle2 / 720.0;
  } else {
    const double angle = std::sqrt(angle2);
    a = std::sin(angle) / angle;
    b = (1.0 - std::cos(angle)) / angle2;
  }
  return Matrix3d::Identity() + a * K + b * K * K;
}

double RotationAngle(const Matrix3d& C) {
  const double sin_part = 0.5 * Vee(C - C.transpose()).norm();
  const double cos_part = 0.5 * (C.trace() - 1.0);
  return std::atan2(sin_part, cos_part);
}

Vector3d Log(const Matrix3d& C) {
  const Vector3d v = 0.5 * Vee(C - C.transpose());  // sin φ · e
  const double sin_angle = v.norm();
  const double cos_angle = std::clamp(0.5 * (C.trace() - 1.0), -1.0, 1.0);
  const double angle = std::atan2(sin_angle, cos_angle);
  if (angle < 1e-4) {
    // φ/sin φ = 1 + φ²/6 + 7φ⁴/360
    const double a2 = angle * angle;
    return v * (1.0 + a2 / 6.0 + 7.0 * a2 * a2 / 360.0);
  }
  if (cos_angle > -0.9) return v * (angle / sin_angle);
  // Near π: e eᵀ = (sym(C) − cos φ I)/(1 − cos φ); take the best-conditioned column.
  const Matrix3d eet = (0.5 * (C + C.transpose()) - cos_angle * Matrix3d::Identity()) / (1.0 - cos_angle);
  int col = 0;
  eet.diagonal().maxCoeff(&col);
  Vector3d e = eet.col(col) / std::sqrt(std::max(eet(col, col), 1e-300));
  e.normalize();
  if (e.dot(v) < 0.0) e = -e;
  return angle * e;
}

double AngleBetween(const Matrix3d& A, const Matrix3d& B) {
  return RotationAngle(A.transpose() * B);
}

AxisAngle ToAxisAngle(const Matrix3d& C) {
  const Vector3d theta = Log(C);
  const double angle = theta.norm();
  if (angle == 0.0) return {Vector3d::UnitZ(), 0.0};
  return {theta / angle, angle};
}

Vector4d MatrixToQuat(const Matrix3d& C) {
  // Shepperd: pick the largest of 4q0², 4q1², 4q2², 4q3² for the division.
  const double tr = C.trace();
  Vector4d q;
  const double d[4] = {tr, C(0, 0), C(1, 1), C(2, 2)};
  const int i = static_cast<int>(std::max_element(d, d + 4) - d);
  if (i == 0) {
    const double s = 2.0 * std::sqrt(1.0 + tr);
    q << 0.25 * s, (C(2, 1) - C(1, 2)) / s, (C(0, 2) - C(2, 0)) / s, (C(1, 0) - C(0, 1)) / s;
  } else if (i == 1) {
    const double s = 2.0 * std::sqrt(1.0 + C(0, 0) - C(1, 1) - C(2, 2));
    q << (C(2, 1) - C(1, 2)) / s, 0.25 * s, (C(0, 1) + C(1, 0)) / s, (C(0, 2) + C(2, 0)) / s;
  } else if (i == 2) {
    const double s = 2.0 * std::sqrt(1.0 - C(0, 0) + C(1, 1) - C(2, 2));
    q << (C(0, 2) - C(2, 0)) / s, (C(0, 1) + C(1, 0)) / s, 0.25 * s, (C(1, 2) + C(2, 1)) / s;
  } else {
    const double s = 2.0 * std::sqrt(1.0 - C(0, 0) - C(1, 1) + C(2, 2));
    q << (C(1, 0) - C(0, 1)) / s, (C(0, 2) + C(2, 0)) / s, (C(1, 2) + C(2, 1)) / s, 0.25 * s;
  }
  if (q[0] < 0.0) q = -q;
  return q.normalized();
}

Matrix4d QuatLeftMatrix(const Vector4d& p) {
  Matrix4d L;
  L << p[0], -p[1], -p[2], -p[3],  //
      p[1], p[0], -p[3], p[2],     //
      p[2], p[3], p[0], -p[1],     //
      p[3], -p[2], p[1], p[0];
  return L;
}

Matrix4d QuatRightMatrix(const Vector4d& q) {
  Matrix4d R;
  R << q[0], -q[1], -q[2], -q[3],  //
      q[1], q[0], q[3], -q[2],     //
      q[2], -q[3], q[0], q[1],     //
      q[3], q[2], -q[1], q[0];
  return R;
}

Matrix3d Rx(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Matrix3d R;
  R << 1, 0, 0, 0, c, -s, 0, s, c;
  return R;
}

Matrix3d Ry(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Matrix3d R;
  R << c, 0, s, 0, 1, 0, -s, 0, c;
  return R;
}

Matrix3d Rz(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Matrix3d R;
  R << c, -s, 0, s, c, 0, 0, 0, 1;
  return R;
}

Matrix3d EulerToMatrix(const Vector3d& beta_rad) {
  return Rz(beta_rad[0]) * Rx(beta_rad[1]) * Ry(beta_rad[2]);
}

Vector3d MatrixToEuler(const Matrix3d& C) {
  // C = Rz(ψ)Rx(ϑ)Ry(γ):  C21 = sin ϑ;  C01 = −sin ψ cos ϑ, C11 = cos ψ cos ϑ;  C20 = −cos ϑ sin γ, C22 = cos
  // ϑ cos γ.
  const double pitch = std::asin(std::clamp(C(2, 1), -1.0, 1.0));
  const double yaw = std::atan2(-C(0, 1), C(1, 1));
  const double roll = std::atan2(-C(2, 0), C(2, 2));
  return {yaw, pitch, roll};
}

Matrix3d EulerJacobian(const Vector3d& beta_rad) {
  Matrix3d J;
  const Matrix3d Rzp = Rz(beta_rad[0]);
  J.col(0) = Vector3d::UnitZ();
  J.col(1) = Rzp * Vector3d::UnitX();
  J.col(2) = Rzp * Rx(beta_rad[1]) * Vector3d::UnitY();
  return J;
}

Matrix3d EnuAnglesToMatrix(const Vector3d& hpr_rad) {
  return Rz(-hpr_rad[0]) * Rx(hpr_rad[1]) * Ry(hpr_rad[2]);
}

Vector3d MatrixToEnuAngles(const Matrix3d& C) {
  const Vector3d e = MatrixToEuler(C);  // C = Rz(ψ)Rx(ϑ)Ry(γ) with ψ = −heading
  return {-e[0], e[1], e[2]};
}

Matrix3d Orthonormalize(const Matrix3d& C) {
  Eigen::JacobiSVD<Matrix3d> svd(C, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Matrix3d D = Matrix3d::Identity();
  D(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0;
  return svd.matrixU() * D * svd.matrixV().transpose();
}

Matrix3d LeftJacobianInverse(const Vector3d& phi) {
  const double a2 = phi.squaredNorm();
  const Matrix3d K = Skew(phi);
  double c;
  if (a2 < 1e-6) {
    c = 1.0 / 12.0 + a2 / 720.0;  // series of the coefficient near 0
  } else {
    const double a = std::sqrt(a2);
    c = 1.0 / a2 - (1.0 + std::cos(a)) / (2.0 * a * std::sin(a));
  }
  return Matrix3d::Identity() - 0.5 * K + c * K * K;
}

}  // namespace astrocal::so3
