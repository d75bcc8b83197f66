// SPEC §6: the information matrix against its closed form, the discrete form with bundles, the missing axis.
#include "astrocal/core/condition.h"

#include <gtest/gtest.h>

#include <random>

#include "astrocal/core/covariance.h"
#include "astrocal/core/so3.h"

namespace astrocal {
namespace {

using so3::kDegToRad;

// An increment about axis_vf by angle, seen by an IMU related by C_vf_to_mf.
Increment MakeIncrement(const Matrix3d& C, const Vector3d& axis_vf, double angle_rad,
                        double sigma_rad = 1e-5) {
  Increment inc;
  inc.A_avu = so3::Exp(axis_vf.normalized() * angle_rad);
  inc.A_imu = C * inc.A_avu * C.transpose();
  const so3::AxisAngle a = so3::ToAxisAngle(inc.A_avu), m = so3::ToAxisAngle(inc.A_imu);
  inc.phi_avu_rad = a.angle_rad;
  inc.phi_imu_rad = m.angle_rad;
  inc.axis_vf = a.axis;
  inc.axis_mf = m.axis;
  inc.sigma_avu_rad = sigma_rad;
  inc.sigma_imu_rad = sigma_rad;
  return inc;
}

const Matrix3d kC = so3::EulerToMatrix(Vector3d(0.5, -0.2, 0.3));

TEST(Condition, InformationMatrixHasTheClosedFormOfSpec6) {
  ConditionTracker tracker;
  Matrix3d expected = Matrix3d::Zero();
  const std::vector<std::pair<Vector3d, double>> turns = {{Vector3d(0, 0, 1), 0.2},
                                                          {Vector3d(1, 0, 0), 0.25},
                                                          {Vector3d(1, 1, 0.2), -0.1},
                                                          {Vector3d(0, 1, 0), 1e-4}};
  for (const auto& [axis, angle] : turns) {
    const Increment inc = MakeIncrement(kC, axis, angle);
    tracker.Add(inc);
    // Σ 2(1 − cos φ)(I − e eᵀ), with e the MF axis.
    expected +=
        2 * (1 - std::cos(inc.phi_imu_rad)) * (Matrix3d::Identity() - inc.axis_mf * inc.axis_mf.transpose());
  }
  const ConditionReport r = tracker.Report();
  EXPECT_LT((r.information_mf - expected).norm(), 1e-15);
  EXPECT_TRUE(r.holds);
  EXPECT_EQ(r.bundles.size(), 3u);
  EXPECT_EQ(r.significant_increments, 3);
}

TEST(Condition, SingleAxisFailsAndNamesTheMissingAxis) {
  ConditionTracker tracker;
  const Vector3d axis_vf = Vector3d(0.1, 0.0, 1.0).normalized();
  for (double angle : {0.2, -0.25, 0.2, 0.22}) tracker.Add(MakeIncrement(kC, axis_vf, angle));
  tracker.Add(MakeIncrement(kC, Vector3d(1, 0, 0), 1e-5));  // Earth rotation–sized, below φ_min
  const ConditionReport r = tracker.Report();
  EXPECT_FALSE(r.holds);
  EXPECT_FALSE(r.discrete_holds);
  EXPECT_FALSE(r.rank_holds);
  ASSERT_EQ(r.bundles.size(), 1u);
  EXPECT_EQ(r.bundles[0].increments, 4);
  // The worst axis is the turn axis, in VF and (through C) in MF.
  EXPECT_LT(AngleBetweenAxes(r.worst_axis_vf, axis_vf), 1e-3);
  EXPECT_LT(AngleBetweenAxes(r.worst_axis_mf, kC * axis_vf), 1e-3);
  EXPECT_NE(r.advice.find("missing axis"), std::string::npos) << r.advice;
  EXPECT_NE(r.advice.find("0.100"), std::string::npos) << r.advice;  // the VF axis, in numbers
}

TEST(Condition, StaticSessionSaysNoRotationYet) {
  ConditionTracker tracker;
  for (int i = 0; i < 20; ++i) tracker.Add(MakeIncrement(kC, Vector3d(0.3, 0.5, 0.8), 7e-5 * 30));
  const ConditionReport r = tracker.Report();
  EXPECT_FALSE(r.holds);
  EXPECT_TRUE(r.bundles.empty());
  EXPECT_NE(r.advice.find("no rotation"), std::string::npos);
}

TEST(Condition, AxesCloserThanDeltaMinAreOneBundle) {
  ConditionTracker tracker;
  tracker.Add(MakeIncrement(kC, Vector3d(0, 0, 1), 0.2));
  tracker.Add(MakeIncrement(kC, Vector3d(std::sin(5 * kDegToRad), 0, std::cos(5 * kDegToRad)), 0.2));
  EXPECT_FALSE(tracker.Report().discrete_holds);
  tracker.Add(MakeIncrement(kC, Vector3d(std::sin(25 * kDegToRad), 0, std::cos(25 * kDegToRad)), -0.2));
  const ConditionReport r = tracker.Report();
  EXPECT_TRUE(r.discrete_holds);
  EXPECT_EQ(r.bundles.size(), 2u);
  EXPECT_GT(r.largest_bundle_separation_rad, 10 * kDegToRad);
}

TEST(Condition, OppositeRotationsAboutOneAxisAreOneBundle) {
  ConditionTracker tracker;
  tracker.Add(MakeIncrement(kC, Vector3d(0, 0, 1), 0.2));
  tracker.Add(MakeIncrement(kC, Vector3d(0, 0, -1), 0.2));
  EXPECT_EQ(tracker.Report().bundles.size(), 1u);
}

TEST(Condition, PredictedSigmaIsTheInverseOfTheWeightedInformation) {
  ConditionTracker tracker;
  Matrix3d info = Matrix3d::Zero();
  for (const auto& [axis, angle, sigma] : std::vector<std::tuple<Vector3d, double, double>>{
           {Vector3d(0, 0, 1), 0.2, 1e-5}, {Vector3d(1, 0, 0), 0.25, 2e-5}, {Vector3d(0, 1, 0), 0.3, 3e-5}}) {
    Increment inc = MakeIncrement(kC, axis, angle, sigma);
    inc.P_eps_avu_rad2 =
        Vector3d(1, 2, 9).asDiagonal() * sigma * sigma;  // boresight worst, as for a star unit
    inc.E_imu_rad2 = 0.1 * sigma * sigma * Matrix3d::Identity();
    tracker.Add(inc);
    const Matrix3d H = inc.A_avu.transpose() - Matrix3d::Identity();
    info += H.transpose() * (inc.P_eps_avu_rad2 + inc.E_imu_rad2).inverse() * H;
  }
  const ConditionReport r = tracker.Report();
  const Vector3d expected = SigmaOf(info.inverse());
  EXPECT_LT((r.predicted_sigma_vf_rad - expected).norm(), 1e-9 * expected.norm());
  // Per angle of β: θ_vf ~ N(0, N_w⁻¹) is θ_clb = C θ_vf in MF; map to δβ through C(β + δβ) = Exp(θ_clb)
  // C(β).
  const Vector3d beta = so3::MatrixToEuler(kC);
  const Vector3d sigma_beta = PredictedBetaSigmaRad(r, beta);
  const Eigen::LLT<Matrix3d> llt(info.inverse());
  std::mt19937_64 rng(4);
  std::normal_distribution<double> n01(0, 1);
  Vector3d sum = Vector3d::Zero();
  const int runs = 20000;
  for (int i = 0; i < runs; ++i) {
    const Vector3d theta = kC * (llt.matrixL() * Vector3d(n01(rng), n01(rng), n01(rng)));
    const Vector3d d = so3::MatrixToEuler(so3::Exp(theta) * kC) - beta;
    sum += d.cwiseAbs2();
  }
  const Vector3d sampled = (sum / runs).cwiseSqrt();
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(sampled[i] / sigma_beta[i], 1.0, 0.03) << i;
}

}  // namespace
}  // namespace astrocal
