// Pins every convention of SPEC §1 with hand-worked numbers.
#include "astrocal/core/so3.h"

#include <gtest/gtest.h>

#include <cmath>

namespace astrocal::so3 {
namespace {

constexpr double kTight = 1e-14;

TEST(So3, SkewIsCrossProductAndVeeInvertsIt) {
  const Vector3d a(1, 2, 3), b(-4, 5, 0.5);
  EXPECT_LT((Skew(a) * b - a.cross(b)).norm(), kTight);
  Matrix3d expected;
  expected << 0, -3, 2, 3, 0, -1, -2, 1, 0;
  EXPECT_EQ(Skew(a), expected);
  EXPECT_EQ(Vee(Skew(a)), a);
}

TEST(So3, ExpOfQuarterTurnAboutZIsRz) {
  // Rotation by +90° about z takes x to y (active, right-handed).
  const Matrix3d R = Exp(Vector3d(0, 0, kPi / 2));
  EXPECT_LT((R * Vector3d::UnitX() - Vector3d::UnitY()).norm(), kTight);
  EXPECT_LT((R - Rz(kPi / 2)).norm(), kTight);
}

TEST(So3, ElementaryRotationsByHand) {
  const double c = std::cos(0.3), s = std::sin(0.3);
  Matrix3d rx, ry, rz;
  rx << 1, 0, 0, 0, c, -s, 0, s, c;
  ry << c, 0, s, 0, 1, 0, -s, 0, c;
  rz << c, -s, 0, s, c, 0, 0, 0, 1;
  EXPECT_LT((Rx(0.3) - rx).norm(), kTight);
  EXPECT_LT((Ry(0.3) - ry).norm(), kTight);
  EXPECT_LT((Rz(0.3) - rz).norm(), kTight);
  EXPECT_LT((Exp(Vector3d(0.3, 0, 0)) - rx).norm(), kTight);
  EXPECT_LT((Exp(Vector3d(0, 0.3, 0)) - ry).norm(), kTight);
}

TEST(So3, LogInvertsExpNearZeroMiddleAndPi) {
  for (double angle : {0.0, 1e-12, 1e-7, 1e-4, 0.3, 2.0, kPi - 1e-3, kPi - 1e-7, kPi}) {
    const Vector3d axis = Vector3d(0.3, -0.5, 0.8).normalized();
    const Vector3d theta = angle * axis;
    const Vector3d back = Log(Exp(theta));
    if (angle < kPi - 1e-9) {
      EXPECT_LT((back - theta).norm(), 1e-12 * std::max(1.0, angle) + (angle > 3 ? 1e-8 : 0)) << angle;
    } else {
      // At exactly π the axis sign is not determined; the rotation is.
      EXPECT_NEAR(back.norm(), kPi, 1e-9);
      EXPECT_LT((Exp(back) - Exp(theta)).norm(), 1e-9);
    }
  }
  // Tiny angles keep full relative precision.
  const Vector3d tiny(1e-10, -2e-10, 3e-10);
  EXPECT_LT((Log(Exp(tiny)) - tiny).norm(), 1e-24);
}

TEST(So3, AxisAngleOfKnownRotation) {
  const AxisAngle aa = ToAxisAngle(Rx(0.7));
  EXPECT_NEAR(aa.angle_rad, 0.7, kTight);
  EXPECT_LT((aa.axis - Vector3d::UnitX()).norm(), kTight);
  const AxisAngle neg = ToAxisAngle(Ry(-0.2));
  EXPECT_NEAR(neg.angle_rad, 0.2, kTight);
  EXPECT_LT((neg.axis + Vector3d::UnitY()).norm(), kTight);
}

TEST(So3, QuaternionConventionIsHamiltonScalarFirst) {
  // Quaternion of a quarter turn about z: [cos 45°, 0, 0, sin 45°].
  const Vector4d q = QuatExp(Vector3d(0, 0, kPi / 2));
  EXPECT_NEAR(q[0], std::sqrt(0.5), kTight);
  EXPECT_NEAR(q[3], std::sqrt(0.5), kTight);
  EXPECT_NEAR(q[1], 0.0, kTight);
  // Hamilton: i ∘ j = k.
  const Vector4d i(0, 1, 0, 0), j(0, 0, 1, 0);
  EXPECT_EQ(QuatMultiply(i, j), Vector4d(0, 0, 0, 1));
  // The matrix of q ∘ p is the product of the matrices.
  const Vector4d a = QuatExp(Vector3d(0.2, -0.4, 0.1)), b = QuatExp(Vector3d(-1.0, 0.3, 0.7));
  EXPECT_LT((QuatToMatrix(QuatMultiply(a, b)) - QuatToMatrix(a) * QuatToMatrix(b)).norm(), kTight);
  EXPECT_LT((QuatToMatrix(a) - Exp(Vector3d(0.2, -0.4, 0.1))).norm(), kTight);
  EXPECT_LT((QuatToMatrix(QuatConjugate(a)) - QuatToMatrix(a).transpose()).norm(), kTight);
  // Round trip through the matrix, up to sign.
  for (const Vector3d& theta : {Vector3d(0.1, 0.2, 0.3), Vector3d(3.0, 0.0, 0.1), Vector3d(0, 0, 3.1)}) {
    const Vector4d q1 = QuatExp(theta);
    const Vector4d q2 = MatrixToQuat(QuatToMatrix(q1));
    EXPECT_LT(std::min((q1 - q2).norm(), (q1 + q2).norm()), 1e-13);
  }
}

TEST(So3, QuaternionProductMatricesAreTheProduct) {
  // p ∘ q = L(p) q = R(q) p, for any p, q (Hamilton, scalar first).
  const Vector4d p = Vector4d(0.3, -0.5, 0.7, 0.2).normalized(),
                 q = Vector4d(-0.1, 0.4, 0.25, -0.9).normalized();
  const Vector4d product = so3::QuatMultiply(p, q);
  EXPECT_LT((so3::QuatLeftMatrix(p) * q - product).norm(), 1e-15);
  EXPECT_LT((so3::QuatRightMatrix(q) * p - product).norm(), 1e-15);
  // By hand: i ∘ j = k.
  EXPECT_LT((so3::QuatLeftMatrix(Vector4d(0, 1, 0, 0)) * Vector4d(0, 0, 1, 0) - Vector4d(0, 0, 0, 1)).norm(),
            1e-15);
}

TEST(So3, QuatExpSeriesMatchesTrigonometry) {
  for (double a : {1e-3, 5e-3, 9.9e-3, 1.01e-2}) {
    const Vector3d theta = a * Vector3d(0.6, 0.0, 0.8);
    const Vector4d q = QuatExp(theta);
    EXPECT_NEAR(q[0], std::cos(a / 2), 2e-16);
    EXPECT_NEAR(q[1], 0.6 * std::sin(a / 2), 1e-18);
  }
}

TEST(So3, BetaConventionByHand) {
  // β = (ψ, ϑ, γ) = (90°, 0, 0): C_vf_to_mf = Rz(90°), VF x is MF y.
  EXPECT_LT((EulerToMatrix(Vector3d(kPi / 2, 0, 0)) * Vector3d::UnitX() - Vector3d::UnitY()).norm(), kTight);
  // (0, 90°, 0): VF y is MF z. (0, 0, 90°): VF z is MF x.
  EXPECT_LT((EulerToMatrix(Vector3d(0, kPi / 2, 0)) * Vector3d::UnitY() - Vector3d::UnitZ()).norm(), kTight);
  EXPECT_LT((EulerToMatrix(Vector3d(0, 0, kPi / 2)) * Vector3d::UnitZ() - Vector3d::UnitX()).norm(), kTight);
  // Order: Rz(ψ)·Rx(ϑ)·Ry(γ), hand-multiplied for (30°, 20°, 10°).
  const double cz = std::cos(kPi / 6), sz = std::sin(kPi / 6), cx = std::cos(kPi / 9), sx = std::sin(kPi / 9),
               cy = std::cos(kPi / 18), sy = std::sin(kPi / 18);
  Matrix3d expected;
  expected << cz * cy - sz * sx * sy, -sz * cx, cz * sy + sz * sx * cy,  //
      sz * cy + cz * sx * sy, cz * cx, sz * sy - cz * sx * cy,           //
      -cx * sy, sx, cx * cy;
  EXPECT_LT((EulerToMatrix(Vector3d(kPi / 6, kPi / 9, kPi / 18)) - expected).norm(), kTight);
}

TEST(So3, EulerRoundTrip) {
  for (const Vector3d& b : {Vector3d(0.5, -0.2, 0.4), Vector3d(-3.0, 1.2, 2.9), Vector3d(0.0, -1.5, -0.1)}) {
    EXPECT_LT((MatrixToEuler(EulerToMatrix(b)) - b).norm(), 1e-13);
  }
}

TEST(So3, EulerJacobianMatchesNumericalLeftPerturbation) {
  const Vector3d beta(0.55, -0.12, 0.21);
  const Matrix3d J = EulerJacobian(beta);
  const double h = 1e-7;
  for (int i = 0; i < 3; ++i) {
    Vector3d bp = beta, bm = beta;
    bp[i] += h;
    bm[i] -= h;
    // θ_clb with C(β + δ) = Exp(θ) C(β): central difference of Log(C(β±h) C(β)ᵀ).
    const Vector3d col = (Log(EulerToMatrix(bp) * EulerToMatrix(beta).transpose()) -
                          Log(EulerToMatrix(bm) * EulerToMatrix(beta).transpose())) /
                         (2 * h);
    EXPECT_LT((col - J.col(i)).norm(), 1e-8) << i;
  }
}

TEST(So3, EnuConventionByHand) {
  // Heading 90°: VF y (forward) points East; pitch 90° from level: VF y points Up.
  const Matrix3d east = EnuAnglesToMatrix(Vector3d(kPi / 2, 0, 0));
  EXPECT_LT((east * Vector3d::UnitY() - Vector3d::UnitX()).norm(), kTight);
  const Matrix3d up = EnuAnglesToMatrix(Vector3d(0, kPi / 2, 0));
  EXPECT_LT((up * Vector3d::UnitY() - Vector3d::UnitZ()).norm(), kTight);
  const Vector3d hpr(1.0, 0.3, -0.2);
  EXPECT_LT((MatrixToEnuAngles(EnuAnglesToMatrix(hpr)) - hpr).norm(), 1e-13);
}

TEST(So3, OrthonormalizeGivesNearestRotation) {
  Matrix3d C = Rz(0.4) * Rx(0.1);
  C(0, 1) += 1e-6;
  const Matrix3d R = Orthonormalize(C);
  EXPECT_LT((R.transpose() * R - Matrix3d::Identity()).norm(), 1e-14);
  EXPECT_NEAR(R.determinant(), 1.0, 1e-14);
  EXPECT_LT(AngleBetween(R, Rz(0.4) * Rx(0.1)), 1e-6);
}

}  // namespace
}  // namespace astrocal::so3
